//! The 30 s paper scenario (config/paper.toml, everything at 1 kHz) through
//! `kestrel_nodes::sim::run`; prints the speed-up vs real time (target ≥ 1000×).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use kestrel_nodes::sim::{self, NoObserver};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn bench(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml");
    let cfg = kestrel_config::load(path).unwrap();

    // One timed run for the speed-up figure (criterion's median is the reference).
    let t0 = Instant::now();
    let r = sim::run(&cfg, &mut NoObserver).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "paper scenario: {:.1} s simulated in {:.4} s wall = {:.0}x real time",
        r.duration_s,
        wall,
        r.duration_s / wall
    );

    let mut g = c.benchmark_group("sim");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    g.bench_function("paper_30s_1khz", |b| {
        b.iter(|| black_box(sim::run(black_box(&cfg), &mut NoObserver).unwrap()))
    });
    g.bench_function("paper_30s_1khz_recorded", |b| {
        b.iter(|| black_box(sim::run_recorded(black_box(&cfg)).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
