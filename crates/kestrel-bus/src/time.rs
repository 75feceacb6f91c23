//! Clock and shutdown helpers shared by every process.

use core::sync::atomic::{AtomicBool, Ordering};
use iceoryx2_bb_posix::signal::SignalHandler;

/// Current `CLOCK_MONOTONIC` time in nanoseconds.
///
/// Read with `libc::clock_gettime(CLOCK_MONOTONIC)` (a vDSO call, no
/// syscall, no allocation), so stamps taken in different processes on the same
/// machine are directly comparable: this is the clock of every header stamp in
/// real-time mode. Returns 0 if the clock cannot be read (never on Linux).
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always
    // supported on Linux. clock_gettime only writes into `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

static TERMINATION: AtomicBool = AtomicBool::new(false);

/// `true` once SIGINT or SIGTERM has been received by this process (sticky).
///
/// iceoryx2's signal handler records the last signal and *consumes* it when
/// read; this function latches it so every caller (and every later
/// [`crate::Waiter`] call) sees the request. It takes a short uncontended
/// mutex inside iceoryx2: call it once per loop iteration, not in a spin.
pub fn termination_requested() -> bool {
    if TERMINATION.load(Ordering::Relaxed) {
        return true;
    }
    if SignalHandler::termination_requested() {
        TERMINATION.store(true, Ordering::Relaxed);
        return true;
    }
    false
}

/// Record a termination request seen elsewhere (e.g. reported by a WaitSet,
/// which consumes iceoryx2's flag).
pub(crate) fn latch_termination() {
    TERMINATION.store(true, Ordering::Relaxed);
}

/// Sleep until the absolute `CLOCK_MONOTONIC` time `deadline_ns`, or until a
/// signal interrupts the sleep. Returns `true` if the deadline was reached.
pub(crate) fn sleep_until_abs(deadline_ns: u64) -> bool {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null
    // with TIMER_ABSTIME. clock_nanosleep has no other memory effects.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        )
    };
    rc == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn now_is_monotonic_and_nonzero() {
        let a = now_ns();
        let b = now_ns();
        assert!(a > 0);
        assert!(b >= a);
    }

    #[test]
    fn sleep_until_past_deadline_returns_immediately_true() {
        let now = now_ns();
        assert!(sleep_until_abs(now.saturating_sub(1_000)));
        assert!(now_ns() >= now);
    }
}
