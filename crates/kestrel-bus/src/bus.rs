//! [`Bus`]: one per process; owns the iceoryx2 node of one Kestrel instance
//! and hands out typed ports.

use crate::private_root::{
    Owner, RootDirError, default_root_dir, effective_uid, global_mgmt_segment_path,
    prepare_private_root,
};
use crate::publisher::{Publisher, PublisherError};
use crate::subscriber::{Subscriber, SubscriberError};
use crate::topic::{Topic, service_name};
use crate::wait::{WaitError, WaitStrategy, Waiter};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;
use std::os::unix::fs::MetadataExt;
use std::path::PathBuf;

/// How a [`Bus`] is opened.
///
/// `instance` selects a separate iceoryx2 namespace (file prefix
/// `kestrel_<instance>_`): two stacks, or two parallel tests, with different
/// instance names never see each other's topics. iceoryx2's root path
/// (its node/service files and event sockets) is the instance's private
/// directory: `root_dir` when given, else [`default_root_dir`]`(instance)`;
/// either way it is created `0700` and checked by [`prepare_private_root`]
/// before iceoryx2 uses it (see [`crate::private_root`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BusOptions {
    /// Instance name, 1–64 characters of `[A-Za-z0-9_-]`, e.g. `"kestrel"`
    /// or a test's unique `"t12345_3"`.
    pub instance: String,
    /// Name of this process's iceoryx2 node, e.g. `"attitude"` (shown by
    /// iceoryx2 tools and in cleanup logs).
    pub node_name: String,
    /// Private root directory of the instance's iceoryx2 files (absolute;
    /// created 0700 if missing, refused if owned by another user or open to
    /// group/others); `None` = [`default_root_dir`]`(instance)`. Every process
    /// of an instance must use the same directory.
    pub root_dir: Option<PathBuf>,
    /// Event mode: publishers made from this bus notify their topic's event
    /// service after every sample, and subscribers open it so a
    /// [`Waiter`] with [`WaitStrategy::Event`] can block on them. Off, no
    /// publisher pays for a notify (one syscall per listening process per
    /// sample). Every process of an instance must use the same setting.
    pub events: bool,
}

impl BusOptions {
    /// Options for `instance` / `node_name`, default private root
    /// ([`default_root_dir`]), events off.
    pub fn new(instance: impl Into<String>, node_name: impl Into<String>) -> Self {
        Self {
            instance: instance.into(),
            node_name: node_name.into(),
            root_dir: None,
            events: false,
        }
    }

    /// Use `dir` as the iceoryx2 root directory of this instance.
    pub fn with_root_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.root_dir = Some(dir.into());
        self
    }

    /// Turn event mode on or off (see [`BusOptions::events`]).
    pub fn with_events(mut self, events: bool) -> Self {
        self.events = events;
        self
    }
}

/// Why [`Bus::open`] failed.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// `instance` is empty, too long or has characters outside `[A-Za-z0-9_-]`.
    #[error("invalid bus instance name {value:?}: {allowed}")]
    InvalidInstance {
        /// The rejected value.
        value: String,
        /// What is allowed.
        allowed: &'static str,
    },
    /// `node_name` is not a valid iceoryx2 node name.
    #[error("invalid bus node name {value:?}: {reason}")]
    InvalidNodeName {
        /// The rejected value.
        value: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// The private root directory is unsafe or could not be created (the
    /// message names path, owner, mode and the fix).
    #[error(transparent)]
    PrivateRoot(#[from] RootDirError),
    /// iceoryx2's global management segment of this instance (in
    /// `/dev/shm`) belongs to another user, who can corrupt or remove it at
    /// will (see SECURITY.md).
    #[error(
        "iceoryx2 global management segment {path:?} of bus instance {instance:?} is owned by {owner}, not by {expected} (mode {mode:04o}): another user created it first; remove it as root (`rm {path:?}`) and run the stack under its own user"
    )]
    ForeignGlobalSegment {
        /// Instance name.
        instance: String,
        /// The segment's path.
        path: PathBuf,
        /// Who owns it.
        owner: Owner,
        /// Who Kestrel runs as.
        expected: Owner,
        /// Its permission bits.
        mode: u32,
    },
    /// `root_dir` is not a valid iceoryx2 path.
    #[error("invalid bus root_dir {path:?}: {reason}")]
    RootDir {
        /// The rejected path.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// iceoryx2 refused to create the node.
    #[error("cannot create iceoryx2 node {node:?} of instance {instance:?}: {reason}")]
    Node {
        /// Instance name.
        instance: String,
        /// Node name.
        node: String,
        /// iceoryx2's error.
        reason: String,
    },
}

/// Why a topic (iceoryx2 service) could not be opened; part of
/// [`PublisherError`] and [`SubscriberError`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TopicError {
    /// The topic exists with a different message type or layout (e.g. a
    /// process built from another message version).
    #[error(
        "topic {topic:?} exists with message type {existing:?} but this process requested {requested:?}"
    )]
    TypeMismatch {
        /// Topic (service) name.
        topic: String,
        /// Type name, size and alignment already registered for the topic.
        existing: String,
        /// Type name, size and alignment requested by this process.
        requested: String,
    },
    /// The topic exists but with an incompatible quality of service.
    #[error("topic {topic:?} exists with incompatible quality of service: {reason}")]
    IncompatibleQos {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// The topic name is not a valid iceoryx2 service name.
    #[error("invalid topic name {topic:?}: {reason}")]
    InvalidName {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// Any other iceoryx2 failure while opening the topic.
    #[error("cannot open topic {topic:?}: {reason}")]
    Other {
        /// Topic name.
        topic: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// What the dead-node cleanup of an instance did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose stale resources this call removed.
    pub cleaned: u64,
    /// Dead nodes that could not be cleaned (permissions, version, ...).
    pub failed: u64,
}

/// One Kestrel instance's bus, as seen by one process. See the crate docs.
#[derive(Debug)]
pub struct Bus {
    node: Node<ipc::Service>,
    options: BusOptions,
    open_cleanup: CleanupReport,
}

const INSTANCE_ALLOWED: &str = "1 to 64 characters of [A-Za-z0-9_-]";
/// Bounded retries while another process is creating / removing a service.
const IN_FLUX_RETRIES: u32 = 200;

impl Bus {
    /// Open the bus of `options.instance` for this process.
    ///
    /// Removes resources left by dead nodes of the same instance first
    /// (logged with `tracing::info!` per node, `warn!` on failure; see
    /// [`Bus::open_cleanup`]), then creates this process's node. Also
    /// installs iceoryx2's SIGINT/SIGTERM handler (see crate docs).
    pub fn open(options: &BusOptions) -> Result<Bus, OpenError> {
        let config = instance_config(options)?;
        let _ = crate::time::termination_requested();
        let open_cleanup = cleanup_dead_nodes(&config, &options.instance);
        let node_name =
            NodeName::new(&options.node_name).map_err(|e| OpenError::InvalidNodeName {
                value: options.node_name.clone(),
                reason: format!("{e:?}"),
            })?;
        let prefix = format!("kestrel_{}_", options.instance);
        check_global_segment_owner(&options.instance, &prefix)?;
        let create = || {
            NodeBuilder::new()
                .name(&node_name)
                .config(&config)
                .create::<ipc::Service>()
        };
        let node = match create() {
            Ok(n) => n,
            Err(first) => {
                // A corrupted global management segment (world-writable by
                // iceoryx2's design) makes every node creation fail. It only
                // holds a node counter used while a node is created, so when
                // it is ours we remove it and try once more.
                check_global_segment_owner(&options.instance, &prefix)?;
                let removed = global_mgmt_segment_path(&prefix)
                    .is_some_and(|p| std::fs::remove_file(&p).is_ok());
                if removed {
                    tracing::warn!(instance = %options.instance, error = ?first,
                        "node creation failed; removed the instance's iceoryx2 global management segment (corrupted?) and retrying");
                }
                let retry = if removed { create() } else { Err(first) };
                retry.map_err(|e| OpenError::Node {
                    instance: options.instance.clone(),
                    node: options.node_name.clone(),
                    reason: format!("{e:?}"),
                })?
            }
        };
        Ok(Bus {
            node,
            options: options.clone(),
            open_cleanup,
        })
    }

    /// The options this bus was opened with.
    pub fn options(&self) -> &BusOptions {
        &self.options
    }

    /// Whether event mode is on (see [`BusOptions::events`]).
    pub fn events_enabled(&self) -> bool {
        self.options.events
    }

    /// What the dead-node cleanup did when this bus was opened.
    pub fn open_cleanup(&self) -> CleanupReport {
        self.open_cleanup
    }

    /// Remove resources of dead nodes of this instance now (e.g. after a
    /// child process was killed). Logs each node like [`Bus::open`].
    pub fn cleanup_dead_nodes(&self) -> CleanupReport {
        cleanup_dead_nodes(self.node.config(), &self.options.instance)
    }

    /// The underlying iceoryx2 node, for raw-iceoryx2 baselines in benches
    /// only; Kestrel processes must use the typed ports.
    #[doc(hidden)]
    pub fn iceoryx2_node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Publisher on topic `T` (service `T::NAME`).
    pub fn publisher<T: Topic>(&self) -> Result<Publisher<T>, PublisherError> {
        Publisher::new(self, service_name::<T>(None))
    }

    /// Publisher on a variant of topic `T`: service `"{T::NAME}/{suffix}"`,
    /// e.g. `publisher_on::<LockstepAck>("vision")` → `"lockstep_ack/vision"`.
    pub fn publisher_on<T: Topic>(&self, suffix: &str) -> Result<Publisher<T>, PublisherError> {
        Publisher::new(self, service_name::<T>(Some(suffix)))
    }

    /// Subscriber on topic `T` with the topic's default queue depth.
    pub fn subscriber<T: Topic>(&self) -> Result<Subscriber<T>, SubscriberError> {
        Subscriber::new(self, service_name::<T>(None), T::QOS.default_buffer)
    }

    /// Subscriber on topic `T` with a queue of `buffer` samples
    /// (1 ..= `T::QOS.max_buffer`), e.g. for the recorder.
    pub fn subscriber_with_buffer<T: Topic>(
        &self,
        buffer: usize,
    ) -> Result<Subscriber<T>, SubscriberError> {
        Subscriber::new(self, service_name::<T>(None), buffer)
    }

    /// Subscriber on the variant `"{T::NAME}/{suffix}"` of topic `T`.
    pub fn subscriber_on<T: Topic>(&self, suffix: &str) -> Result<Subscriber<T>, SubscriberError> {
        Subscriber::new(self, service_name::<T>(Some(suffix)), T::QOS.default_buffer)
    }

    /// Subscriber on the variant `"{T::NAME}/{suffix}"` with `buffer` samples.
    pub fn subscriber_on_with_buffer<T: Topic>(
        &self,
        suffix: &str,
        buffer: usize,
    ) -> Result<Subscriber<T>, SubscriberError> {
        Subscriber::new(self, service_name::<T>(Some(suffix)), buffer)
    }

    /// A [`Waiter`] using `strategy`. [`WaitStrategy::Event`] needs a bus
    /// opened with events on.
    pub fn waiter(&self, strategy: WaitStrategy) -> Result<Waiter, WaitError> {
        if strategy == WaitStrategy::Event && !self.options.events {
            return Err(WaitError::EventsDisabled);
        }
        Waiter::new(strategy)
    }

    /// Open or create the publish-subscribe service `name` for `T`.
    pub(crate) fn pubsub<T: Topic>(
        &self,
        name: &str,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, TopicError> {
        let sname = ServiceName::new(name).map_err(|e| TopicError::InvalidName {
            topic: name.to_string(),
            reason: format!("{e:?}"),
        })?;
        let q = T::QOS;
        let mut last = String::new();
        for _ in 0..IN_FLUX_RETRIES {
            let r = self
                .node
                .service_builder(&sname)
                .publish_subscribe::<T>()
                .enable_safe_overflow(true)
                .history_size(q.history)
                .subscriber_max_buffer_size(q.max_buffer)
                .subscriber_max_borrowed_samples(2)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .open_or_create();
            use PublishSubscribeCreateError as C;
            use PublishSubscribeOpenError as O;
            use PublishSubscribeOpenOrCreateError as E;
            match r {
                Ok(f) => return Ok(f),
                Err(E::PublishSubscribeOpenError(O::IncompatibleTypes)) => {
                    return Err(self.type_mismatch::<T>(name, &sname));
                }
                Err(
                    e @ E::PublishSubscribeOpenError(
                        O::IncompatibleAttributes
                        | O::IncompatibleOverflowBehavior
                        | O::DoesNotSupportRequestedMinBufferSize
                        | O::DoesNotSupportRequestedMinHistorySize
                        | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
                        | O::DoesNotSupportRequestedAmountOfPublishers
                        | O::DoesNotSupportRequestedAmountOfSubscribers
                        | O::IncompatibleMessagingPattern,
                    ),
                ) => {
                    return Err(TopicError::IncompatibleQos {
                        topic: name.to_string(),
                        reason: format!("{e:?}"),
                    });
                }
                Err(
                    e @ (E::SystemInFlux
                    | E::PublishSubscribeOpenError(
                        O::DoesNotExist | O::HangsInCreation | O::IsMarkedForDestruction,
                    )
                    | E::PublishSubscribeCreateError(
                        C::AlreadyExists | C::IsBeingCreatedByAnotherInstance | C::HangsInCreation,
                    )),
                ) => {
                    last = format!("{e:?}");
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                Err(e) => {
                    return Err(TopicError::Other {
                        topic: name.to_string(),
                        reason: format!("{e:?}"),
                    });
                }
            }
        }
        Err(TopicError::Other {
            topic: name.to_string(),
            reason: format!("still in flux after {IN_FLUX_RETRIES} attempts: {last}"),
        })
    }

    /// Open or create the event service `name` (same name as the topic).
    pub(crate) fn event_service(
        &self,
        name: &str,
        max_notifiers: usize,
        max_listeners: usize,
    ) -> Result<event::PortFactory<ipc::Service>, TopicError> {
        let sname = ServiceName::new(name).map_err(|e| TopicError::InvalidName {
            topic: name.to_string(),
            reason: format!("{e:?}"),
        })?;
        let mut last = String::new();
        for _ in 0..IN_FLUX_RETRIES {
            match self
                .node
                .service_builder(&sname)
                .event()
                .max_notifiers(max_notifiers)
                .max_listeners(max_listeners)
                .open_or_create()
            {
                Ok(f) => return Ok(f),
                Err(e @ EventOpenOrCreateError::SystemInFlux) => {
                    last = format!("{e:?}");
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                Err(e) => {
                    return Err(TopicError::Other {
                        topic: format!("{name} (event)"),
                        reason: format!("{e:?}"),
                    });
                }
            }
        }
        Err(TopicError::Other {
            topic: format!("{name} (event)"),
            reason: format!("still in flux after {IN_FLUX_RETRIES} attempts: {last}"),
        })
    }

    fn type_mismatch<T: Topic>(&self, name: &str, sname: &ServiceName) -> TopicError {
        let requested = format!(
            "{} (size {}, align {})",
            T::TYPE_NAME,
            core::mem::size_of::<T>(),
            core::mem::align_of::<T>()
        );
        let mut existing = String::from("<unknown: service not readable>");
        let _ = ipc::Service::list(self.node.config(), |details| {
            let s = &details.static_details;
            if s.name() == sname
                && let StaticPattern::PublishSubscribe(ps) = s.messaging_pattern()
            {
                let p = &ps.message_type_details().payload;
                existing = format!(
                    "{} (size {}, align {})",
                    p.type_name(),
                    p.size(),
                    p.alignment()
                );
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        TopicError::TypeMismatch {
            topic: name.to_string(),
            existing,
            requested,
        }
    }
}

/// The iceoryx2 config of an instance: iceoryx2 defaults (no config file is
/// read, so every process agrees) with the instance's
/// own prefix and, if given, root directory.
fn instance_config(options: &BusOptions) -> Result<Config, OpenError> {
    let inst = &options.instance;
    let valid = !inst.is_empty()
        && inst.len() <= 64
        && inst
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if !valid {
        return Err(OpenError::InvalidInstance {
            value: inst.clone(),
            allowed: INSTANCE_ALLOWED,
        });
    }
    let mut config = Config::default();
    let prefix = format!("kestrel_{inst}_");
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| OpenError::InvalidInstance {
            value: inst.clone(),
            allowed: INSTANCE_ALLOWED,
        })?;
    let requested = options
        .root_dir
        .clone()
        .unwrap_or_else(|| default_root_dir(inst));
    let dir = prepare_private_root(&requested)?;
    let mut s = dir.to_string_lossy().into_owned();
    if !s.ends_with('/') {
        s.push('/');
    }
    let path = Path::new(s.as_bytes()).map_err(|e| OpenError::RootDir {
        path: requested.clone(),
        reason: format!("{e:?}"),
    })?;
    config.global.set_root_path(&path);
    Ok(config)
}

/// Refuse to run on a global management segment another user created, and
/// remove ours when it is too short to hold iceoryx2's version word: iceoryx2
/// 0.10 waits forever on a zero-length segment (its open loop retries
/// `MappingSizeIsZero` without a timeout), and any local user may truncate it.
fn check_global_segment_owner(instance: &str, prefix: &str) -> Result<(), OpenError> {
    let Some(path) = global_mgmt_segment_path(prefix) else {
        return Ok(());
    };
    let Ok(meta) = std::fs::metadata(&path) else {
        return Ok(());
    };
    let euid = effective_uid();
    if meta.uid() == euid && meta.len() < 8 {
        let removed = std::fs::remove_file(&path).is_ok();
        tracing::warn!(instance, path = %path.display(), len = meta.len(), removed,
            "iceoryx2 global management segment was truncated (by another user?); removed it so iceoryx2 recreates it");
        return Ok(());
    }
    if meta.uid() != euid {
        return Err(OpenError::ForeignGlobalSegment {
            instance: instance.to_string(),
            path,
            owner: Owner::from_uid(meta.uid()),
            expected: Owner::from_uid(euid),
            mode: meta.mode() & 0o7777,
        });
    }
    Ok(())
}

fn cleanup_dead_nodes(config: &Config, instance: &str) -> CleanupReport {
    let mut report = CleanupReport::default();
    let r = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let id = format!("{:?}", view.id());
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_else(|| "<unnamed>".to_string());
            match view.try_remove_stale_resources() {
                Ok(()) => {
                    report.cleaned += 1;
                    tracing::info!(instance, node = %name, id = %id, "removed stale resources of dead iceoryx2 node");
                }
                Err(iceoryx2::node::NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {}
                Err(e) => {
                    report.failed += 1;
                    tracing::warn!(instance, node = %name, id = %id, error = ?e, "cannot clean up dead iceoryx2 node");
                }
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = r {
        tracing::warn!(instance, error = ?e, "cannot list iceoryx2 nodes for dead-node cleanup");
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_names_are_validated() {
        for bad in ["", "a b", "x/y", &"z".repeat(65)] {
            let err = instance_config(&BusOptions::new(bad, "n")).unwrap_err();
            assert!(matches!(err, OpenError::InvalidInstance { .. }), "{bad:?}");
            assert!(err.to_string().contains("[A-Za-z0-9_-]"));
        }
        let c = instance_config(&BusOptions::new("ok_1-2", "n")).unwrap();
        assert_eq!(c.global.prefix.as_bytes(), b"kestrel_ok_1-2_");
    }

    #[test]
    fn default_root_dir_is_private_and_applied() {
        let c = instance_config(&BusOptions::new("defroot_t", "n")).unwrap();
        let dir = default_root_dir("defroot_t");
        let want = format!("{}/", std::fs::canonicalize(&dir).unwrap().display());
        assert_eq!(c.global.root_path().as_bytes(), want.as_bytes());
        let m = std::fs::metadata(&dir).unwrap();
        assert_eq!(m.mode() & 0o077, 0);
    }

    #[test]
    fn root_dir_is_applied() {
        let dir = std::env::temp_dir().join(format!("kestrel_bus_root_{}", std::process::id()));
        let c = instance_config(&BusOptions::new("r", "n").with_root_dir(&dir)).unwrap();
        let want = format!("{}/", dir.display());
        assert_eq!(c.global.root_path().as_bytes(), want.as_bytes());
        assert!(dir.is_dir());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
