//! Typed, zero-copy [`Publisher`].

use crate::bus::{Bus, TopicError};
use crate::topic::Topic;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

/// Why a [`Publisher`] could not be created.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PublisherError {
    /// The topic (or its event service) could not be opened.
    #[error(transparent)]
    Topic(#[from] TopicError),
    /// The topic already has its maximum number of publishers
    /// (`T::QOS.max_publishers`; single-writer topics allow one).
    #[error("topic {topic:?} already has its maximum of {max} publisher(s)")]
    TooManyPublishers {
        /// Topic name.
        topic: String,
        /// The limit.
        max: usize,
    },
    /// iceoryx2 refused to create the port.
    #[error("cannot create publisher on topic {topic:?}: {reason}")]
    Port {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// Why [`Publisher::publish`] failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// No shared-memory slot could be loaned.
    #[error("cannot loan a sample on topic {topic:?}: {reason:?}")]
    Loan {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: iceoryx2::port::LoanError,
    },
    /// The sample could not be delivered.
    #[error("cannot send on topic {topic:?}: {reason:?}")]
    Send {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: iceoryx2::port::SendError,
    },
    /// Connecting to (new) subscribers failed.
    #[error("cannot connect to subscribers of topic {topic:?}: {reason:?}")]
    Connection {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: iceoryx2::port::update_connections::ConnectionFailure,
    },
    /// The sample was delivered but the event notification failed.
    #[error("sample sent on topic {topic:?} but notify failed: {reason:?}")]
    Notify {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: iceoryx2::port::notifier::NotifierNotifyError,
    },
}

/// Publisher of `T` on one topic.
///
/// [`Publisher::publish`] stamps `header.seq` (1, 2, 3, … per publisher) and
/// writes the sample straight into a loaned shared-memory slot
/// (`loan_uninit` + `write_payload`): no allocation, no copy beyond the one
/// into shared memory. With event mode on it then wakes the topic's
/// listeners (one notify; a syscall per listening process).
#[derive(Debug)]
pub struct Publisher<T: Topic> {
    port: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    seq: u64,
    topic: String,
}

impl<T: Topic> Publisher<T> {
    pub(crate) fn new(bus: &Bus, topic: String) -> Result<Self, PublisherError> {
        let service = bus.pubsub::<T>(&topic)?;
        let port = service.publisher_builder().create().map_err(|e| {
            use iceoryx2::port::publisher::PublisherCreateError as P;
            match e {
                P::ExceedsMaxSupportedPublishers => PublisherError::TooManyPublishers {
                    topic: topic.clone(),
                    max: T::QOS.max_publishers,
                },
                e => PublisherError::Port {
                    topic: topic.clone(),
                    reason: format!("{e:?}"),
                },
            }
        })?;
        let notifier = if bus.events_enabled() {
            let ev = bus.event_service(&topic, T::QOS.max_publishers, T::QOS.max_subscribers)?;
            Some(
                ev.notifier_builder()
                    .create()
                    .map_err(|e| PublisherError::Port {
                        topic: format!("{topic} (event)"),
                        reason: format!("{e:?}"),
                    })?,
            )
        } else {
            None
        };
        Ok(Self {
            port,
            notifier,
            seq: 0,
            topic,
        })
    }

    /// Publish `msg` with `header.seq` replaced by the next sequence number,
    /// which is returned (first sample: 1). All other fields, including the
    /// stamps, are sent as given. A failed send does not consume a number.
    pub fn publish(&mut self, msg: &T) -> Result<u64, SendError> {
        let seq = self.seq + 1;
        let mut value = *msg;
        value.header_mut().seq = seq;
        let sample = self.port.loan_uninit().map_err(|reason| SendError::Loan {
            topic: self.topic.clone(),
            reason,
        })?;
        let sample = sample.write_payload(value);
        sample.send().map_err(|reason| SendError::Send {
            topic: self.topic.clone(),
            reason,
        })?;
        self.seq = seq;
        if let Some(n) = &self.notifier {
            n.notify().map_err(|reason| SendError::Notify {
                topic: self.topic.clone(),
                reason,
            })?;
        }
        Ok(seq)
    }

    /// Deliver this publisher's history (`T::QOS.history` newest samples) to
    /// subscribers that joined since the last publish or call. iceoryx2
    /// pushes history from the publisher side, so a late joiner gets it on
    /// the publisher's next `publish` or `deliver_history`; a publisher that
    /// publishes rarely (e.g. `kestrel goto`) should call this every loop
    /// while it waits. History lives in the publisher's memory: it is gone
    /// once the publisher is dropped. Cheap when nobody joined (one shared
    /// counter compare).
    pub fn deliver_history(&self) -> Result<(), SendError> {
        self.port
            .update_connections()
            .map_err(|reason| SendError::Connection {
                topic: self.topic.clone(),
                reason,
            })
    }

    /// Sequence number of the last published sample (0 = none yet).
    pub fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Topic (service) name, e.g. `"imu"` or `"lockstep_ack/vision"`.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Whether this publisher notifies the topic's event service.
    pub fn notifies(&self) -> bool {
        self.notifier.is_some()
    }
}
