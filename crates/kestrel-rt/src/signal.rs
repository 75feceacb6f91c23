//! SIGINT/SIGTERM → a shutdown flag (and which signal it was).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// A shutdown request flag, set by SIGINT or SIGTERM once
/// [`install`](Self::install)ed, or by [`request`](Self::request).
///
/// [`is_set`](Self::is_set) is a single relaxed `AtomicBool` load: poll it in
/// hot loops. Clones share the flag.
///
/// A **second** SIGINT/SIGTERM only sets the flag again: it never skips the
/// cleanup (a parent-death SIGTERM followed by a user's SIGTERM must still
/// let the process land, disarm and remove its shared memory). A hung
/// process is stopped with SIGKILL.
#[derive(Debug, Clone, Default)]
pub struct ShutdownFlag {
    flag: Arc<AtomicBool>,
    /// The most recent signal received (0 = none yet).
    signal: Arc<AtomicUsize>,
}

impl ShutdownFlag {
    /// A flag not connected to any signal (tests, in-process schedulers).
    pub fn new() -> Self {
        Self::default()
    }

    /// A flag set by SIGINT and SIGTERM (handlers registered with
    /// `signal_hook::flag::register`; the signal number is kept, see
    /// [`signal`](Self::signal)). Errors only if the OS refuses the handler
    /// (`sigaction` failure).
    pub fn install() -> std::io::Result<Self> {
        let me = Self::new();
        let signal = Arc::new(AtomicUsize::new(0));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_usize(sig, Arc::clone(&signal), sig as usize)?;
            signal_hook::flag::register(sig, Arc::clone(&me.flag))?;
        }
        Ok(Self {
            flag: me.flag,
            signal,
        })
    }

    /// The most recent signal received (`SIGINT` = 2, `SIGTERM` = 15), or
    /// `None` when none did (not installed, or set by [`request`](Self::request)).
    pub fn signal(&self) -> Option<i32> {
        match self.signal.load(Ordering::Relaxed) {
            0 => None,
            s => i32::try_from(s).ok(),
        }
    }

    /// `true` once a shutdown was requested. One relaxed atomic load.
    #[inline]
    pub fn is_set(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    /// Request shutdown from code (e.g. on a fatal error or a failsafe).
    pub fn request(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// The shared atomic, for APIs that take an `Arc<AtomicBool>`.
    pub fn as_atomic(&self) -> &Arc<AtomicBool> {
        &self.flag
    }
}

/// The signal the launcher sends a process that is stopping once its final
/// status is in the flight log: the process may drop its ports now (see
/// [`ReleaseFlag`]).
pub const FINAL_STATUS_RECORDED_SIGNAL: i32 = libc::SIGUSR1;

/// Set when [`FINAL_STATUS_RECORDED_SIGNAL`] arrives, once
/// [`install`](Self::install)ed. A stopping process keeps its ports (the
/// samples of a dropped publisher vanish from its subscribers' queues) until
/// its launcher says its final status was recorded, or a bounded linger
/// ends ([`linger`](Self::linger)). Clones share the flag.
#[derive(Debug, Clone, Default)]
pub struct ReleaseFlag {
    flag: Arc<AtomicBool>,
}

impl ReleaseFlag {
    /// A flag no signal sets (tests; a process without a launcher).
    pub fn new() -> Self {
        Self::default()
    }

    /// A flag set by [`FINAL_STATUS_RECORDED_SIGNAL`] (which then no longer
    /// terminates the process). Errors only if the OS refuses the handler.
    pub fn install() -> std::io::Result<Self> {
        let me = Self::new();
        signal_hook::flag::register(FINAL_STATUS_RECORDED_SIGNAL, Arc::clone(&me.flag))?;
        Ok(me)
    }

    /// `true` once released.
    pub fn is_set(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    /// Release from code (tests).
    pub fn release(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Sleep until released or `max` has passed (in steps of at most 1 ms).
    /// Returns whether it was released.
    pub fn linger(&self, max: std::time::Duration) -> bool {
        let end = std::time::Instant::now() + max;
        loop {
            if self.is_set() {
                return true;
            }
            let now = std::time::Instant::now();
            if now >= end {
                return false;
            }
            std::thread::sleep((end - now).min(std::time::Duration::from_millis(1)));
        }
    }
}

/// The signal a supervised process asks the kernel to send it when its
/// parent (the launcher) dies (`PR_SET_PDEATHSIG`).
pub const SUPERVISOR_LOST_SIGNAL: i32 = libc::SIGUSR2;

/// Whether the process's supervisor (the parent that started it, e.g.
/// `kestrel fly`) is gone. [`install`](Self::install) asks the kernel for
/// [`SUPERVISOR_LOST_SIGNAL`] on parent death and catches it into a flag;
/// a parent that died before that is detected at once (`getppid` changed).
/// [`is_lost`](Self::is_lost) is one relaxed atomic load.
#[derive(Debug, Clone, Default)]
pub struct SupervisorWatch {
    lost: Arc<AtomicBool>,
}

impl SupervisorWatch {
    /// A watch that never fires (tests, processes started by systemd).
    pub fn none() -> Self {
        Self::default()
    }

    /// Watch the current parent.
    ///
    /// # Errors
    /// The OS refuses the signal handler or `PR_SET_PDEATHSIG`.
    pub fn install() -> std::io::Result<Self> {
        let me = Self::default();
        // SAFETY: getppid has no preconditions.
        let parent = unsafe { libc::getppid() };
        signal_hook::flag::register(SUPERVISOR_LOST_SIGNAL, Arc::clone(&me.lost))?;
        crate::set_parent_death_signal(SUPERVISOR_LOST_SIGNAL)?;
        // SAFETY: as above.
        if unsafe { libc::getppid() } != parent {
            me.lost.store(true, Ordering::Relaxed);
        }
        Ok(me)
    }

    /// `true` once the supervisor is gone. One relaxed atomic load.
    #[inline]
    pub fn is_lost(&self) -> bool {
        self.lost.load(Ordering::Relaxed)
    }

    /// Mark the supervisor as lost (tests).
    pub fn mark_lost(&self) {
        self.lost.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_released_flag_ends_the_linger_and_an_unreleased_one_waits_it_out() {
        let f = ReleaseFlag::new();
        let max = std::time::Duration::from_millis(20);
        let t = std::time::Instant::now();
        assert!(!f.linger(max));
        assert!(t.elapsed() >= max);
        let g = f.clone();
        g.release();
        assert!(f.is_set());
        assert!(f.linger(std::time::Duration::from_secs(3600)));
    }

    #[test]
    fn the_release_signal_sets_the_flag_and_does_not_terminate() {
        let f = ReleaseFlag::install().unwrap();
        // SAFETY: raise has no preconditions; the handler is installed.
        assert_eq!(unsafe { libc::raise(FINAL_STATUS_RECORDED_SIGNAL) }, 0);
        assert!(f.linger(std::time::Duration::from_secs(10)));
    }

    #[test]
    fn request_sets_all_clones() {
        let a = ShutdownFlag::new();
        let b = a.clone();
        assert!(!a.is_set() && !b.is_set());
        b.request();
        assert!(a.is_set());
        assert_eq!(a.signal(), None);
    }

    #[test]
    fn a_second_signal_does_not_exit_and_is_remembered() {
        let f = ShutdownFlag::install().unwrap();
        // SAFETY: raise(3) on this very process; the handlers installed above
        // catch both signals (the test would die otherwise).
        unsafe {
            assert_eq!(libc::raise(libc::SIGTERM), 0);
            assert_eq!(libc::raise(libc::SIGTERM), 0);
        }
        assert!(f.is_set());
        assert_eq!(f.signal(), Some(libc::SIGTERM));
        // SAFETY: as above.
        unsafe {
            assert_eq!(libc::raise(libc::SIGINT), 0);
        }
        assert_eq!(f.signal(), Some(libc::SIGINT));
    }
}
