//! Run the transport baselines alone and write the full report set.
//!
//! ```text
//! cargo run --release -p kestrel-bench --example baselines -- \
//!     [--duration S] [--rate HZ] [--wait block,poll] [--rt] [--cpus 0,1] [--priority P] \
//!     [--out DIR] [--json FILE]
//! ```
//! The binary re-executes itself with the hidden first argument `__bench-peer`
//! as the peer process, the way `kestrel bench` does with its own binary.
//! Writes `DIR/*.hlog`, `DIR/latency_baselines_*.{svg,png}` and the JSON report.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bench::*;
use kestrel_bus::WaitStrategy;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("__bench-peer") {
        if let Err(e) = peer_main(&args[1..]) {
            eprintln!("peer: {e}");
            std::process::exit(1);
        }
        return;
    }
    let get = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let mut plan = BenchPlan {
        duration_s: get("--duration").map_or(5.0, |s| s.parse().expect("--duration S")),
        warmup_s: 0.5,
        imu_rate_hz: get("--rate").map_or(1000.0, |s| s.parse().expect("--rate HZ")),
        camera_rate_hz: 50.0,
        wait_strategies: vec![WaitStrategy::Event, WaitStrategy::Poll],
        rt: if args.iter().any(|a| a == "--rt") {
            RtChoice::On
        } else {
            RtChoice::Off
        },
        cpus: get("--cpus").map_or_else(Vec::new, |s| {
            s.split(',')
                .map(|c| c.parse().expect("--cpus 0,1"))
                .collect()
        }),
        priority: get("--priority").map_or(80, |s| s.parse().expect("--priority P")),
        baselines: true,
    };
    if let Some(w) = get("--wait") {
        plan.wait_strategies = w
            .split(',')
            .map(|w| match w {
                "block" | "event" => WaitStrategy::Event,
                "poll" => WaitStrategy::Poll,
                other => panic!("--wait takes block,poll, not {other:?}"),
            })
            .collect();
    }
    plan.validate().expect("plan");
    let peer = PeerCommand {
        program: std::env::current_exe().expect("current_exe"),
        args: vec!["__bench-peer".into()],
    };
    let out =
        std::path::PathBuf::from(get("--out").unwrap_or_else(|| "target/bench-baselines".into()));
    let results = run_baselines(&plan, &peer, true).expect("baselines");
    let mut set = HistogramSet::new();
    for r in &results {
        set.insert(r.one_hop.clone());
        set.insert(r.two_hop.clone());
    }
    set.write_logs(&out).expect("hlog files");
    let plots = write_plots(&[], &results, &out).expect("plots");
    let report = BenchReport::new(plan, Vec::new(), &results);
    print!("{}", report.to_terminal());
    let json = get("--json").map_or_else(|| out.join("baselines.json"), Into::into);
    report.write_json(&json).expect("json");
    println!(
        "wrote {} .hlog files, {} plot files and {} in {}",
        set.len(),
        plots.len(),
        json.display(),
        out.display()
    );
}
