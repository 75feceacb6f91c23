//! Down-looking camera model: position fixes at a fixed rate with latency, noise and dropouts;
//! deterministic for a given seed. Takes only the tick and the position, so the vision
//! process can run it from `PlantTruth` messages.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{Bounds, PlantError, bounds, invalid};

/// Range of the camera (pose) latency, ms.
pub const LATENCY_MS: Bounds = bounds!(>= 0.0, <= 1000.0, "ms");

/// Range of the position noise std per axis, m.
pub const POSITION_NOISE_STD_M: Bounds = bounds!(>= 0.0, <= 1.0, "m");

/// Allowed `camera.attitude_noise_std_rad` (≈ 0–11.5°), rad.
pub const ATTITUDE_NOISE_STD_RAD: Bounds = bounds!(>= 0.0, <= 0.2, "rad");
use crate::ring::{Pending, Ring, capacity_for, pop_visible};
use crate::timing;

/// Camera parameters. Zero noise, zero latency and no dropouts give the perfect position
/// measurement of the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// Frame rate in Hz; > 0 and dividing the plant step rate.
    pub rate_hz: f64,
    /// Delay from capture to visibility in ms; in [0, 1000] ([`LATENCY_MS`]) and a whole
    /// number of plant ticks.
    pub latency_ms: f64,
    /// Standard deviation of the white noise on each position axis, in m (inertial); in
    /// [0, 1] ([`POSITION_NOISE_STD_M`]).
    pub position_noise_std_m: f64,
    /// Probability that a frame is lost, in [0, 1).
    pub dropout_probability: f64,
    /// Seed of the noise generator (ChaCha8).
    pub seed: u64,
    /// `Some(std)`: the camera also measures the attitude (a motion-capture
    /// pose), perturbed by a body-frame rotation `exp(std · n)`, `n` three
    /// standard normals drawn after the position's and the dropout's (so a
    /// camera without attitude draws exactly what it always did), rad, in
    /// [0, 0.2] ([`ATTITUDE_NOISE_STD_RAD`]). `None`: position only.
    #[serde(default)]
    pub attitude_noise_std_rad: Option<f64>,
}

impl CameraParams {
    /// A perfect camera at `rate_hz` (Hz): no latency, noise or dropouts.
    #[must_use]
    pub fn perfect(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            latency_ms: 0.0,
            position_noise_std_m: 0.0,
            dropout_probability: 0.0,
            seed: 0,
            attitude_noise_std_rad: None,
        }
    }

    /// Checks every field against a plant of rate `step_hz` (Hz).
    ///
    /// # Errors
    /// [`PlantError::Invalid`] naming `plant.step_hz`, `camera.rate_hz`, `camera.latency_ms`,
    /// `camera.position_noise_std_m` or `camera.dropout_probability`.
    pub fn validate(&self, step_hz: f64) -> Result<(), PlantError> {
        self.timing(step_hz).map(|_| ())
    }

    fn timing(&self, step_hz: f64) -> Result<(u64, u64, u64), PlantError> {
        let step_ns = timing::step_ns_from_hz("plant.step_hz", step_hz)?;
        let period = timing::period_ticks("camera.rate_hz", self.rate_hz, step_hz)?;
        LATENCY_MS.check("camera.latency_ms", self.latency_ms)?;
        let latency = timing::latency_ticks("camera.latency_ms", self.latency_ms, step_ns)?;
        POSITION_NOISE_STD_M.check("camera.position_noise_std_m", self.position_noise_std_m)?;
        if let Some(a) = self.attitude_noise_std_rad {
            ATTITUDE_NOISE_STD_RAD.check("camera.attitude_noise_std_rad", a)?;
        }
        let p = self.dropout_probability;
        if !(p.is_finite() && (0.0..1.0).contains(&p)) {
            return Err(invalid("camera.dropout_probability", p, "0 <= p < 1"));
        }
        Ok((period, latency, step_ns))
    }
}

/// One camera position fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraReading {
    /// Capture time in ns of plant time.
    pub stamp_ns: u64,
    /// Time the fix becomes visible (`stamp_ns + latency`), in ns of plant time.
    pub publish_ns: u64,
    /// Measured position `χ + noise`, m, inertial frame (e3 down).
    pub position_m: Vector3<f64>,
    /// Always `true` for readings produced by [`CameraModel`]: lost frames produce no
    /// reading at all. The field exists so that consumers and bus messages can carry
    /// "no fix" explicitly.
    pub valid: bool,
    /// Measured attitude `[w, x, y, z]` (body → inertial), when the camera
    /// measures it ([`CameraParams::attitude_noise_std_rad`]).
    pub quaternion_wxyz: Option<[f64; 4]>,
}

/// The camera: sampled by tick index, latency queue of fixed capacity, seeded noise.
///
/// Each frame draws three standard normals (x, y, z) and then one uniform in [0, 1) in that
/// fixed order whatever the parameters; the frame is lost when the uniform is below
/// `dropout_probability`. **A lost frame yields no reading** (`sample` returns `None` at the
/// tick it would have become visible) and is counted by [`CameraModel::dropped_frames`].
#[derive(Debug, Clone)]
pub struct CameraModel {
    params: CameraParams,
    period_ticks: u64,
    latency_ticks: u64,
    step_ns: u64,
    rng: ChaCha8Rng,
    queue: Ring<Pending<CameraReading>>,
    captured: u64,
    dropped: u64,
}

impl CameraModel {
    /// Creates the model for a plant of rate `step_hz` (Hz).
    ///
    /// # Errors
    /// See [`CameraParams::validate`].
    pub fn new(params: CameraParams, step_hz: f64) -> Result<Self, PlantError> {
        let (period_ticks, latency_ticks, step_ns) = params.timing(step_hz)?;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            queue: Ring::new(capacity_for(period_ticks, latency_ticks)),
            params,
            period_ticks,
            latency_ticks,
            step_ns,
            captured: 0,
            dropped: 0,
        })
    }

    /// Call at every plant tick, in increasing order, with the true position (m, inertial)
    /// at that tick.
    ///
    /// When the camera is due (`tick % period_ticks == 0`) a frame is captured and, unless
    /// lost, queued to become visible at `tick + latency_ticks`. Returns the fix that becomes
    /// visible at `tick`, if any (zero latency: the fix captured in this same call). If ticks
    /// were skipped and several fixes are visible, the newest is returned. Never allocates.
    pub fn sample(&mut self, tick: u64, position_m: &Vector3<f64>) -> Option<CameraReading> {
        self.sample_pose(tick, position_m, &[1.0, 0.0, 0.0, 0.0])
    }

    /// [`CameraModel::sample`] of a pose: the same position fix, plus the
    /// attitude `quaternion_wxyz` (body → inertial) measured when
    /// [`CameraParams::attitude_noise_std_rad`] is set.
    pub fn sample_pose(
        &mut self,
        tick: u64,
        position_m: &Vector3<f64>,
        quaternion_wxyz: &[f64; 4],
    ) -> Option<CameraReading> {
        if tick.is_multiple_of(self.period_ticks) {
            let x: f64 = StandardNormal.sample(&mut self.rng);
            let y: f64 = StandardNormal.sample(&mut self.rng);
            let z: f64 = StandardNormal.sample(&mut self.rng);
            let u: f64 = self.rng.random();
            let attitude = self.params.attitude_noise_std_rad.map(|std| {
                let n = Vector3::new(
                    StandardNormal.sample(&mut self.rng),
                    StandardNormal.sample(&mut self.rng),
                    StandardNormal.sample(&mut self.rng),
                );
                let [w, x, y, z] = *quaternion_wxyz;
                let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    w, x, y, z,
                )) * nalgebra::UnitQuaternion::from_scaled_axis(n * std);
                [q.w, q.i, q.j, q.k]
            });
            self.captured += 1;
            if u < self.params.dropout_probability {
                self.dropped += 1;
            } else {
                let publish_tick = tick.saturating_add(self.latency_ticks);
                self.queue.push(Pending {
                    publish_tick,
                    reading: CameraReading {
                        stamp_ns: timing::tick_time_ns(tick, self.step_ns),
                        publish_ns: timing::tick_time_ns(publish_tick, self.step_ns),
                        position_m: position_m
                            + Vector3::new(x, y, z) * self.params.position_noise_std_m,
                        valid: true,
                        quaternion_wxyz: attitude,
                    },
                });
            }
        }
        pop_visible(&mut self.queue, tick)
    }

    /// The first tick ≥ `from` at which [`CameraModel::sample_pose`] has work:
    /// a capture (the next multiple of the camera period) or the publication
    /// of a queued fix (`from` itself when one is overdue). Between two such
    /// ticks a call changes nothing and returns `None`, so a caller may skip
    /// them and hand in their ticks later, in order.
    #[must_use]
    pub fn next_due_tick(&self, from: u64) -> u64 {
        let period = self.period_ticks.max(1);
        let capture = from.div_ceil(period).saturating_mul(period);
        match self.queue.front() {
            Some(p) => p.publish_tick.max(from).min(capture),
            None => capture,
        }
    }

    /// Frames captured so far (including lost ones).
    #[must_use]
    pub fn captured_frames(&self) -> u64 {
        self.captured
    }

    /// Frames lost to dropout so far.
    #[must_use]
    pub fn dropped_frames(&self) -> u64 {
        self.dropped
    }

    /// Plant ticks between frames (`step_hz / rate_hz`).
    #[must_use]
    pub fn period_ticks(&self) -> u64 {
        self.period_ticks
    }

    /// Latency in plant ticks.
    #[must_use]
    pub fn latency_ticks(&self) -> u64 {
        self.latency_ticks
    }

    /// Capacity of the latency queue (frames in flight + 1).
    #[must_use]
    pub fn queue_capacity(&self) -> usize {
        self.queue.capacity()
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> &CameraParams {
        &self.params
    }
}
