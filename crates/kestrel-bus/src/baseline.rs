//! Raw iceoryx2 ping-pong endpoints for latency **baselines** (`kestrel bench`).
//!
//! The data path here is plain iceoryx2 (`loan_uninit` / `send` / `receive`,
//! optionally a `Notifier` / `Listener` pair): none of Kestrel's
//! [`crate::Publisher`], [`crate::Subscriber`] or [`crate::Waiter`] code runs
//! per sample, so the figures measured with it are what iceoryx2 alone costs.
//! Only node creation goes through [`Bus::open`] (instance prefix, root
//! directory, dead-node cleanup), which is outside the measured path.
//!
//! Two processes open the same instance, one as [`RawSide::Ping`] and one as
//! [`RawSide::Pong`]; ping publishes on service `raw_baseline/ping` and
//! subscribes to `raw_baseline/pong`, pong the other way round. The payload is
//! an [`ImuSample`], so baselines use Kestrel's real message size.
//! [`RawTopicEndpoint`] runs the same kind of raw ping-pong on the stack's own
//! `imu` / `actuator_command` topics (the same-load baseline).
//! Bench code only: Kestrel's flight processes must use the typed ports.

use crate::Bus;
use crate::Topic;
use crate::msg::{ActuatorCommand, ImuSample};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::time::Duration;

type RawPub = iceoryx2::port::publisher::Publisher<ipc::Service, ImuSample, ()>;
type RawSub = iceoryx2::port::subscriber::Subscriber<ipc::Service, ImuSample, ()>;

/// Queue depth of the raw baseline subscriber, samples.
const RAW_BUFFER: usize = 16;

/// Which end of a raw ping-pong a process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawSide {
    /// Sends on `raw_baseline/ping`, receives on `raw_baseline/pong`.
    Ping,
    /// Sends on `raw_baseline/pong`, receives on `raw_baseline/ping`.
    Pong,
}

/// A raw iceoryx2 operation failed (message is iceoryx2's error, `Debug`-formatted).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("raw iceoryx2 {what} failed: {reason}")]
pub struct RawError {
    /// The operation, e.g. `"open publish-subscribe service"`, `"send"`.
    pub what: &'static str,
    /// iceoryx2's error.
    pub reason: String,
}

fn raw_err<E: core::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> RawError {
    move |e| RawError {
        what,
        reason: format!("{e:?}"),
    }
}

/// One end of a raw iceoryx2 ping-pong of [`ImuSample`]s. See the module docs.
pub struct RawEndpoint {
    publisher: RawPub,
    subscriber: RawSub,
    notifier: Option<Notifier<ipc::Service>>,
    listener: Option<Listener<ipc::Service>>,
}

impl core::fmt::Debug for RawEndpoint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RawEndpoint")
            .field("events", &self.events())
            .finish_non_exhaustive()
    }
}

impl RawEndpoint {
    /// Create this side's raw ports on `bus`'s iceoryx2 node. With `events`,
    /// every [`send`](Self::send) also notifies an event service and
    /// [`wait`](Self::wait) blocks on a listener; without, `wait` returns at
    /// once (busy polling).
    pub fn open(bus: &Bus, side: RawSide, events: bool) -> Result<Self, RawError> {
        let (tx, rx) = match side {
            RawSide::Ping => ("raw_baseline/ping", "raw_baseline/pong"),
            RawSide::Pong => ("raw_baseline/pong", "raw_baseline/ping"),
        };
        let node = bus.iceoryx2_node();
        let name = |n: &str| ServiceName::new(n).map_err(raw_err("make service name"));
        let pubsub = |n: &str| -> Result<_, RawError> {
            node.service_builder(&name(n)?)
                .publish_subscribe::<ImuSample>()
                .enable_safe_overflow(true)
                .subscriber_max_buffer_size(RAW_BUFFER)
                .open_or_create()
                .map_err(raw_err("open publish-subscribe service"))
        };
        let event = |n: &str| -> Result<_, RawError> {
            node.service_builder(&name(n)?)
                .event()
                .open_or_create()
                .map_err(raw_err("open event service"))
        };
        let publisher = pubsub(tx)?
            .publisher_builder()
            .create()
            .map_err(raw_err("create publisher"))?;
        let subscriber = pubsub(rx)?
            .subscriber_builder()
            .buffer_size(RAW_BUFFER)
            .create()
            .map_err(raw_err("create subscriber"))?;
        let (notifier, listener) = if events {
            (
                Some(
                    event(tx)?
                        .notifier_builder()
                        .create()
                        .map_err(raw_err("create notifier"))?,
                ),
                Some(
                    event(rx)?
                        .listener_builder()
                        .create()
                        .map_err(raw_err("create listener"))?,
                ),
            )
        } else {
            (None, None)
        };
        Ok(Self {
            publisher,
            subscriber,
            notifier,
            listener,
        })
    }

    /// Whether this endpoint notifies / listens for events.
    pub fn events(&self) -> bool {
        self.listener.is_some()
    }

    /// Publish a copy of `msg` (and notify, in event mode).
    pub fn send(&mut self, msg: &ImuSample) -> Result<(), RawError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(raw_err("loan sample"))?;
        sample.write_payload(*msg).send().map_err(raw_err("send"))?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(raw_err("notify"))?;
        }
        Ok(())
    }

    /// The oldest queued sample, if any (never blocks).
    pub fn try_receive(&mut self) -> Result<Option<ImuSample>, RawError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(raw_err("receive"))?
            .map(|s| *s.payload()))
    }

    /// In event mode, block until a notification arrives or `timeout_ns`
    /// (ns) passes, consuming pending notifications; without events, return
    /// at once. Call [`try_receive`](Self::try_receive) afterwards either way.
    pub fn wait(&self, timeout_ns: u64) -> Result<(), RawError> {
        match &self.listener {
            Some(l) => l
                .timed_wait(|_| {}, Duration::from_nanos(timeout_ns))
                .map(|_| ())
                .map_err(raw_err("listener wait")),
            None => {
                core::hint::spin_loop();
                Ok(())
            }
        }
    }
}

/// One end of a raw iceoryx2 ping-pong **on the stack's own topics**
/// (`kestrel bench`'s same-load baseline): it publishes `Tx` on `Tx`'s topic
/// and receives `Rx` on `Rx`'s topic of the instance, e.g. `imu` out and
/// `actuator_command` in for io's stand-in ([`RawIoSide`]), the reverse for
/// attitude's ([`RawAttitudeSide`]). The services are opened (or created)
/// with exactly the topics' quality of service ([`Topic::QOS`], the same
/// builder calls as [`Bus::publisher`] / [`Bus::subscriber`]), so the
/// recorder's ordinary subscribers see and log these samples; only that
/// set-up goes through Kestrel. The data path — loan, send, receive, notify
/// and the listener's wait — is plain iceoryx2, as in [`RawEndpoint`].
pub struct RawTopicEndpoint<Tx: Topic, Rx: Topic> {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, Tx, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, Rx, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    listener: Option<Listener<ipc::Service>>,
}

/// io's stand-in: `ImuSample` out on `imu`, `ActuatorCommand` in on `actuator_command`.
pub type RawIoSide = RawTopicEndpoint<ImuSample, ActuatorCommand>;
/// attitude's stand-in: `ImuSample` in on `imu`, `ActuatorCommand` out on `actuator_command`.
pub type RawAttitudeSide = RawTopicEndpoint<ActuatorCommand, ImuSample>;

impl<Tx: Topic, Rx: Topic> core::fmt::Debug for RawTopicEndpoint<Tx, Rx> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RawTopicEndpoint")
            .field("tx", &Tx::NAME)
            .field("rx", &Rx::NAME)
            .field("events", &self.listener.is_some())
            .finish_non_exhaustive()
    }
}

impl<Tx: Topic, Rx: Topic> RawTopicEndpoint<Tx, Rx> {
    /// Create the raw ports on `bus`'s node. With `events`, every
    /// [`send`](Self::send) also notifies `Tx`'s event service (the one
    /// Kestrel's publishers notify) and [`wait`](Self::wait) blocks on a
    /// listener of `Rx`'s; without, `wait` returns at once (busy polling).
    pub fn open(bus: &Bus, events: bool) -> Result<Self, RawError> {
        let topic_err = |what: &'static str| {
            move |e: crate::TopicError| RawError {
                what,
                reason: e.to_string(),
            }
        };
        let publisher = bus
            .pubsub::<Tx>(Tx::NAME)
            .map_err(topic_err("open publish-subscribe service"))?
            .publisher_builder()
            .create()
            .map_err(raw_err("create publisher"))?;
        let subscriber = bus
            .pubsub::<Rx>(Rx::NAME)
            .map_err(topic_err("open publish-subscribe service"))?
            .subscriber_builder()
            .buffer_size(Rx::QOS.default_buffer)
            .create()
            .map_err(raw_err("create subscriber"))?;
        let (notifier, listener) = if events {
            let ev = |name: &str, q: crate::Qos| {
                bus.event_service(name, q.max_publishers, q.max_subscribers)
                    .map_err(topic_err("open event service"))
            };
            (
                Some(
                    ev(Tx::NAME, Tx::QOS)?
                        .notifier_builder()
                        .create()
                        .map_err(raw_err("create notifier"))?,
                ),
                Some(
                    ev(Rx::NAME, Rx::QOS)?
                        .listener_builder()
                        .create()
                        .map_err(raw_err("create listener"))?,
                ),
            )
        } else {
            (None, None)
        };
        Ok(Self {
            publisher,
            subscriber,
            notifier,
            listener,
        })
    }

    /// Publish a copy of `msg` as given (its `header.seq` included: keep it
    /// 1, 2, 3, … so the recorder counts no loss), and notify in event mode.
    pub fn send(&mut self, msg: &Tx) -> Result<(), RawError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(raw_err("loan sample"))?;
        sample.write_payload(*msg).send().map_err(raw_err("send"))?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(raw_err("notify"))?;
        }
        Ok(())
    }

    /// The oldest queued sample, if any (never blocks).
    pub fn try_receive(&mut self) -> Result<Option<Rx>, RawError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(raw_err("receive"))?
            .map(|s| *s.payload()))
    }

    /// In event mode, block until a notification arrives or `timeout_ns`
    /// passes; without events, return at once. See [`RawEndpoint::wait`].
    pub fn wait(&self, timeout_ns: u64) -> Result<(), RawError> {
        match &self.listener {
            Some(l) => l
                .timed_wait(|_| {}, Duration::from_nanos(timeout_ns))
                .map(|_| ())
                .map_err(raw_err("listener wait")),
            None => {
                core::hint::spin_loop();
                Ok(())
            }
        }
    }
}
