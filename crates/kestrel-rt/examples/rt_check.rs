//! Print what `apply` can do on this machine:
//! `cargo run -p kestrel-rt --example rt_check -- [PRIORITY] [CPU] [mlock]`.
#![allow(missing_docs)]

fn main() {
    let mut args = std::env::args().skip(1);
    let rt_priority = args.next().and_then(|a| a.parse().ok());
    let cpu = args.next().and_then(|a| a.parse().ok());
    let mlockall = args.next().is_some_and(|a| a == "mlock");
    let report = kestrel_rt::apply(&kestrel_rt::RtSettings {
        rt_priority,
        cpu,
        mlockall,
        nice: None,
    });
    println!("{report}");
    for (name, r) in report.refusals() {
        println!("{name}: {} -- fix: {}", r.reason, r.fix);
    }
}
