//! Helpers shared by Kestrel's system tests (`tests/*.rs`).

pub mod prereq;

/// The flight log as `kestrel_recorder::read_mcap` gives it: (topic, log
/// time ns, message as JSON), in log order.
pub type LogMessages = [(String, u64, serde_json::Value)];

/// Every message of `topic` (e.g. `"/plant_truth"`) in `msgs`, decoded into
/// its struct. Panics (a test helper) on a message that does not decode.
pub fn decoded<T: kestrel_recorder::Recordable>(msgs: &LogMessages, topic: &str) -> Vec<T> {
    msgs.iter()
        .filter(|(t, _, _)| t == topic)
        .map(|(_, _, v)| match kestrel_recorder::decode::<T>(v) {
            Ok(m) => m,
            Err(e) => panic!("{topic}: cannot decode {v}: {e}"),
        })
        .collect()
}

/// A local TCP port nobody listens on right now.
pub fn free_tcp_port() -> u16 {
    match std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()) {
        Ok(a) => a.port(),
        Err(e) => panic!("cannot find a free TCP port: {e}"),
    }
}
