//! Cross-process one-hop latency of `ImuSample`: the kestrel-bus wrapper and
//! raw iceoryx2 side by side, in poll and event modes.
//!
//! ```text
//! kestrel-bus-bench [--samples N] [--mode poll|event|both] [--json FILE]
//! ```
//!
//! The process re-executes itself as a "pong" child (killed automatically if
//! the parent dies: `PR_SET_PDEATHSIG`). The parent sends a sample stamped
//! with `now_ns()`; the child stamps `publish_ns` with its own `now_ns()` on
//! receipt and echoes it back. Two figures per sample, both CLOCK_MONOTONIC
//! (shared by the two processes):
//! - **one-way**: child receive time − parent send stamp;
//! - **half RTT**: (parent receive time − send stamp) / 2.
//!
//! Poll mode: both sides busy-spin (needs 2 free cores). Event mode: both
//! sides block on iceoryx2 events (wrapper: `Waiter`; raw: `Listener`).
//! 1000 warm-up round trips per run are discarded.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use kestrel_bus::msg::{Header, ImuSample};
use kestrel_bus::*;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const WARMUP: u64 = 1000;
const STOP: u64 = u64::MAX;
const GUARD_NS: u64 = 5_000_000_000;

type RawPub = iceoryx2::port::publisher::Publisher<ipc::Service, ImuSample, ()>;
type RawSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ImuSample, ()>;

/// One endpoint: send a sample, wait for the next one.
trait Endpoint {
    fn send(&mut self, m: &ImuSample);
    /// `None` on timeout / termination.
    fn recv(&mut self, deadline_ns: u64) -> Option<ImuSample>;
}

struct Wrapped {
    p: Publisher<ImuSample>,
    s: Subscriber<ImuSample>,
    w: Waiter,
}

impl Endpoint for Wrapped {
    fn send(&mut self, m: &ImuSample) {
        self.p.publish(m).unwrap();
    }
    fn recv(&mut self, deadline_ns: u64) -> Option<ImuSample> {
        loop {
            if let Some(m) = self.s.receive().unwrap() {
                return Some(m);
            }
            match self.w.wait_until(deadline_ns).unwrap() {
                WaitOutcome::Ready => {}
                WaitOutcome::Timeout | WaitOutcome::Terminated => return None,
            }
        }
    }
}

struct Raw {
    p: RawPub,
    s: RawSub,
    notifier: Option<Notifier<ipc::Service>>,
    listener: Option<Listener<ipc::Service>>,
}

impl Endpoint for Raw {
    fn send(&mut self, m: &ImuSample) {
        let sample = self.p.loan_uninit().unwrap();
        sample.write_payload(*m).send().unwrap();
        if let Some(n) = &self.notifier {
            n.notify().unwrap();
        }
    }
    fn recv(&mut self, deadline_ns: u64) -> Option<ImuSample> {
        loop {
            if let Some(s) = self.s.receive().unwrap() {
                return Some(*s.payload());
            }
            let now = now_ns();
            if now >= deadline_ns || termination_requested() {
                return None;
            }
            match &self.listener {
                Some(l) => {
                    let _ = l.timed_wait(|_| {}, Duration::from_nanos(deadline_ns - now));
                }
                None => core::hint::spin_loop(),
            }
        }
    }
}

fn endpoint(bus: &Bus, imp: &str, events: bool, tx: &str, rx: &str) -> Box<dyn Endpoint> {
    if imp == "wrapper" {
        let p = bus.publisher_on::<ImuSample>(tx).unwrap();
        let s = bus.subscriber_on::<ImuSample>(rx).unwrap();
        let strategy = if events {
            WaitStrategy::Event
        } else {
            WaitStrategy::Poll
        };
        let mut w = bus.waiter(strategy).unwrap();
        w.attach(&s).unwrap();
        Box::new(Wrapped { p, s, w })
    } else {
        let node = bus.iceoryx2_node();
        let open = |name: &str| {
            node.service_builder(&ServiceName::new(&format!("raw_{name}")).unwrap())
                .publish_subscribe::<ImuSample>()
                .enable_safe_overflow(true)
                .subscriber_max_buffer_size(16)
                .open_or_create()
                .unwrap()
        };
        let event = |name: &str| {
            node.service_builder(&ServiceName::new(&format!("raw_{name}")).unwrap())
                .event()
                .open_or_create()
                .unwrap()
        };
        let p = open(tx).publisher_builder().create().unwrap();
        let s = open(rx)
            .subscriber_builder()
            .buffer_size(16)
            .create()
            .unwrap();
        let (notifier, listener) = if events {
            (
                Some(event(tx).notifier_builder().create().unwrap()),
                Some(event(rx).listener_builder().create().unwrap()),
            )
        } else {
            (None, None)
        };
        Box::new(Raw {
            p,
            s,
            notifier,
            listener,
        })
    }
}

fn pong(instance: &str, imp: &str, events: bool) {
    // SAFETY: prctl(PR_SET_PDEATHSIG) only sets a flag of this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    let bus = Bus::open(&BusOptions::new(instance, "pong").with_events(events)).unwrap();
    let mut ep = endpoint(&bus, imp, events, "pong", "ping");
    println!("ready");
    std::io::stdout().flush().unwrap();
    loop {
        let Some(mut m) = ep.recv(now_ns() + 60_000_000_000) else {
            return;
        };
        if m.header.source_seq == STOP {
            return;
        }
        m.publish_ns = now_ns();
        ep.send(&m);
    }
}

struct Stats {
    one_way: Histogram<u64>,
    half_rtt: Histogram<u64>,
}

struct ChildGuard(Child);
impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn run(samples: u64, imp: &str, events: bool) -> Stats {
    let instance = format!("bench{}_{}_{}", std::process::id(), imp, events as u8);
    let bus = Bus::open(&BusOptions::new(instance.as_str(), "ping").with_events(events)).unwrap();
    let mut ep = endpoint(&bus, imp, events, "ping", "pong");
    let exe = std::env::current_exe().unwrap();
    let mut child = ChildGuard(
        Command::new(exe)
            .args([
                "--role",
                "pong",
                "--instance",
                &instance,
                "--impl",
                imp,
                "--events",
                if events { "1" } else { "0" },
            ])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(child.0.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready", "pong child failed to start");
    let mut stats = Stats {
        one_way: Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap(),
        half_rtt: Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap(),
    };
    let mut k = 0u64;
    while k < WARMUP + samples {
        let t0 = now_ns();
        let m = ImuSample {
            header: Header {
                stamp_ns: t0,
                source_seq: k,
                ..Default::default()
            },
            ..Default::default()
        };
        ep.send(&m);
        // a ping lost before the child connected is simply resent
        let Some(echo) = ep.recv(t0 + GUARD_NS) else {
            if termination_requested() {
                break;
            }
            continue;
        };
        let t1 = now_ns();
        if echo.header.source_seq != k {
            continue;
        }
        if k >= WARMUP {
            stats
                .one_way
                .saturating_record(echo.publish_ns.saturating_sub(t0).max(1));
            stats.half_rtt.saturating_record(((t1 - t0) / 2).max(1));
        }
        k += 1;
    }
    let stop = ImuSample {
        header: Header {
            source_seq: STOP,
            ..Default::default()
        },
        ..Default::default()
    };
    ep.send(&stop);
    let _ = child.0.wait();
    stats
}

fn q(h: &Histogram<u64>, p: f64) -> u64 {
    h.value_at_quantile(p)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let get = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    if get("--role").as_deref() == Some("pong") {
        pong(
            &get("--instance").unwrap(),
            &get("--impl").unwrap(),
            get("--events").as_deref() == Some("1"),
        );
        return;
    }
    let samples: u64 = get("--samples").map_or(20_000, |s| s.parse().expect("--samples N"));
    let mode = get("--mode").unwrap_or_else(|| "both".into());
    let modes: Vec<bool> = match mode.as_str() {
        "poll" => vec![false],
        "event" => vec![true],
        "both" => vec![false, true],
        m => {
            eprintln!("--mode must be poll, event or both, not {m:?}");
            std::process::exit(2);
        }
    };
    println!(
        "ImuSample ({} B) one-hop latency, {samples} samples, ns (CLOCK_MONOTONIC)",
        core::mem::size_of::<ImuSample>()
    );
    println!(
        "{:<6} {:<8} {:<9} {:>8} {:>8} {:>8} {:>9}",
        "mode", "impl", "metric", "p50", "p99", "p99.9", "max"
    );
    let mut json = Vec::new();
    for events in modes {
        let mname = if events { "event" } else { "poll" };
        let mut res = Vec::new();
        for imp in ["wrapper", "raw"] {
            let s = run(samples, imp, events);
            for (metric, h) in [("one_way", &s.one_way), ("half_rtt", &s.half_rtt)] {
                println!(
                    "{:<6} {:<8} {:<9} {:>8} {:>8} {:>8} {:>9}",
                    mname,
                    imp,
                    metric,
                    q(h, 0.5),
                    q(h, 0.99),
                    q(h, 0.999),
                    h.max()
                );
                json.push(format!(
                    "{{\"mode\":\"{mname}\",\"impl\":\"{imp}\",\"metric\":\"{metric}\",\"samples\":{},\"p50_ns\":{},\"p99_ns\":{},\"p999_ns\":{},\"max_ns\":{}}}",
                    h.len(),
                    q(h, 0.5),
                    q(h, 0.99),
                    q(h, 0.999),
                    h.max()
                ));
            }
            res.push(s);
        }
        let ratio = |a: u64, b: u64| a as f64 / b.max(1) as f64;
        let (w, r) = (&res[0].one_way, &res[1].one_way);
        println!(
            "{mname:<6} wrapper/raw one_way ratio: p50 {:.2}  p99 {:.2}  p99.9 {:.2}",
            ratio(q(w, 0.5), q(r, 0.5)),
            ratio(q(w, 0.99), q(r, 0.99)),
            ratio(q(w, 0.999), q(r, 0.999))
        );
    }
    if let Some(path) = get("--json") {
        std::fs::write(&path, format!("[\n{}\n]\n", json.join(",\n"))).unwrap();
        println!("wrote {path}");
    }
}
