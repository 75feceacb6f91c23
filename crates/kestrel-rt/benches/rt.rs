//! Costs of the hot-path helpers: clock reads, the shutdown flag, stats.
#![allow(missing_docs, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use kestrel_rt::{Clock, LoopStats, Pacer, ShutdownFlag, cpu_time_ns, monotonic_ns};
use std::hint::black_box;

/// A clock that advances one period per sleep: measures pacer arithmetic only.
struct StepClock(u64);
impl Clock for StepClock {
    fn now_ns(&mut self) -> u64 {
        self.0
    }
    fn sleep_until_ns(&mut self, d: u64) {
        self.0 = self.0.max(d);
    }
}

fn benches(c: &mut Criterion) {
    c.bench_function("monotonic_ns", |b| b.iter(|| black_box(monotonic_ns())));
    c.bench_function("cpu_time_ns", |b| b.iter(|| black_box(cpu_time_ns())));
    let flag = ShutdownFlag::new();
    c.bench_function("shutdown_is_set", |b| b.iter(|| black_box(flag.is_set())));
    let mut stats = LoopStats::new(1_000_000, 1_000_000_000);
    let mut t = 0u64;
    c.bench_function("loop_stats_record", |b| {
        b.iter(|| {
            t += 1_000_000;
            stats.record(black_box(t), 1_000, false, 0, 10);
        })
    });
    let mut pacer = Pacer::new(1_000_000, 0).unwrap();
    let mut clock = StepClock(0);
    c.bench_function("pacer_wait_next_fake_clock", |b| {
        b.iter(|| black_box(pacer.wait_next_with(&mut clock)))
    });
    let mut stats2 = LoopStats::new(1_000_000, 1_000_000_000);
    let tick = kestrel_rt::Tick::default();
    c.bench_function("loop_stats_begin_end", |b| {
        b.iter(|| {
            stats2.begin(&tick);
            stats2.end();
        })
    });
}

criterion_group!(rt, benches);
criterion_main!(rt);
