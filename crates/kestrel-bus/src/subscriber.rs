//! Typed [`Subscriber`] with gap counting and staleness helpers.

use crate::bus::{Bus, TopicError};
use crate::topic::Topic;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event;
use std::rc::Rc;

/// Why a [`Subscriber`] could not be created.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SubscriberError {
    /// The topic (or its event service) could not be opened.
    #[error(transparent)]
    Topic(#[from] TopicError),
    /// The requested queue depth is outside `1 ..= T::QOS.max_buffer`.
    #[error("subscriber buffer {requested} for topic {topic:?} is outside 1..={max}")]
    InvalidBuffer {
        /// Topic name.
        topic: String,
        /// Requested depth (samples).
        requested: usize,
        /// Allowed maximum (samples).
        max: usize,
    },
    /// iceoryx2 refused to create the port (e.g. too many subscribers).
    #[error("cannot create subscriber on topic {topic:?}: {reason}")]
    Port {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// Why receiving failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReceiveError {
    /// iceoryx2 could not receive (connection to a publisher failed, ...).
    #[error("cannot receive on topic {topic:?}: {reason:?}")]
    Receive {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: iceoryx2::port::ReceiveError,
    },
    /// iceoryx2 could not connect to a publisher while checking the queue.
    #[error("cannot connect to a publisher of topic {topic:?}: {reason:?}")]
    Connection {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: iceoryx2::port::update_connections::ConnectionFailure,
    },
}

/// The raw iceoryx2 subscriber, shared with a [`crate::Waiter`] that polls it.
pub(crate) type RawSubscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;

/// Something a waiter can poll for queued samples.
pub(crate) trait Probe: core::fmt::Debug {
    fn has_samples(&self) -> Result<bool, iceoryx2::port::update_connections::ConnectionFailure>;
}

impl<T: Topic> Probe for RawSubscriber<T> {
    fn has_samples(&self) -> Result<bool, iceoryx2::port::update_connections::ConnectionFailure> {
        RawSubscriber::<T>::has_samples(self)
    }
}

/// Publishers tracked per subscriber for gap counting (≥ max publishers of
/// any topic).
const MAX_ORIGINS: usize = 8;

/// Subscriber of `T` on one topic.
///
/// The queue holds up to [`Subscriber::buffer_size`] samples; when full the
/// oldest is overwritten (newest wins). Every received sample's
/// `header.seq` is compared with the previous one **from the same
/// publisher**, so samples overwritten in the queue (or lost upstream) show
/// up in [`Subscriber::lost_samples`]; a new publisher (e.g. a restarted
/// process) starts a new sequence and is not counted as loss, nor is the
/// history a late joiner missed.
#[derive(Debug)]
pub struct Subscriber<T: Topic> {
    port: Rc<RawSubscriber<T>>,
    event: Option<event::PortFactory<ipc::Service>>,
    topic: String,
    newest: Option<T>,
    origins: [Option<(UniquePublisherId, u64)>; MAX_ORIGINS],
    next_origin_slot: usize,
    received: u64,
    lost: u64,
}

impl<T: Topic> Subscriber<T> {
    pub(crate) fn new(bus: &Bus, topic: String, buffer: usize) -> Result<Self, SubscriberError> {
        let max = T::QOS.max_buffer;
        if buffer == 0 || buffer > max {
            return Err(SubscriberError::InvalidBuffer {
                topic,
                requested: buffer,
                max,
            });
        }
        let service = bus.pubsub::<T>(&topic)?;
        let port = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| SubscriberError::Port {
                topic: topic.clone(),
                reason: format!("{e:?}"),
            })?;
        let event = if bus.events_enabled() {
            Some(bus.event_service(&topic, T::QOS.max_publishers, T::QOS.max_subscribers)?)
        } else {
            None
        };
        Ok(Self {
            port: Rc::new(port),
            event,
            topic,
            newest: None,
            origins: [None; MAX_ORIGINS],
            next_origin_slot: 0,
            received: 0,
            lost: 0,
        })
    }

    fn account(&mut self, origin: UniquePublisherId, seq: u64) {
        self.received += 1;
        for (id, last) in self.origins.iter_mut().flatten() {
            if *id == origin {
                if seq > *last + 1 {
                    self.lost += seq - *last - 1;
                }
                *last = seq;
                return;
            }
        }
        self.origins[self.next_origin_slot] = Some((origin, seq));
        self.next_origin_slot = (self.next_origin_slot + 1) % MAX_ORIGINS;
    }

    fn recv_err(&self, reason: iceoryx2::port::ReceiveError) -> ReceiveError {
        ReceiveError::Receive {
            topic: self.topic.clone(),
            reason,
        }
    }

    /// The next queued sample in publish order, or `None` if the queue is
    /// empty.
    pub fn receive(&mut self) -> Result<Option<T>, ReceiveError> {
        match self.port.receive() {
            Ok(Some(s)) => {
                let v = *s.payload();
                let origin = s.origin();
                drop(s);
                self.account(origin, v.header().seq);
                self.newest = Some(v);
                Ok(Some(v))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(self.recv_err(e)),
        }
    }

    /// Drain the queue and return the newest sample, or `None` if nothing
    /// new arrived since the last call. Older queued samples are discarded
    /// (but still counted for gaps).
    pub fn latest(&mut self) -> Result<Option<T>, ReceiveError> {
        let mut out = None;
        while let Some(v) = self.receive()? {
            out = Some(v);
        }
        Ok(out)
    }

    /// Call `f` on every queued sample in order (read in place from shared
    /// memory); returns how many there were.
    pub fn drain<F: FnMut(&T)>(&mut self, mut f: F) -> Result<usize, ReceiveError> {
        let mut n = 0;
        loop {
            match self.port.receive() {
                Ok(Some(s)) => {
                    let p: &T = s.payload();
                    f(p);
                    let (origin, seq, v) = (s.origin(), p.header().seq, *p);
                    drop(s);
                    self.account(origin, seq);
                    self.newest = Some(v);
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(self.recv_err(e)),
            }
        }
    }

    /// Same as [`Subscriber::drain`].
    pub fn for_each<F: FnMut(&T)>(&mut self, f: F) -> Result<usize, ReceiveError> {
        self.drain(f)
    }

    /// Whether samples are queued (does not consume them).
    pub fn has_samples(&self) -> Result<bool, ReceiveError> {
        self.port
            .has_samples()
            .map_err(|reason| ReceiveError::Connection {
                topic: self.topic.clone(),
                reason,
            })
    }

    /// The newest sample ever received by this subscriber (kept after it
    /// was returned), e.g. the setpoint the attitude loop holds.
    pub fn last(&self) -> Option<&T> {
        self.newest.as_ref()
    }

    /// Samples lost to sequence gaps so far (overwritten in the queue or
    /// never delivered), summed over publishers.
    pub fn lost_samples(&self) -> u64 {
        self.lost
    }

    /// Samples received so far.
    pub fn received_samples(&self) -> u64 {
        self.received
    }

    /// Age (ns) of the newest received sample at `now_ns`:
    /// `now_ns − header.stamp_ns` (0 if the stamp is in the future), or
    /// `None` if nothing was received. Both in the same clock (monotonic or
    /// sim time).
    pub fn age_ns(&self, now_ns: u64) -> Option<u64> {
        self.newest
            .as_ref()
            .map(|m| now_ns.saturating_sub(m.header().stamp_ns))
    }

    /// `true` if nothing was received yet or the newest sample is older than
    /// `timeout_ns` at `now_ns` (age strictly greater than the timeout).
    pub fn is_stale(&self, now_ns: u64, timeout_ns: u64) -> bool {
        self.age_ns(now_ns).is_none_or(|a| a > timeout_ns)
    }

    /// Queue depth of this subscriber (samples).
    pub fn buffer_size(&self) -> usize {
        self.port.buffer_size()
    }

    /// Topic (service) name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    pub(crate) fn probe(&self) -> Rc<dyn Probe> {
        self.port.clone()
    }

    pub(crate) fn listener(&self) -> Option<Result<Listener<ipc::Service>, String>> {
        self.event
            .as_ref()
            .map(|ev| ev.listener_builder().create().map_err(|e| format!("{e:?}")))
    }
}
