//! Second process for kestrel-bus's cross-process tests (not for users).
//!
//! `kestrel-bus-test-helper <instance> <role>`; talks line-by-line on
//! stdin/stdout. Roles:
//! - `echo-all`: subscribe to every topic, print `ready`; on `go` print
//!   `<topic> <hex bytes>` for the newest sample of every topic, then `done`.
//! - `publish` / `publish-event` (bus with events): open an `ImuSample`
//!   publisher, print `ready cleaned=<n>`; on `pub <stamp>` publish and
//!   print `sent <seq>`.
//! - `wait-event` / `wait-poll`: subscribe to `imu`, print `waiting`, block
//!   up to 60 s and print `ready <stamp>`, `timeout` or `terminated`.
//! - `old-imu`: subscribe to `imu` with an older message type; print `ready`.
//! - `try-open`: open the bus (events off) and print `opened` or
//!   `open-error <message>`, then exit.
//!
//! Exits on stdin EOF, and after 120 s in any case (so a broken test never
//! leaves it behind).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use iceoryx2::prelude::*;
use kestrel_bus::msg::*;
use kestrel_bus::*;
use std::io::{BufRead, Write};

/// Same layout and topic as `ImuSample`, older type name.
#[derive(Debug, Default, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("kestrel::ImuSample@v0")]
struct OldImu {
    header: Header,
    publish_ns: u64,
    quaternion_wxyz: [f64; 4],
    angular_rate_rps: [f64; 3],
}

impl Topic for OldImu {
    const NAME: &'static str = "imu";
    const TYPE_NAME: &'static str = "kestrel::ImuSample@v0";
    const QOS: Qos = ImuSample::QOS;
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

fn hex<T: Copy>(v: &T) -> String {
    // SAFETY: every message is #[repr(C)], Copy and has no padding (see
    // kestrel_bus::msg), so all size_of::<T>() bytes are initialised.
    let bytes = unsafe {
        core::slice::from_raw_parts((v as *const T).cast::<u8>(), core::mem::size_of::<T>())
    };
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn say(s: &str) {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{s}").unwrap();
    out.flush().unwrap();
}

fn lines() -> impl Iterator<Item = String> {
    std::io::stdin().lock().lines().map_while(Result::ok)
}

fn echo<T: Topic>(sub: &mut Subscriber<T>) {
    match sub.latest().unwrap() {
        Some(m) => say(&format!("{} {}", T::NAME, hex(&m))),
        None => say(&format!("{} none", T::NAME)),
    }
}

fn main() {
    std::thread::spawn(|| {
        std::thread::sleep(std::time::Duration::from_secs(120));
        std::process::exit(3);
    });
    let args: Vec<String> = std::env::args().collect();
    let (instance, role) = (&args[1], args[2].as_str());
    let events = role == "wait-event" || role == "publish-event";
    if role == "try-open" {
        match Bus::open(&BusOptions::new(instance.as_str(), role)) {
            Ok(_) => say("opened"),
            Err(e) => say(&format!("open-error {e}")),
        }
        return;
    }
    let bus = Bus::open(&BusOptions::new(instance.as_str(), role).with_events(events)).unwrap();
    match role {
        "echo-all" => {
            let mut a = bus.subscriber::<ImuSample>().unwrap();
            let mut b = bus.subscriber::<PoseSample>().unwrap();
            let mut c = bus.subscriber::<AttitudeSetpoint>().unwrap();
            let mut d = bus.subscriber::<ActuatorCommand>().unwrap();
            let mut e = bus.subscriber::<PlantTruth>().unwrap();
            let mut f = bus.subscriber::<PositionSetpoint>().unwrap();
            let mut g = bus.subscriber::<ProcessStatus>().unwrap();
            let mut h = bus.subscriber::<LockstepAck>().unwrap();
            say("ready");
            for line in lines() {
                if line == "go" {
                    echo(&mut a);
                    echo(&mut b);
                    echo(&mut c);
                    echo(&mut d);
                    echo(&mut e);
                    echo(&mut f);
                    echo(&mut g);
                    echo(&mut h);
                    say("done");
                }
            }
        }
        "publish" | "publish-event" => {
            let cleaned = bus.open_cleanup().cleaned;
            let mut p = bus.publisher::<ImuSample>().unwrap();
            say(&format!("ready cleaned={cleaned}"));
            for line in lines() {
                if let Some(stamp) = line.strip_prefix("pub ") {
                    let m = ImuSample {
                        header: Header {
                            stamp_ns: stamp.parse().unwrap(),
                            ..Default::default()
                        },
                        ..Default::default()
                    };
                    let seq = p.publish(&m).unwrap();
                    say(&format!("sent {seq}"));
                }
            }
        }
        "wait-event" | "wait-poll" => {
            let mut s = bus.subscriber::<ImuSample>().unwrap();
            let strategy = if events {
                WaitStrategy::Event
            } else {
                WaitStrategy::Poll
            };
            let mut w = bus.waiter(strategy).unwrap();
            w.attach(&s).unwrap();
            say("waiting");
            match w.wait_until(now_ns() + 60_000_000_000).unwrap() {
                WaitOutcome::Ready => {
                    let m = s.latest().unwrap().unwrap();
                    say(&format!("ready {}", m.header.stamp_ns));
                }
                WaitOutcome::Timeout => say("timeout"),
                WaitOutcome::Terminated => say("terminated"),
            }
        }
        "old-imu" => {
            let _s = bus.subscriber::<OldImu>().unwrap();
            say("ready");
            for _ in lines() {}
        }
        other => {
            eprintln!("unknown role {other}");
            std::process::exit(2);
        }
    }
}
