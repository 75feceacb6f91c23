//! The stamp association of `AlignedRecorder` does not depend on how the
//! topics interleave: feeding each topic in publish order but in batches
//! (all truths of a window first, then the setpoints, then the commands, as
//! `kestrel fly`'s recorder drains the bus) gives exactly `kestrel sim`'s rows.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel_bus::msg::{ActuatorCommand, AttitudeSetpoint, PlantTruth};
use kestrel_nodes::sim::{SimObserver, TickEvents};
use kestrel_nodes::{AlignedRecorder, Epoch, TrajectoryRecorder};
use proptest::prelude::*;

#[derive(Default)]
struct Capture {
    truths: Vec<PlantTruth>,
    setpoints: Vec<AttitudeSetpoint>,
    commands: Vec<ActuatorCommand>,
}

impl SimObserver for Capture {
    fn on_tick(&mut self, ev: &TickEvents<'_>) {
        self.truths.push(*ev.truth);
        self.setpoints.extend(ev.setpoint.copied());
        self.commands.extend(ev.command.copied());
    }
}

fn config(duration_s: f64) -> kestrel_config::StackConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/sitl.toml");
    let mut cfg = kestrel_config::load(path).unwrap();
    cfg.scenario.duration_s = duration_s;
    cfg
}

fn csv(rec: &TrajectoryRecorder) -> Vec<u8> {
    let mut v = Vec::new();
    rec.write_csv(&mut v).unwrap();
    v
}

fn batched(cfg: &kestrel_config::StackConfig, cap: &Capture, window: usize) -> TrajectoryRecorder {
    let mut a = AlignedRecorder::new(TrajectoryRecorder::for_config(cfg), Epoch::Fixed(0));
    let (mut s, mut c) = (0, 0);
    for chunk in cap.truths.chunks(window) {
        let newest = chunk.last().unwrap().header.stamp_ns;
        for t in chunk {
            a.push_truth(t);
        }
        // Everything published before the newest truth of the batch is there.
        while s < cap.setpoints.len() && cap.setpoints[s].header.stamp_ns < newest {
            a.push_setpoint(&cap.setpoints[s]);
            s += 1;
        }
        while c < cap.commands.len() && cap.commands[c].header.stamp_ns < newest {
            a.push_command(&cap.commands[c]);
            c += 1;
        }
        a.advance(1);
    }
    for sp in &cap.setpoints[s..] {
        a.push_setpoint(sp);
    }
    for cmd in &cap.commands[c..] {
        a.push_command(cmd);
    }
    a.finish()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]
    #[test]
    fn batched_feeding_gives_the_sims_rows(window in 1usize..400) {
        let cfg = config(1.5);
        let (_, want) = kestrel_nodes::sim::run_recorded(&cfg).unwrap();
        let mut cap = Capture::default();
        kestrel_nodes::sim::run(&cfg, &mut cap).unwrap();
        let got = batched(&cfg, &cap, window);
        prop_assert_eq!(csv(&got), csv(&want));
        prop_assert_eq!(got.summary(), want.summary());
    }
}

#[test]
fn realtime_epoch_starts_at_the_first_armed_truth() {
    let cfg = config(0.1);
    let mut a = AlignedRecorder::new(TrajectoryRecorder::for_config(&cfg), Epoch::FirstArmedTruth);
    let base = 5_000_000_000u64;
    for k in 0..50u64 {
        let t = PlantTruth {
            armed: u32::from(k >= 20),
            header: kestrel_bus::msg::Header {
                stamp_ns: base + k * 1_000_000,
                ..Default::default()
            },
            ..Default::default()
        };
        a.push_truth(&t);
    }
    assert_eq!(a.epoch_ns(), Some(base + 20_000_000));
    assert_eq!(a.latest_time_ns(), Some(29_000_000));
    let rec = a.finish();
    let rows = rec.rows();
    // Rows every 10 ms from the release: t = 0, 0.01, 0.02.
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0].t_s, 0.0);
    assert!(rows.iter().all(|r| r.armed == 1));
}
