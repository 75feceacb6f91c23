//! The [`Topic`] trait: one impl per message type fixes its service name,
//! iceoryx2 type name and quality of service, so every process agrees.

use crate::msg::{
    ActuatorCommand, AttitudeSetpoint, GpsFix, Header, ImuSample, LockstepAck, PlantTruth,
    PoseSample, PositionSetpoint, ProcessStatus, RejectCounts,
};
use core::fmt::Debug;
use iceoryx2::prelude::ZeroCopySend;

/// Quality of service of a topic (all counts are numbers of samples or ports).
///
/// Overflow is always "safe overflow": when a subscriber's queue is full the
/// oldest sample is overwritten, so the newest always wins and a publisher
/// never blocks; the subscriber sees the loss as a sequence gap
/// ([`crate::Subscriber::lost_samples`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Queue depth of a subscriber created with [`crate::Bus::subscriber`].
    pub default_buffer: usize,
    /// Largest queue depth a subscriber may ask for
    /// ([`crate::Bus::subscriber_with_buffer`]); sizes the shared memory.
    pub max_buffer: usize,
    /// Samples kept by each publisher and delivered to late-joining
    /// subscribers (0 = none).
    pub history: usize,
    /// Maximum number of simultaneous publishers on the topic.
    pub max_publishers: usize,
    /// Maximum number of simultaneous subscribers on the topic.
    pub max_subscribers: usize,
}

/// Deep buffer ceiling for 1 kHz topics: 1 s of samples, so the recorder can
/// read every 100 ms or so and lose nothing.
const FAST_MAX_BUFFER: usize = 1024;
/// Deep buffer ceiling for slow topics (≤ 100 Hz).
const SLOW_MAX_BUFFER: usize = 256;
/// Subscriber ports per topic: consumer(s), recorder, bench, tools.
const MAX_SUBSCRIBERS: usize = 8;

/// A message type that travels on the bus.
///
/// Implemented for every message in [`crate::msg`]. `NAME` is the iceoryx2
/// service name (topic variants append `/suffix`, see
/// [`crate::Bus::publisher_on`]); `TYPE_NAME` must equal the message's
/// `#[type_name]` attribute (checked by a unit test against what iceoryx2
/// stores) and is used in type-mismatch errors.
pub trait Topic: ZeroCopySend + Debug + Copy + 'static {
    /// Service name of the topic, e.g. `"imu"`.
    const NAME: &'static str;
    /// The iceoryx2 type name of the message (includes the layout version).
    const TYPE_NAME: &'static str;
    /// Quality of service of the topic.
    const QOS: Qos;
    /// The message's header.
    fn header(&self) -> &Header;
    /// The message's header, mutable (the publisher writes `seq`).
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! topic {
    ($t:ty, $name:literal, $type_name:literal, $qos:expr) => {
        impl Topic for $t {
            const NAME: &'static str = $name;
            const TYPE_NAME: &'static str = $type_name;
            const QOS: Qos = $qos;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}

/// Single-writer 1 kHz stream: one publisher (a second io/attitude process
/// is refused), deep ceiling for the recorder, no history (stale data is
/// worthless to a late joiner).
const FAST_STREAM: Qos = Qos {
    default_buffer: 16,
    max_buffer: FAST_MAX_BUFFER,
    history: 0,
    max_publishers: 1,
    max_subscribers: MAX_SUBSCRIBERS,
};

topic!(ImuSample, "imu", "kestrel::ImuSample@v2", FAST_STREAM);
topic!(
    ActuatorCommand,
    "actuator_command",
    "kestrel::ActuatorCommand@v2",
    FAST_STREAM
);
topic!(
    PlantTruth,
    "plant_truth",
    "kestrel::PlantTruth@v1",
    FAST_STREAM
);
topic!(
    PoseSample,
    "pose",
    "kestrel::PoseSample@v1",
    Qos {
        default_buffer: 8,
        max_buffer: SLOW_MAX_BUFFER,
        history: 0,
        max_publishers: 1,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);
topic!(
    AttitudeSetpoint,
    "attitude_setpoint",
    "kestrel::AttitudeSetpoint@v1",
    Qos {
        default_buffer: 4,
        max_buffer: SLOW_MAX_BUFFER,
        history: 1,
        max_publishers: 1,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);
topic!(
    PositionSetpoint,
    "position_setpoint",
    "kestrel::PositionSetpoint@v1",
    Qos {
        default_buffer: 4,
        max_buffer: SLOW_MAX_BUFFER,
        history: 1,
        // `kestrel goto` invocations, the launcher, scripted missions.
        max_publishers: 4,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);
topic!(
    ProcessStatus,
    "status",
    "kestrel::ProcessStatus@v1",
    Qos {
        default_buffer: 16,
        max_buffer: SLOW_MAX_BUFFER,
        history: 1,
        // every process publishes on the one status topic
        max_publishers: 8,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);
topic!(
    LockstepAck,
    "lockstep_ack",
    "kestrel::LockstepAck@v2",
    Qos {
        default_buffer: 16,
        max_buffer: FAST_MAX_BUFFER,
        history: 0,
        // one topic per process ("lockstep_ack/vision", ...), one writer each
        max_publishers: 1,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);

topic!(
    GpsFix,
    "gps",
    "kestrel::GpsFix@v1",
    Qos {
        default_buffer: 8,
        max_buffer: SLOW_MAX_BUFFER,
        history: 0,
        max_publishers: 1,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);

topic!(
    RejectCounts,
    "reject_counts",
    "kestrel::RejectCounts@v1",
    Qos {
        default_buffer: 4,
        max_buffer: SLOW_MAX_BUFFER,
        // the exit report: kept for a subscriber that drains after the exit
        history: 1,
        // one per reporting process (guidance; more may report later)
        max_publishers: 4,
        max_subscribers: MAX_SUBSCRIBERS,
    }
);

/// The service name of topic `T` with an optional variant suffix:
/// `"imu"` or `"lockstep_ack/vision"`.
pub(crate) fn service_name<T: Topic>(suffix: Option<&str>) -> String {
    match suffix {
        Some(s) => format!("{}/{}", T::NAME, s),
        None => T::NAME.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: Topic>() {
        let q = T::QOS;
        assert!(q.default_buffer >= 1 && q.default_buffer <= q.max_buffer);
        assert!(q.history <= q.default_buffer, "{}", T::NAME);
        assert!(q.max_publishers >= 1 && q.max_subscribers >= 1);
        assert!(T::TYPE_NAME.starts_with("kestrel::"));
        let v: u32 = T::TYPE_NAME
            .rsplit_once("@v")
            .and_then(|(_, v)| v.parse().ok())
            .unwrap_or(0);
        assert!(
            (1..=crate::msg::MSG_VERSION).contains(&v),
            "{}",
            T::TYPE_NAME
        );
    }

    #[test]
    fn qos_is_consistent_for_every_topic() {
        check::<ImuSample>();
        check::<PoseSample>();
        check::<AttitudeSetpoint>();
        check::<ActuatorCommand>();
        check::<PlantTruth>();
        check::<PositionSetpoint>();
        check::<ProcessStatus>();
        check::<LockstepAck>();
        check::<RejectCounts>();
        check::<GpsFix>();
    }

    #[test]
    fn names_are_distinct() {
        let mut names = [
            ImuSample::NAME,
            PoseSample::NAME,
            AttitudeSetpoint::NAME,
            ActuatorCommand::NAME,
            PlantTruth::NAME,
            PositionSetpoint::NAME,
            ProcessStatus::NAME,
            LockstepAck::NAME,
            RejectCounts::NAME,
            GpsFix::NAME,
        ];
        names.sort_unstable();
        let n = names.len();
        let mut d = names.to_vec();
        d.dedup();
        assert_eq!(d.len(), n);
    }

    #[test]
    fn setpoints_keep_history_for_late_joiners() {
        assert_eq!(PositionSetpoint::QOS.history, 1);
        assert_eq!(AttitudeSetpoint::QOS.history, 1);
    }

    #[test]
    fn header_accessors_reach_the_header() {
        let mut m = ImuSample::default();
        m.header_mut().seq = 7;
        assert_eq!(m.header.seq, 7);
        assert_eq!(m.header().seq, 7);
        assert_eq!(
            service_name::<LockstepAck>(Some("vision")),
            "lockstep_ack/vision"
        );
    }
}
