//! The cost of one cross-process lockstep hand-over on this machine, per
//! waiting mechanism, in the topology of `kestrel fly --timing lockstep`.
//!
//! ```text
//! cargo run --release -p kestrel-bench --example handover -- \
//!     [--procs 4] [--ticks 20000] [--mech yield,event,spin_block,spin_yield,spin] \
//!     [--spin-us 20] [--pin 0,1,0,1]
//! ```
//!
//! A ring of `--procs` processes (the lockstep stack has 4: io → vision →
//! guidance → attitude → io) hands one token round: process i waits for the
//! `LockstepAck` of process i−1 on `lockstep_ack/stage<i−1>`, then publishes
//! its own on `lockstep_ack/stage<i>`, exactly the ports and message the
//! lockstep driver uses. Process 0 (this one) starts each round and times it;
//! one round is `--procs` hand-overs, so at every moment one process holds
//! the token and `procs − 1` wait, as in the stack. No node work is done:
//! the figure is the hand-over alone.
//!
//! Mechanisms (`--mech`):
//! - `yield`: poll the queue, `sched_yield` between polls (the lockstep
//!   driver before this bench; bus events off).
//! - `event`: block on the topic's iceoryx2 event (`Waiter` with
//!   `WaitStrategy::Event`; every publish notifies).
//! - `spin_block`: poll without yielding for at most `--spin-us`, then block
//!   on the event as `event`.
//! - `spin_yield`: poll without yielding for at most `--spin-us`, then as `yield`.
//! - `spin`: poll without yielding or blocking (one core each while waiting).
//! - `next_spin`: yield-poll until the process two before has passed this
//!   round's token (so the one before holds it: this process is next), then
//!   poll without yielding for at most `--spin-us`, then as `yield`. Only the
//!   next process spins; the others yield their core to it and the holder.
//!
//! `--pin c0,c1,…` pins process i to CPU c_i (default: unpinned, as the
//! stack runs).
//!
//! Prints, per mechanism, the round time's p10/p50/p90/p99/max, the
//! hand-over (round ÷ procs) at p50 and mean, the CPU time of all ring
//! processes per round, and the floor of the 30 s, 1 kHz paper flight:
//! mean hand-over × 4 hand-overs per tick × 30 000 ticks.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{Header, LockstepAck};
use kestrel_bus::{Bus, BusOptions, Publisher, Subscriber, WaitOutcome, WaitStrategy, Waiter};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// The token value that stops the ring.
const STOP: u64 = u64::MAX;
/// Rounds run before timing starts.
const WARMUP: u64 = 500;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mech {
    Yield,
    Event,
    SpinBlock,
    SpinYield,
    Spin,
    NextSpin,
}

impl Mech {
    fn parse(s: &str) -> Mech {
        match s {
            "yield" => Mech::Yield,
            "event" => Mech::Event,
            "spin_block" => Mech::SpinBlock,
            "spin_yield" => Mech::SpinYield,
            "spin" => Mech::Spin,
            "next_spin" => Mech::NextSpin,
            other => panic!(
                "--mech takes yield,event,spin_block,spin_yield,spin,next_spin, not {other:?}"
            ),
        }
    }
    fn name(self) -> &'static str {
        match self {
            Mech::Yield => "yield",
            Mech::Event => "event",
            Mech::SpinBlock => "spin_block",
            Mech::SpinYield => "spin_yield",
            Mech::Spin => "spin",
            Mech::NextSpin => "next_spin",
        }
    }
    fn events(self) -> bool {
        matches!(self, Mech::Event | Mech::SpinBlock)
    }
}

struct Stage {
    bus: Bus,
    sub: Subscriber<LockstepAck>,
    /// `next_spin`: the acks of the process two before.
    pre: Option<Subscriber<LockstepAck>>,
    /// `next_spin`: the token expected next.
    expect: u64,
    publ: Publisher<LockstepAck>,
    waiter: Option<Waiter>,
    mech: Mech,
    spin_ns: u64,
}

impl Stage {
    fn open(instance: &str, mech: Mech, i: usize, n: usize, spin_ns: u64) -> Stage {
        let bus =
            Bus::open(&BusOptions::new(instance, format!("stage{i}")).with_events(mech.events()))
                .expect("bus");
        let prev = (i + n - 1) % n;
        let sub = bus
            .subscriber_on_with_buffer::<LockstepAck>(&format!("stage{prev}"), 64)
            .expect("subscriber");
        let publ = bus
            .publisher_on::<LockstepAck>(&format!("stage{i}"))
            .expect("publisher");
        let pre = (mech == Mech::NextSpin).then(|| {
            bus.subscriber_on_with_buffer::<LockstepAck>(&format!("stage{}", (i + n - 2) % n), 64)
                .expect("subscriber")
        });
        let waiter = if mech.events() {
            let mut w = bus.waiter(WaitStrategy::Event).expect("waiter");
            w.attach(&sub).expect("attach");
            Some(w)
        } else {
            None
        };
        Stage {
            bus,
            sub,
            pre,
            expect: 0,
            publ,
            waiter,
            mech,
            spin_ns,
        }
    }

    /// Wait for the predecessor's token; `None` on termination.
    fn wait(&mut self) -> Option<u64> {
        loop {
            if let Some(a) = self.sub.receive().expect("receive") {
                self.expect = a.tick.saturating_add(1);
                return Some(a.tick);
            }
            match self.mech {
                Mech::NextSpin => {
                    let pre = self.pre.as_mut().expect("pre subscriber");
                    let mut next = false;
                    while !next && !self.sub.has_samples().expect("queue") {
                        while let Some(a) = pre.receive().expect("receive") {
                            next |= a.tick >= self.expect;
                        }
                        if !next {
                            std::thread::yield_now();
                        }
                    }
                    if !self.spin() {
                        std::thread::yield_now();
                    }
                }
                Mech::Yield => std::thread::yield_now(),
                Mech::Spin => std::hint::spin_loop(),
                Mech::Event => {
                    let w = self.waiter.as_mut().expect("waiter");
                    if w.wait_for(50_000_000).expect("wait") == WaitOutcome::Terminated {
                        return None;
                    }
                }
                Mech::SpinBlock | Mech::SpinYield => {
                    if self.spin() {
                        continue;
                    }
                    if self.mech == Mech::SpinYield {
                        while !self.sub.has_samples().expect("queue") {
                            std::thread::yield_now();
                        }
                        continue;
                    }
                    let w = self.waiter.as_mut().expect("waiter");
                    if w.wait_for(50_000_000).expect("wait") == WaitOutcome::Terminated {
                        return None;
                    }
                }
            }
        }
    }

    /// Spin at most `spin_ns` for a sample; whether one came.
    fn spin(&self) -> bool {
        let end = kestrel_bus::now_ns() + self.spin_ns;
        loop {
            for _ in 0..64 {
                if self.sub.has_samples().expect("queue") {
                    return true;
                }
                std::hint::spin_loop();
            }
            if kestrel_bus::now_ns() >= end {
                return false;
            }
        }
    }

    fn pass(&mut self, tick: u64) {
        self.publ
            .publish(&LockstepAck {
                header: Header::default(),
                tick,
                process: 0,
                flags: 0,
            })
            .expect("publish");
    }
}

fn cpu_s(who: libc::c_int) -> f64 {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer to a rusage.
    unsafe { libc::getrusage(who, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Pin this process to `cpu` (`--pin`); `None`: leave it to the scheduler.
fn pin(cpu: Option<usize>) {
    let Some(cpu) = cpu else { return };
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET/sched_setaffinity
    // get a pointer to our own set.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        let rc = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        assert_eq!(rc, 0, "sched_setaffinity({cpu}) failed");
    }
}

fn pin_of(pins: &[usize], i: usize) -> Option<usize> {
    pins.get(i).copied()
}

fn peer(args: &[String]) {
    let mech = Mech::parse(&args[0]);
    let i: usize = args[1].parse().unwrap();
    let n: usize = args[2].parse().unwrap();
    let instance = &args[3];
    let spin_ns: u64 = args[4].parse().unwrap();
    let pins = parse_pins(args.get(5).map_or("", String::as_str));
    pin(pin_of(&pins, i));
    let mut s = Stage::open(instance, mech, i, n, spin_ns);
    // Announce: every port exists now.
    let ready = {
        let mut p = s
            .bus
            .publisher_on::<LockstepAck>(&format!("ready{i}"))
            .expect("ready publisher");
        p.publish(&LockstepAck::default()).expect("ready");
        p
    };
    while let Some(t) = s.wait() {
        s.pass(t);
        if t == STOP {
            break;
        }
    }
    drop(ready);
}

fn pct(sorted: &[u64], p: f64) -> u64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn parse_pins(s: &str) -> Vec<usize> {
    s.split(',')
        .filter(|c| !c.is_empty())
        .map(|c| c.parse().expect("--pin CPU,CPU,…"))
        .collect()
}

fn run(mech: Mech, n: usize, ticks: u64, spin_ns: u64, pins: &str) {
    let instance = format!("ho{}_{}", std::process::id(), mech.name());
    pin(pin_of(&parse_pins(pins), 0));
    let mut s = Stage::open(&instance, mech, 0, n, spin_ns);
    let mut readies: Vec<Subscriber<LockstepAck>> = (1..n)
        .map(|i| {
            s.bus
                .subscriber_on_with_buffer::<LockstepAck>(&format!("ready{i}"), 4)
                .expect("ready subscriber")
        })
        .collect();
    let exe = std::env::current_exe().expect("current exe");
    let cpu_children_before = cpu_s(libc::RUSAGE_CHILDREN);
    let mut kids: Vec<Child> = (1..n)
        .map(|i| {
            Command::new(&exe)
                .args([
                    "__ring-peer",
                    mech.name(),
                    &i.to_string(),
                    &n.to_string(),
                    &instance,
                    &spin_ns.to_string(),
                    pins,
                ])
                .spawn()
                .expect("spawn peer")
        })
        .collect();
    let mut seen = vec![false; n - 1];
    let t0 = Instant::now();
    while !seen.iter().all(|x| *x) {
        for (i, r) in readies.iter_mut().enumerate() {
            if r.receive().expect("ready").is_some() {
                seen[i] = true;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "peers did not start"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut rounds = Vec::with_capacity(ticks as usize);
    let cpu_self_before = cpu_s(libc::RUSAGE_SELF);
    let mut wall_ns = 0u64;
    for k in 0..WARMUP + ticks {
        let start = kestrel_bus::now_ns();
        s.expect = k;
        s.pass(k);
        let got = s.wait().expect("terminated");
        assert_eq!(got, k, "token out of order");
        let d = kestrel_bus::now_ns() - start;
        if k >= WARMUP {
            rounds.push(d);
            wall_ns += d;
        }
    }
    let cpu_self = cpu_s(libc::RUSAGE_SELF) - cpu_self_before;
    s.pass(STOP);
    let _ = s.wait();
    for k in &mut kids {
        let st = k.wait().expect("wait peer");
        assert!(st.success(), "peer failed: {st}");
    }
    // Children's CPU includes their start-up (small against the run).
    let cpu_children = cpu_s(libc::RUSAGE_CHILDREN) - cpu_children_before;
    rounds.sort_unstable();
    let mean = wall_ns as f64 / ticks as f64;
    let us = |v: f64| v / 1e3;
    let per = |v: u64| v as f64 / n as f64;
    println!(
        "{:<11} round µs p10 {:>7.2} p50 {:>7.2} p90 {:>7.2} p99 {:>8.2} max {:>9.1} | hand-over µs p50 {:>6.2} mean {:>6.2} | CPU/round µs {:>7.1} | floor 30 s paper flight (4 × 30000 hand-overs) {:>5.2} s = {:>5.1}x real time",
        mech.name(),
        us(pct(&rounds, 0.10) as f64),
        us(pct(&rounds, 0.50) as f64),
        us(pct(&rounds, 0.90) as f64),
        us(pct(&rounds, 0.99) as f64),
        us(*rounds.last().unwrap() as f64),
        us(per(pct(&rounds, 0.50))),
        us(mean / n as f64),
        (cpu_self + cpu_children) * 1e6 / ticks as f64,
        mean / n as f64 * 4.0 * 30_000.0 * 1e-9,
        30.0 / (mean / n as f64 * 4.0 * 30_000.0 * 1e-9),
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("__ring-peer") {
        peer(&args[1..]);
        return;
    }
    let get = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let n: usize = get("--procs").map_or(4, |s| s.parse().expect("--procs N"));
    assert!(n >= 2, "--procs needs at least 2");
    let ticks: u64 = get("--ticks").map_or(20_000, |s| s.parse().expect("--ticks N"));
    let spin_ns: u64 =
        get("--spin-us").map_or(20, |s| s.parse::<u64>().expect("--spin-us US")) * 1000;
    let pins = get("--pin").unwrap_or_default();
    let mechs: Vec<Mech> = get("--mech")
        .unwrap_or_else(|| "yield,event,spin_block,spin_yield,spin,next_spin".into())
        .split(',')
        .map(Mech::parse)
        .collect();
    println!(
        "hand-over ring: {n} processes, {ticks} rounds (+{WARMUP} warm-up), spin budget {} µs, pinned to CPUs [{pins}]; {} CPUs online",
        spin_ns / 1000,
        std::thread::available_parallelism().map_or(0, |p| p.get())
    );
    for m in mechs {
        run(m, n, ticks, spin_ns, &pins);
    }
}
