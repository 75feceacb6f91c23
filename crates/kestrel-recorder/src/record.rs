//! Topics, the [`Recordable`] trait and its impls for every bus message.
//!
//! The JSON mapping uses serde's remote derive against the structs of
//! `kestrel_bus::msg`: every field is listed with its exact name and type,
//! and a field added to or removed from a message fails to compile here,
//! so the log can never silently drop a field.

use kestrel_bus::msg::{
    ActuatorCommand, AttitudeSetpoint, GpsFix, Header, ImuSample, LockstepAck, PlantTruth,
    PoseSample, PositionSetpoint, ProcessStatus, STATUS_TEXT_LEN,
};
use prost_types::DescriptorProto;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::proto::{self, Kind, ProtoError, ProtoField, ProtoMessage};

/// A channel of the flight log. Its MCAP topic name is [`Topic::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `/imu`: [`ImuSample`].
    Imu,
    /// `/pose`: [`PoseSample`].
    Pose,
    /// `/attitude_setpoint`: [`AttitudeSetpoint`].
    AttitudeSetpoint,
    /// `/actuator_command`: [`ActuatorCommand`].
    ActuatorCommand,
    /// `/plant_truth`: [`PlantTruth`].
    PlantTruth,
    /// `/position_setpoint`: [`PositionSetpoint`].
    PositionSetpoint,
    /// `/status`: [`ProcessStatus`] (all processes on one channel; see its `process` field).
    Status,
    /// `/lockstep_ack`: [`LockstepAck`] (all processes on one channel).
    LockstepAck,
    /// `/event`: [`LogEvent`] (log lines and failsafe events, with a level).
    Event,
    /// `/gps`: [`GpsFix`] (io's GNSS source, e.g. a simulator's HIL_GPS).
    Gps,
}

impl Topic {
    /// Every topic, in channel order.
    pub const ALL: [Topic; 10] = [
        Topic::Imu,
        Topic::Pose,
        Topic::AttitudeSetpoint,
        Topic::ActuatorCommand,
        Topic::PlantTruth,
        Topic::PositionSetpoint,
        Topic::Status,
        Topic::LockstepAck,
        Topic::Event,
        Topic::Gps,
    ];

    /// MCAP topic name, e.g. `"/imu"`.
    pub const fn name(self) -> &'static str {
        match self {
            Topic::Imu => "/imu",
            Topic::Pose => "/pose",
            Topic::AttitudeSetpoint => "/attitude_setpoint",
            Topic::ActuatorCommand => "/actuator_command",
            Topic::PlantTruth => "/plant_truth",
            Topic::PositionSetpoint => "/position_setpoint",
            Topic::Status => "/status",
            Topic::LockstepAck => "/lockstep_ack",
            Topic::Event => "/event",
            Topic::Gps => "/gps",
        }
    }

    /// Schema name (the message type), e.g. `"kestrel.ImuSample"`.
    pub const fn schema_name(self) -> &'static str {
        match self {
            Topic::Imu => "kestrel.ImuSample",
            Topic::Pose => "kestrel.PoseSample",
            Topic::AttitudeSetpoint => "kestrel.AttitudeSetpoint",
            Topic::ActuatorCommand => "kestrel.ActuatorCommand",
            Topic::PlantTruth => "kestrel.PlantTruth",
            Topic::PositionSetpoint => "kestrel.PositionSetpoint",
            Topic::Status => "kestrel.ProcessStatus",
            Topic::LockstepAck => "kestrel.LockstepAck",
            Topic::Event => "kestrel.LogEvent",
            Topic::Gps => "kestrel.GpsFix",
        }
    }

    /// Position in [`Topic::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The topic with MCAP name `name` (`"/imu"`), if any.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// A message the [`crate::FlightRecorder`] can log: a bus message struct or a
/// [`LogEvent`].
pub trait Recordable: Sized {
    /// The channel it is logged on.
    const TOPIC: Topic;
    /// Append its JSON form to `out` (field names as in the struct).
    fn write_json(&self, out: &mut Vec<u8>) -> serde_json::Result<()>;
    /// Rebuild it from its JSON form (as written by [`write_json`](Self::write_json)).
    fn from_json(value: &serde_json::Value) -> serde_json::Result<Self>;
    /// Append its protobuf (proto3) form to `out`, message type
    /// [`Topic::schema_name`] of [`crate::file_descriptor_set`].
    fn write_proto(&self, out: &mut Vec<u8>);
    /// Rebuild it from its protobuf form (unknown fields are skipped, absent
    /// ones take their proto3 default).
    fn from_proto(bytes: &[u8]) -> Result<Self, ProtoError>;
    /// MCAP log time, ns: `header.stamp_ns` (when the data was taken).
    fn log_time_ns(&self) -> u64;
    /// MCAP publish time, ns: the message's publish/receive stamp where it
    /// has one, else [`log_time_ns`](Self::log_time_ns).
    fn publish_time_ns(&self) -> u64 {
        self.log_time_ns()
    }
    /// MCAP sequence: `header.seq` truncated to 32 bits (0 if none).
    fn sequence(&self) -> u32;
    /// A representative instance (all defaults), used to derive the JSON Schema.
    fn schema_sample() -> Self;
}

/// The field tables: **one line per field** gives its JSON name (the struct
/// field's), its type and its protobuf field number. The macro generates
/// the serde mapping (JSON), the protobuf encoder/decoder and the protobuf
/// descriptor from the same line, so the encodings cannot disagree.
///
/// Adding a field to a bus message = adding its line here with the next
/// free field number (the serde remote mapping fails to compile until the
/// line exists, so no field is ever silently dropped from the log). Never
/// reuse or renumber a field number: old logs stay readable.
macro_rules! message_table {
    (@serde $remote:literal, $def:ident;
        $( $(#[$attr:meta])* $field:ident : $fty:ty = $num:literal ),* $(,)?
    ) => {
        #[derive(Serialize, Deserialize)]
        #[serde(remote = $remote, deny_unknown_fields)]
        struct $def {
            $( $(#[$attr])* $field: $fty, )*
        }
    };
    ($t:ty, $pname:literal, remote($remote:literal, $def:ident); $($fields:tt)*) => {
        message_table!(@serde $remote, $def; $($fields)*);
        message_table!($t, $pname; $($fields)*);
    };
    ($t:ty, $pname:literal;
        $( $(#[$attr:meta])* $field:ident : $fty:ty = $num:literal ),* $(,)?
    ) => {
        impl ProtoMessage for $t {
            const PROTO_NAME: &'static str = $pname;
            fn zeroed() -> Self {
                let mut m = Self::default();
                $( m.$field = <$fty as ProtoField>::zero(); )*
                m
            }
            #[inline]
            fn encode_fields(&self, out: &mut Vec<u8>) {
                $( <$fty as ProtoField>::encode(&self.$field, $num, out); )*
            }
            fn merge_field(
                &mut self,
                num: u32,
                wire: u8,
                buf: &mut &[u8],
            ) -> Result<bool, ProtoError> {
                match num {
                    $( $num => <$fty as ProtoField>::merge(&mut self.$field, wire, buf)
                        .map_err(|what| ProtoError {
                            message: $pname,
                            field: stringify!($field),
                            what,
                        })?, )*
                    _ => return Ok(false),
                }
                Ok(true)
            }
            fn descriptor() -> DescriptorProto {
                DescriptorProto {
                    name: Some($pname.trim_start_matches("kestrel.").into()),
                    field: vec![
                        $( proto::field(stringify!($field), $num, <$fty as ProtoField>::KIND), )*
                    ],
                    ..DescriptorProto::default()
                }
            }
        }
    };
}

message_table!(Header, "kestrel.Header", remote("Header", HeaderDef);
    stamp_ns: u64 = 1,
    seq: u64 = 2,
    source_stamp_ns: u64 = 3,
    source_seq: u64 = 4,
);

impl ProtoField for Header {
    const KIND: Kind = Kind::Message(".kestrel.Header");
    fn zero() -> Self {
        Header::zeroed()
    }
    #[inline]
    fn encode(&self, num: u32, out: &mut Vec<u8>) {
        proto::encode_nested(self, num, out);
    }
    fn merge(&mut self, wire: u8, buf: &mut &[u8]) -> Result<(), String> {
        proto::merge_nested(self, wire, buf)
    }
}

message_table!(ImuSample, "kestrel.ImuSample", remote("ImuSample", ImuSampleDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    publish_ns: u64 = 2,
    quaternion_wxyz: [f64; 4] = 3,
    angular_rate_rps: [f64; 3] = 4,
    specific_force_mps2: [f64; 3] = 5,
    magnetic_field_gauss: [f64; 3] = 6,
    fields_updated: u32 = 7,
    reserved: u32 = 8,
);

message_table!(PoseSample, "kestrel.PoseSample", remote("PoseSample", PoseSampleDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    receive_ns: u64 = 2,
    position_m: [f64; 3] = 3,
    quaternion_wxyz: [f64; 4] = 4,
    position_std_m: f64 = 5,
    valid: u32 = 6,
    has_attitude: u32 = 7,
);

message_table!(AttitudeSetpoint, "kestrel.AttitudeSetpoint",
    remote("AttitudeSetpoint", AttitudeSetpointDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    thrust_n: f64 = 2,
    thrust_vector_n: [f64; 3] = 3,
    rd_row_major: [f64; 9] = 4,
    omega_d_rps: [f64; 3] = 5,
    position_error_m: [f64; 3] = 6,
    virtual_state_m: [f64; 3] = 7,
    yaw_d_rad: f64 = 8,
    limit_flags: u32 = 9,
    mode: u32 = 10,
);

message_table!(ActuatorCommand, "kestrel.ActuatorCommand",
    remote("ActuatorCommand", ActuatorCommandDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    setpoint_stamp_ns: u64 = 2,
    setpoint_seq: u64 = 3,
    pose_stamp_ns: u64 = 4,
    thrust_n: f64 = 5,
    torque_nm: [f64; 3] = 6,
    rotor_thrust_n: [f64; 4] = 7,
    armed: u32 = 8,
    mode: u32 = 9,
    saturation_flags: u32 = 10,
    reserved: u32 = 11,
    attitude_wxyz: [f64; 4] = 12,
    angular_rate_rps: [f64; 3] = 13,
    gyro_bias_estimate_rps: [f64; 3] = 14,
);

message_table!(PlantTruth, "kestrel.PlantTruth", remote("PlantTruth", PlantTruthDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    command_imu_stamp_ns: u64 = 2,
    position_m: [f64; 3] = 3,
    velocity_mps: [f64; 3] = 4,
    quaternion_wxyz: [f64; 4] = 5,
    angular_rate_rps: [f64; 3] = 6,
    applied_thrust_n: f64 = 7,
    applied_torque_nm: [f64; 3] = 8,
    rotor_thrust_n: [f64; 4] = 9,
    ground_contact: u32 = 10,
    armed: u32 = 11,
);

message_table!(PositionSetpoint, "kestrel.PositionSetpoint",
    remote("PositionSetpoint", PositionSetpointDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    position_m: [f64; 3] = 2,
    yaw_rad: f64 = 3,
);

message_table!(ProcessStatus, "kestrel.ProcessStatus", remote("ProcessStatus", ProcessStatusDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    loop_count: u64 = 2,
    overruns: u64 = 3,
    missed_samples: u64 = 4,
    rejected_inputs: u64 = 5,
    failsafe_events: u64 = 6,
    worst_latency_ns: u64 = 7,
    achieved_rate_hz: f64 = 8,
    configured_rate_hz: f64 = 9,
    process: u32 = 10,
    mode: u32 = 11,
    pid: u32 = 12,
    last_error_len: u32 = 13,
    #[serde(with = "status_text")]
    last_error: [u8; STATUS_TEXT_LEN] = 14,
);

message_table!(LockstepAck, "kestrel.LockstepAck", remote("LockstepAck", LockstepAckDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    tick: u64 = 2,
    process: u32 = 3,
    flags: u32 = 4,
);

message_table!(GpsFix, "kestrel.GpsFix", remote("GpsFix", GpsFixDef);
    #[serde(with = "HeaderDef")]
    header: Header = 1,
    latitude_deg: f64 = 2,
    longitude_deg: f64 = 3,
    altitude_msl_m: f64 = 4,
    velocity_ned_mps: [f64; 3] = 5,
    #[serde(with = "nan_as_null")]
    ground_speed_mps: f64 = 6,
    #[serde(with = "nan_as_null")]
    course_deg: f64 = 7,
    #[serde(with = "nan_as_null")]
    hdop: f64 = 8,
    #[serde(with = "nan_as_null")]
    vdop: f64 = 9,
    fix_type: u32 = 10,
    satellites_visible: u32 = 11,
);

message_table!(LogEvent, "kestrel.LogEvent";
    stamp_ns: u64 = 1,
    level: EventLevel = 2,
    process: u32 = 3,
    kind: String = 4,
    text: String = 5,
);

/// An `f64` that may be NaN ("unknown") as JSON: NaN is written as `null`
/// (JSON has no NaN) and `null` reads back as NaN.
mod nan_as_null {
    use super::*;

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_nan() {
            s.serialize_none()
        } else {
            s.serialize_f64(*v)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// `ProcessStatus::last_error` as a JSON string: the bytes up to the first
/// NUL (at most [`STATUS_TEXT_LEN`]), lossily decoded as UTF-8; read back as
/// those bytes, zero-padded. (The text's length is its own field,
/// `last_error_len`.) Round-trips exactly for text stored with
/// `ProcessStatus::set_last_error`.
mod status_text {
    use super::*;

    pub fn serialize<S: Serializer>(
        bytes: &[u8; STATUS_TEXT_LEN],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let n = bytes
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(STATUS_TEXT_LEN);
        s.serialize_str(&String::from_utf8_lossy(&bytes[..n]))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[u8; STATUS_TEXT_LEN], D::Error> {
        let text = String::deserialize(d)?;
        let b = text.as_bytes();
        if b.len() > STATUS_TEXT_LEN {
            return Err(serde::de::Error::invalid_length(
                b.len(),
                &"at most STATUS_TEXT_LEN (96) bytes",
            ));
        }
        let mut out = [0u8; STATUS_TEXT_LEN];
        out[..b.len()].copy_from_slice(b);
        Ok(out)
    }
}

macro_rules! recordable {
    ($t:ty, $def:ident, $topic:expr, publish = |$m:ident| $publish:expr) => {
        impl Recordable for $t {
            const TOPIC: Topic = $topic;
            fn write_json(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
                $def::serialize(self, &mut serde_json::Serializer::new(out))
            }
            fn from_json(value: &serde_json::Value) -> serde_json::Result<Self> {
                $def::deserialize(value)
            }
            #[inline]
            fn write_proto(&self, out: &mut Vec<u8>) {
                self.encode_fields(out)
            }
            fn from_proto(bytes: &[u8]) -> Result<Self, ProtoError> {
                <$t as ProtoMessage>::decode_proto(bytes)
            }
            fn log_time_ns(&self) -> u64 {
                self.header.stamp_ns
            }
            fn publish_time_ns(&self) -> u64 {
                let $m = self;
                $publish
            }
            fn sequence(&self) -> u32 {
                self.header.seq as u32
            }
            fn schema_sample() -> Self {
                <$t>::default()
            }
        }
    };
}

recordable!(
    ImuSample,
    ImuSampleDef,
    Topic::Imu,
    publish = |m| m.publish_ns
);
recordable!(
    PoseSample,
    PoseSampleDef,
    Topic::Pose,
    publish = |m| m.receive_ns
);
recordable!(
    AttitudeSetpoint,
    AttitudeSetpointDef,
    Topic::AttitudeSetpoint,
    publish = |m| m.header.stamp_ns
);
recordable!(
    ActuatorCommand,
    ActuatorCommandDef,
    Topic::ActuatorCommand,
    publish = |m| m.header.stamp_ns
);
recordable!(
    PlantTruth,
    PlantTruthDef,
    Topic::PlantTruth,
    publish = |m| m.header.stamp_ns
);
recordable!(
    PositionSetpoint,
    PositionSetpointDef,
    Topic::PositionSetpoint,
    publish = |m| m.header.stamp_ns
);
recordable!(
    ProcessStatus,
    ProcessStatusDef,
    Topic::Status,
    publish = |m| m.header.stamp_ns
);
recordable!(
    LockstepAck,
    LockstepAckDef,
    Topic::LockstepAck,
    publish = |m| m.header.stamp_ns
);
recordable!(
    GpsFix,
    GpsFixDef,
    Topic::Gps,
    publish = |m| m.header.stamp_ns
);

/// Severity of a [`LogEvent`] (JSON: `"debug"`, `"info"`, `"warn"`, `"error"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventLevel {
    /// Diagnostic detail (protobuf enum value 0).
    Debug = 0,
    /// Normal event (start, stop, mode change) (1).
    #[default]
    Info = 1,
    /// Something degraded but handled (late sample, refused RT setting) (2).
    Warn = 2,
    /// A failure or failsafe (3).
    Error = 3,
}

impl EventLevel {
    /// Every level, in protobuf enum value order.
    pub const ALL: [EventLevel; 4] = [
        EventLevel::Debug,
        EventLevel::Info,
        EventLevel::Warn,
        EventLevel::Error,
    ];

    /// Lower-case name, as in the JSON form and (upper-cased) the protobuf enum.
    pub const fn name(self) -> &'static str {
        match self {
            EventLevel::Debug => "debug",
            EventLevel::Info => "info",
            EventLevel::Warn => "warn",
            EventLevel::Error => "error",
        }
    }
}

/// A log line or failsafe event on the `/event` channel.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogEvent {
    /// When it happened, ns (same clock as the message stamps); MCAP log time.
    pub stamp_ns: u64,
    /// Severity.
    pub level: EventLevel,
    /// The process it concerns, one of `kestrel_bus::msg::process_id`.
    pub process: u32,
    /// Short machine-friendly kind, e.g. `"failsafe"`, `"log"`, `"process_exit"`.
    pub kind: String,
    /// Human-readable text.
    pub text: String,
}

impl Recordable for LogEvent {
    const TOPIC: Topic = Topic::Event;
    fn write_json(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
        serde_json::to_writer(out, self)
    }
    fn from_json(value: &serde_json::Value) -> serde_json::Result<Self> {
        LogEvent::deserialize(value)
    }
    fn write_proto(&self, out: &mut Vec<u8>) {
        self.encode_fields(out)
    }
    fn from_proto(bytes: &[u8]) -> Result<Self, ProtoError> {
        <LogEvent as ProtoMessage>::decode_proto(bytes)
    }
    fn log_time_ns(&self) -> u64 {
        self.stamp_ns
    }
    fn sequence(&self) -> u32 {
        0
    }
    fn schema_sample() -> Self {
        LogEvent::default()
    }
}
