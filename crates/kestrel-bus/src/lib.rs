//! Kestrel's shared-memory bus: zero-copy message types ([`msg`]), nalgebra
//! conversions at the edge ([`convert`]) and typed iceoryx2 channels.
//!
//! This is the **only** crate in Kestrel that touches iceoryx2. Process
//! binaries open one [`Bus`] per process and get typed [`Publisher`]s,
//! [`Subscriber`]s and a [`Waiter`] from it; they never set up services
//! themselves. Every topic's name and quality of service are fixed by its
//! [`Topic`] impl, so all processes agree on them.
//!
//! ```no_run
//! use kestrel_bus::{Bus, BusOptions, WaitOutcome, WaitStrategy, msg::ImuSample, now_ns};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let bus = Bus::open(&BusOptions::new("kestrel", "attitude").with_events(true))?;
//! let mut imu = bus.subscriber::<ImuSample>()?;
//! let mut waiter = bus.waiter(WaitStrategy::Event)?;
//! waiter.attach(&imu)?;
//! loop {
//!     match waiter.wait_until(now_ns() + 10_000_000)? {
//!         WaitOutcome::Ready => {
//!             if let Some(sample) = imu.latest()? { /* run the attitude law */ let _ = sample; }
//!         }
//!         WaitOutcome::Timeout => { /* failsafe bookkeeping */ }
//!         WaitOutcome::Terminated => break,
//!     }
//! }
//! # Ok(())
//! # }
//! ```
//!
//! # Threads and signals
//! iceoryx2's `ipc::Service` ports are single-threaded: a [`Bus`] and
//! everything made from it live on the thread that opened it (they are
//! `!Send`). Opening a bus installs iceoryx2's SIGINT/SIGTERM handler, so from
//! then on those signals no longer kill the process: loops must stop on
//! [`WaitOutcome::Terminated`] or [`termination_requested`].
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod baseline;
pub mod bus;
pub mod convert;
pub mod msg;
pub mod private_root;
pub mod publisher;
pub mod subscriber;
pub mod time;
pub mod topic;
pub mod wait;

pub use bus::{Bus, BusOptions, CleanupReport, OpenError, TopicError};
pub use private_root::{Owner, RootDirError, default_root_dir, prepare_private_root};
pub use publisher::{Publisher, SendError};
pub use subscriber::{ReceiveError, Subscriber};
pub use time::{now_ns, termination_requested};
pub use topic::{Qos, Topic};
pub use wait::{LateCounts, WaitError, WaitOutcome, WaitStrategy, Waiter};

#[cfg(test)]
mod tests;
