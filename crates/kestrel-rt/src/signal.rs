//! SIGINT/SIGTERM → a shutdown flag.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A shutdown request flag, set by SIGINT or SIGTERM once
/// [`install`](Self::install)ed, or by [`request`](Self::request).
///
/// [`is_set`](Self::is_set) is a single relaxed `AtomicBool` load: poll it in
/// hot loops. Clones share the flag.
///
/// A **second** SIGINT/SIGTERM while the flag is already set terminates the
/// process at once with exit code 1 (`signal_hook::flag::register_conditional_shutdown`),
/// so a hung process can still be stopped by signalling it twice.
#[derive(Debug, Clone, Default)]
pub struct ShutdownFlag {
    flag: Arc<AtomicBool>,
}

impl ShutdownFlag {
    /// A flag not connected to any signal (tests, in-process schedulers).
    pub fn new() -> Self {
        Self::default()
    }

    /// A flag set by SIGINT and SIGTERM (handlers registered with
    /// `signal_hook::flag::register`). Errors only if the OS refuses the
    /// handler (`sigaction` failure).
    pub fn install() -> std::io::Result<Self> {
        let me = Self::new();
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // Order matters: the conditional shutdown checks the flag before the
            // second handler sets it, so only a repeated signal exits.
            signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&me.flag))?;
            signal_hook::flag::register(sig, Arc::clone(&me.flag))?;
        }
        Ok(me)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_sets_all_clones() {
        let a = ShutdownFlag::new();
        let b = a.clone();
        assert!(!a.is_set() && !b.is_set());
        b.request();
        assert!(a.is_set());
    }
}
