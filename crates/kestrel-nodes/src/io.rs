//! The io node: sensors out, actuator command in, plant (or hardware) stepping.

use crate::convert::arr3;
use kestrel_bus::msg::{ActuatorCommand, Header, ImuSample, PlantTruth, imu_fields};
use kestrel_plant::{
    ActuatorInput, ImuModel, ImuOutput, ImuParams, Plant, PlantError, PlantParams, RigidBodyState,
    specific_force_mps2,
};

/// Who keeps the io node's time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoClock {
    /// The driver paces plant ticks of `step_ns`: on absolute deadlines in
    /// realtime, as fast as the stack answers in lockstep, back to back
    /// in-process. The simulated plant ([`IoSim`]).
    Driver,
    /// The world outside keeps time: [`IoBackend::step`] returns once the
    /// next sensor sample has arrived (an external simulator that advances
    /// one step per actuator message, or a device's data-ready), and
    /// [`IoBackend::time_ns`] is the world's clock (e.g. HIL_SENSOR
    /// `time_usec`). The driver must not pace on its own deadlines.
    External,
}

/// What went wrong in an io backend ([`BackendFault::kind`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendFaultKind {
    /// The link or device is gone (connection closed, device removed).
    Lost,
    /// A sensor sample was rejected (non-finite or outside physical range);
    /// it was not published.
    SensorRejected,
    /// No sensor sample for `gap_ms` of the backend's time.
    SensorGap {
        /// Gap, ms.
        gap_ms: u32,
    },
    /// The world's clock went backwards; the sample was not published.
    TimeBackwards,
    /// The same world step arrived twice; the duplicate was not published.
    DuplicateStep,
    /// A device refused a read or write (errno).
    Device {
        /// The OS error number.
        errno: i32,
    },
}

/// A fault an io backend reports through [`IoBackend::fault`]. io logs it as
/// [`crate::failsafe::FailsafeEvent::Backend`]; a `fatal` one makes io apply
/// the disarmed output and end the flight (the node is
/// [`crate::graph::Node::finished`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BackendFault {
    /// What went wrong.
    pub kind: BackendFaultKind,
    /// `true` when the flight cannot go on (motors to safe, flight ends).
    pub fatal: bool,
}

impl std::fmt::Display for BackendFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = if self.fatal {
            "failsafe DISARM: io backend"
        } else {
            "io backend"
        };
        match self.kind {
            BackendFaultKind::Lost => write!(f, "{what}: link or device lost"),
            BackendFaultKind::SensorRejected => {
                write!(
                    f,
                    "{what}: sensor sample rejected (non-finite or out of range)"
                )
            }
            BackendFaultKind::SensorGap { gap_ms } => {
                write!(f, "{what}: no sensor sample for {gap_ms} ms")
            }
            BackendFaultKind::TimeBackwards => write!(f, "{what}: sensor time went backwards"),
            BackendFaultKind::DuplicateStep => write!(f, "{what}: duplicated step dropped"),
            BackendFaultKind::Device { errno } => {
                write!(f, "{what}: device error (errno {errno})")
            }
        }
    }
}

/// The io node's backend: the simulated plant ([`IoSim`]), an external
/// simulator or hardware.
///
/// Per plant tick `k` the scheduler calls, in this order: [`IoBackend::sense`]
/// exactly once, [`IoBackend::fault`] until it returns `None`, then
/// [`IoBackend::apply`] for a new command (if any), then [`IoBackend::step`].
pub trait IoBackend {
    /// Sensors at the current tick: the true state (every tick) and the IMU
    /// sample whose latency has elapsed at this tick (if any).
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>);
    /// Latch the newest actuator command (held, zero-order, until replaced).
    fn apply(&mut self, cmd: &ActuatorCommand);
    /// Advance one plant tick with the latched command.
    fn step(&mut self);
    /// Current plant tick `k` (0 at start).
    fn tick(&self) -> u64;
    /// Current time `k · step_ns`, ns (the world's clock for
    /// [`IoClock::External`]).
    fn time_ns(&self) -> u64;
    /// Who paces the ticks. Default: the driver.
    fn clock(&self) -> IoClock {
        IoClock::Driver
    }
    /// The GNSS fix that arrived since the last call, if any (e.g. a
    /// simulator's HIL_GPS); io publishes it at sensing for the flight log.
    /// Default: the backend has no GNSS source.
    fn gps(&mut self) -> Option<kestrel_bus::msg::GpsFix> {
        None
    }
    /// The next fault since the last call (a backend queues them without
    /// allocating). Default: never.
    fn fault(&mut self) -> Option<BackendFault> {
        None
    }
}

/// Simulated io backend: the rigid-body plant (9) with its actuator model and
/// the IMU model. Deterministic for given parameters and seeds.
///
/// IMU samples: with `imu.output = "attitude"` the attitude and rate
/// (`fields_updated = ATTITUDE | GYRO`, the other fields zero); with `"raw"` the
/// gyro, the accelerometer's specific force (from the plant's true specific
/// force, [`kestrel_plant::specific_force_mps2`]) and the magnetometer
/// (`GYRO | ACCEL | MAG`, the quaternion zero).
///
/// With ideal actuators the plant applies the command's `thrust_n` and
/// `torque_nm`; with rotors it applies `rotor_thrust_n` (through the motor lag).
/// A disarmed command (`armed == 0`) applies nothing.
#[derive(Debug)]
pub struct IoSim {
    plant: Plant,
    imu: ImuModel,
    step_ns: u64,
    input: ActuatorInput,
    cmd_header: Header,
    imu_seq: u64,
}

impl IoSim {
    /// A simulator from the plant and IMU parameters and the initial state.
    ///
    /// # Errors
    /// The plant crate's validation error naming the field.
    pub fn new(
        plant: PlantParams,
        initial: RigidBodyState,
        imu: ImuParams,
    ) -> Result<Self, PlantError> {
        let step_hz = plant.step_hz;
        let plant = Plant::new(plant, initial)?;
        let imu = ImuModel::new(imu, step_hz)?;
        let step_ns = kestrel_plant::timing::step_ns_from_hz("plant.step_hz", step_hz)?;
        Ok(Self {
            plant,
            imu,
            step_ns,
            input: ActuatorInput::disarmed(),
            cmd_header: Header::default(),
            imu_seq: 0,
        })
    }

    /// The simulated plant (read only).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Plant step, ns.
    pub fn step_ns(&self) -> u64 {
        self.step_ns
    }
}

impl IoBackend for IoSim {
    fn sense(&mut self) -> (PlantTruth, Option<ImuSample>) {
        let tick = self.plant.tick();
        let state = *self.plant.state();
        let applied = self.plant.applied();
        let truth = PlantTruth {
            header: Header {
                stamp_ns: self.plant.time_ns(),
                seq: tick + 1,
                source_stamp_ns: self.cmd_header.stamp_ns,
                source_seq: self.cmd_header.seq,
            },
            command_imu_stamp_ns: self.cmd_header.source_stamp_ns,
            position_m: arr3(&state.position_m),
            velocity_mps: arr3(&state.velocity_mps),
            quaternion_wxyz: state.quaternion_wxyz(),
            angular_rate_rps: arr3(&state.angular_rate_rps),
            applied_thrust_n: applied.thrust_n,
            applied_torque_nm: arr3(&applied.torque_nm),
            rotor_thrust_n: applied.rotor_thrust_n,
            ground_contact: u32::from(self.plant.ground_contact()),
            armed: u32::from(self.input.armed),
        };
        let f_true = specific_force_mps2(&self.plant);
        let imu = self.imu.sample_raw(tick, &state, &f_true).map(|r| {
            self.imu_seq += 1;
            let raw = r.output == ImuOutput::Raw;
            ImuSample {
                header: Header {
                    stamp_ns: r.stamp_ns,
                    seq: self.imu_seq,
                    // The PlantTruth of the tick the reading was taken at.
                    source_stamp_ns: r.stamp_ns,
                    source_seq: r.stamp_ns / self.step_ns + 1,
                },
                publish_ns: r.publish_ns,
                quaternion_wxyz: if raw { [0.0; 4] } else { r.quaternion_wxyz },
                angular_rate_rps: arr3(&r.angular_rate_rps),
                specific_force_mps2: arr3(&r.specific_force_mps2),
                magnetic_field_gauss: arr3(&r.magnetic_field_gauss),
                fields_updated: if raw {
                    imu_fields::RAW_IMU
                } else {
                    imu_fields::ATTITUDE_IMU
                },
                reserved: 0,
            }
        });
        (truth, imu)
    }

    fn apply(&mut self, cmd: &ActuatorCommand) {
        self.cmd_header = cmd.header;
        let t = cmd.torque_nm;
        self.input = ActuatorInput {
            thrust_n: cmd.thrust_n,
            torque_nm: nalgebra::Vector3::new(t[0], t[1], t[2]),
            rotor_thrust_n: cmd.rotor_thrust_n,
            armed: cmd.armed != 0,
        };
    }

    fn step(&mut self) {
        self.plant.step(&self.input);
    }

    fn tick(&self) -> u64 {
        self.plant.tick()
    }

    fn time_ns(&self) -> u64 {
        self.plant.time_ns()
    }
}
