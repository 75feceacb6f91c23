//! `CLOCK_MONOTONIC` time, absolute sleeps and CPU time.

/// Read a POSIX clock as nanoseconds. Returns 0 if the clock cannot be read
/// (never happens for the clocks used here on Linux).
fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes it.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Current `CLOCK_MONOTONIC` time, ns since an arbitrary boot-time origin.
/// This is the time base of every bus message stamp in real-time mode; it is
/// the same clock in every process of the machine. Never goes backwards.
#[inline]
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CPU time consumed so far by the **calling thread**, ns
/// (`CLOCK_THREAD_CPUTIME_ID`). Differences give the CPU cost of a loop
/// iteration, excluding time spent sleeping or preempted.
#[inline]
pub fn cpu_time_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time consumed so far by the **whole process** (all threads), ns
/// (`CLOCK_PROCESS_CPUTIME_ID`).
#[inline]
pub fn process_cpu_time_ns() -> u64 {
    clock_ns(libc::CLOCK_PROCESS_CPUTIME_ID)
}

/// Sleep until `CLOCK_MONOTONIC` reaches `deadline_ns` (absolute, ns), using
/// `clock_nanosleep(TIMER_ABSTIME)`. Retries on `EINTR`, so a signal (e.g. the
/// [`crate::ShutdownFlag`]'s) does not cut the sleep short: check the flag after
/// waking. Returns immediately if the deadline has already passed. Absolute
/// deadlines do not accumulate drift the way relative sleeps do.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be
        // null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number directly (not via errno).
        if rc != libc::EINTR {
            return;
        }
    }
}

/// A source of time and absolute sleeps, so that [`crate::Pacer`] can be
/// driven by the real clock ([`MonotonicClock`]) or by an injected clock in
/// tests and lockstep simulations. Times are ns.
pub trait Clock {
    /// Current time, ns.
    fn now_ns(&mut self) -> u64;
    /// Block until `now_ns() >= deadline_ns` (may return later than that).
    fn sleep_until_ns(&mut self, deadline_ns: u64);
}

/// The real clock: [`monotonic_ns`] and [`sleep_until_ns`].
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    #[inline]
    fn now_ns(&mut self) -> u64 {
        monotonic_ns()
    }
    #[inline]
    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        sleep_until_ns(deadline_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back() {
        let mut last = monotonic_ns();
        assert!(last > 0);
        for _ in 0..1000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
    }

    #[test]
    fn sleep_until_reaches_deadline() {
        let deadline = monotonic_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(monotonic_ns() >= deadline);
        // A past deadline returns at once (nothing to assert on time; it must not hang).
        sleep_until_ns(0);
    }

    #[test]
    fn cpu_time_grows_with_work() {
        let t0 = cpu_time_ns();
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        let t1 = cpu_time_ns();
        assert!(t1 > t0);
        assert!(process_cpu_time_ns() >= t1 - t0);
    }
}
