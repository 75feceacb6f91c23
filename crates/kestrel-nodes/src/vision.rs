//! The vision node: poses from the camera (simulated from `PlantTruth`).

use kestrel_bus::msg::{Header, PlantTruth, PoseSample, pose_validity};
use kestrel_plant::{CameraModel, CameraParams, PlantError};
use nalgebra::Vector3;

/// A source of position fixes fed with the true state every plant tick.
pub trait PoseSource {
    /// Called on every `PlantTruth` (every plant tick, in order). Returns the
    /// pose whose latency has elapsed at this truth's time, if any.
    fn on_truth(&mut self, truth: &PlantTruth) -> Option<PoseSample>;

    /// The first plant tick ≥ `from` whose truth can change anything (a
    /// capture or a publication); truths before it may be handed in later,
    /// together. `None` (the default): every truth matters at once.
    fn next_due_tick(&self, _from: u64) -> Option<u64> {
        None
    }
}

/// Simulated down-looking camera + pose pipeline: captures `truth.position_m`
/// at the camera rate and publishes it after the configured latency, with
/// white noise; a dropped capture publishes nothing (it is counted in
/// [`VisionSim::dropouts`]; a reading marked invalid is treated the same way).
///
/// Stamps of the published [`PoseSample`]: `header.stamp_ns` = capture time,
/// `receive_ns` = publication time (capture + latency), `header.source_*` =
/// stamp/seq of the `PlantTruth` captured; `position_std_m` = the configured noise std.
#[derive(Debug)]
pub struct VisionSim {
    camera: CameraModel,
    step_ns: u64,
    noise_std_m: f64,
    seq: u64,
    dropouts: u64,
}

impl VisionSim {
    /// A simulated camera on a plant of `step_hz`.
    ///
    /// # Errors
    /// The plant crate's validation error naming the `camera.*` field.
    pub fn new(params: CameraParams, step_hz: f64) -> Result<Self, PlantError> {
        let step_ns = kestrel_plant::timing::step_ns_from_hz("plant.step_hz", step_hz)?;
        let noise_std_m = params.position_noise_std_m;
        Ok(Self {
            camera: CameraModel::new(params, step_hz)?,
            step_ns,
            noise_std_m,
            seq: 0,
            dropouts: 0,
        })
    }

    /// Captures lost to dropouts so far (lost frames publish nothing).
    pub fn dropouts(&self) -> u64 {
        self.camera.dropped_frames() + self.dropouts
    }
}

impl PoseSource for VisionSim {
    fn next_due_tick(&self, from: u64) -> Option<u64> {
        Some(self.camera.next_due_tick(from))
    }

    fn on_truth(&mut self, truth: &PlantTruth) -> Option<PoseSample> {
        let tick = truth.header.stamp_ns / self.step_ns;
        let p = truth.position_m;
        let reading = self.camera.sample_pose(
            tick,
            &Vector3::new(p[0], p[1], p[2]),
            &truth.quaternion_wxyz,
        )?;
        if !reading.valid {
            self.dropouts += 1;
            return None;
        }
        self.seq += 1;
        let pos = reading.position_m;
        Some(PoseSample {
            header: Header {
                stamp_ns: reading.stamp_ns,
                seq: self.seq,
                source_stamp_ns: reading.stamp_ns,
                source_seq: reading.stamp_ns / self.step_ns + 1,
            },
            receive_ns: reading.publish_ns,
            position_m: [pos.x, pos.y, pos.z],
            quaternion_wxyz: reading.quaternion_wxyz.unwrap_or([1.0, 0.0, 0.0, 0.0]),
            position_std_m: self.noise_std_m,
            valid: pose_validity::VALID,
            has_attitude: u32::from(reading.quaternion_wxyz.is_some()),
        })
    }
}
