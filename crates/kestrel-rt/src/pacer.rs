//! Absolute-deadline pacing of periodic loops.

use crate::clock::{Clock, MonotonicClock};

/// Why a [`Pacer`] could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PacerError {
    /// The period must be at least 1 ns.
    #[error("pacer period_ns = {0}: must be >= 1 ns")]
    ZeroPeriod(u64),
}

/// One release of a periodic loop, returned by [`Pacer::wait_next`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tick {
    /// Index of the period this release belongs to: the deadline is
    /// `start_ns + index * period_ns`. Consecutive ticks differ by
    /// `1 + missed` (indices of skipped periods are never returned).
    pub index: u64,
    /// The absolute deadline (release time) of this tick, ns (`CLOCK_MONOTONIC`
    /// with the real clock).
    pub deadline_ns: u64,
    /// How late the loop actually resumed after `deadline_ns`, ns
    /// (wake-up latency, or time already past the deadline on entry).
    /// Always `< period_ns`, because whole missed periods are skipped.
    pub late_ns: u64,
    /// `true` when this period was not met cleanly: the previous iteration's
    /// work ran past this tick's nominal deadline (there was nothing left to
    /// sleep), or whole periods had to be skipped (`missed > 0`).
    pub overrun: bool,
    /// Number of whole periods skipped just before this tick (their deadlines
    /// had already passed when the loop resumed). 0 in a healthy loop.
    pub missed: u64,
}

/// Paces a periodic loop on absolute deadlines `start_ns + k * period_ns`.
///
/// Each [`wait_next`](Self::wait_next) sleeps until the next deadline
/// (`clock_nanosleep(TIMER_ABSTIME)` with the real clock), so the loop's
/// average rate never drifts, whatever each iteration costs.
///
/// **Overruns.** If the loop resumes (after the sleep, or on entry when the
/// deadline has already passed) `m >= 1` whole periods after the pending
/// deadline, those `m` deadlines are **skipped, not replayed**: the returned
/// tick is the most recent deadline that has passed (`index` jumps by `1 + m`,
/// `missed = m`), its `late_ns` is measured against that deadline, and the
/// next wait targets the deadline after it. The loop therefore never bursts
/// back-to-back iterations to "catch up"; a caller that integrates time (the
/// io plant loop) must use `index`/`missed` to know how many periods elapsed.
/// A late entry of less than one period is reported as `overrun` without
/// skipping (the iteration runs at once, late by `late_ns`).
///
/// All arithmetic is on integers; no allocation, locks or logging.
#[derive(Debug, Clone)]
pub struct Pacer {
    period_ns: u64,
    start_ns: u64,
    next_index: u64,
    missed_total: u64,
    overruns_total: u64,
}

impl Pacer {
    /// A pacer with period `period_ns` (ns, >= 1) whose first deadline
    /// (index 0) is `start_ns` (absolute ns; e.g. `monotonic_ns()` to start now,
    /// or a common epoch shared by several processes).
    pub fn new(period_ns: u64, start_ns: u64) -> Result<Self, PacerError> {
        if period_ns == 0 {
            return Err(PacerError::ZeroPeriod(period_ns));
        }
        Ok(Self {
            period_ns,
            start_ns,
            next_index: 0,
            missed_total: 0,
            overruns_total: 0,
        })
    }

    /// A pacer for a loop at `rate_hz` starting at `start_ns`; the period is
    /// `round(1e9 / rate_hz)` ns. Errors if that rounds to 0 ns (or the rate is
    /// not a positive finite number).
    pub fn from_rate_hz(rate_hz: f64, start_ns: u64) -> Result<Self, PacerError> {
        let period = if rate_hz.is_finite() && rate_hz > 0.0 {
            (1e9 / rate_hz).round()
        } else {
            0.0
        };
        // `as` saturates for huge values; 0.0 maps to the error below.
        Self::new(period as u64, start_ns)
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline of index 0, ns.
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// Absolute deadline of period `index`, ns (saturating).
    pub fn deadline_of(&self, index: u64) -> u64 {
        self.start_ns
            .saturating_add(index.saturating_mul(self.period_ns))
    }

    /// The deadline the next [`wait_next`](Self::wait_next) will wait for, ns.
    pub fn next_deadline_ns(&self) -> u64 {
        self.deadline_of(self.next_index)
    }

    /// Total periods skipped so far (sum of [`Tick::missed`]).
    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }

    /// Total ticks flagged [`Tick::overrun`] so far.
    pub fn overruns_total(&self) -> u64 {
        self.overruns_total
    }

    /// Sleep on the real clock until the next deadline and return its tick.
    /// See the type's documentation for overrun handling.
    #[inline]
    pub fn wait_next(&mut self) -> Tick {
        self.wait_next_with(&mut MonotonicClock)
    }

    /// [`wait_next`](Self::wait_next) on any [`Clock`] (tests, simulations).
    pub fn wait_next_with<C: Clock>(&mut self, clock: &mut C) -> Tick {
        let deadline = self.next_deadline_ns();
        let entry = clock.now_ns();
        let entered_late = entry > deadline;
        let resumed = if entered_late {
            entry
        } else {
            clock.sleep_until_ns(deadline);
            clock.now_ns().max(deadline)
        };
        self.on_resume(deadline, resumed, entered_late)
    }

    /// The pure arithmetic of a release: the pending deadline was `deadline`,
    /// the loop resumed at `resumed_ns >= deadline` (ns) and `entered_late`
    /// says whether the deadline had already passed on entry.
    fn on_resume(&mut self, deadline: u64, resumed_ns: u64, entered_late: bool) -> Tick {
        let late_total = resumed_ns.saturating_sub(deadline);
        let missed = late_total / self.period_ns;
        let index = self.next_index.saturating_add(missed);
        let late_ns = late_total - missed * self.period_ns;
        let overrun = entered_late || missed > 0;
        self.next_index = index.saturating_add(1);
        self.missed_total = self.missed_total.saturating_add(missed);
        if overrun {
            self.overruns_total = self.overruns_total.saturating_add(1);
        }
        Tick {
            index,
            deadline_ns: self.deadline_of(index),
            late_ns,
            overrun,
            missed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A fake clock: `now` only moves when the pacer sleeps (to the deadline
    /// plus a programmable wake-up latency) or when the test "works".
    #[derive(Debug, Default)]
    struct FakeClock {
        now: u64,
        wake_latency: u64,
        sleeps: Vec<u64>,
    }

    impl Clock for FakeClock {
        fn now_ns(&mut self) -> u64 {
            self.now
        }
        fn sleep_until_ns(&mut self, deadline_ns: u64) {
            self.sleeps.push(deadline_ns);
            self.now = self.now.max(deadline_ns) + self.wake_latency;
        }
    }

    #[test]
    fn zero_period_is_refused() {
        assert_eq!(Pacer::new(0, 5).unwrap_err(), PacerError::ZeroPeriod(0));
        assert!(Pacer::from_rate_hz(0.0, 0).is_err());
        assert!(Pacer::from_rate_hz(f64::NAN, 0).is_err());
        assert_eq!(
            Pacer::from_rate_hz(500.0, 0).unwrap().period_ns(),
            2_000_000
        );
    }

    #[test]
    fn on_time_loop_hits_every_deadline() {
        let period = 1_000;
        let start = 10_000;
        let mut clock = FakeClock {
            now: 0,
            ..Default::default()
        };
        let mut p = Pacer::new(period, start).unwrap();
        for k in 0..50u64 {
            let t = p.wait_next_with(&mut clock);
            assert_eq!(t.index, k);
            assert_eq!(t.deadline_ns, start + k * period);
            assert_eq!(t.late_ns, 0);
            assert!(!t.overrun);
            assert_eq!(t.missed, 0);
            clock.now += period / 3; // work shorter than a period
        }
        assert_eq!(clock.sleeps.len(), 50);
        assert_eq!(p.missed_total(), 0);
        assert_eq!(p.overruns_total(), 0);
    }

    #[test]
    fn wake_latency_is_reported_as_late() {
        let mut clock = FakeClock {
            wake_latency: 37,
            ..Default::default()
        };
        let mut p = Pacer::new(1_000, 1_000).unwrap();
        let t = p.wait_next_with(&mut clock);
        assert_eq!(
            (t.index, t.deadline_ns, t.late_ns, t.overrun),
            (0, 1_000, 37, false)
        );
        // The next deadline is still absolute: no drift from the latency.
        assert_eq!(p.next_deadline_ns(), 2_000);
    }

    #[test]
    fn short_overrun_runs_late_without_skipping() {
        let mut clock = FakeClock::default();
        let mut p = Pacer::new(1_000, 0).unwrap();
        let t0 = p.wait_next_with(&mut clock);
        assert_eq!(t0.index, 0);
        clock.now += 1_400; // work took 1.4 periods: deadline 1 passed 400 ns ago
        let t1 = p.wait_next_with(&mut clock);
        assert_eq!((t1.index, t1.deadline_ns, t1.late_ns), (1, 1_000, 400));
        assert!(t1.overrun);
        assert_eq!(t1.missed, 0);
        // No sleep happened for tick 1.
        assert_eq!(clock.sleeps, vec![0]);
        let t2 = p.wait_next_with(&mut clock);
        assert_eq!((t2.index, t2.late_ns, t2.overrun), (2, 0, false));
    }

    #[test]
    fn big_overrun_skips_missed_periods_instead_of_bursting() {
        let mut clock = FakeClock::default();
        let mut p = Pacer::new(1_000, 0).unwrap();
        p.wait_next_with(&mut clock);
        clock.now += 3_250; // deadlines 1, 2, 3 have all passed
        let t = p.wait_next_with(&mut clock);
        assert_eq!(t.index, 3);
        assert_eq!(t.deadline_ns, 3_000);
        assert_eq!(t.late_ns, 250);
        assert_eq!(t.missed, 2);
        assert!(t.overrun);
        assert_eq!(p.missed_total(), 2);
        assert_eq!(p.overruns_total(), 1);
        // The following tick sleeps to deadline 4: no burst.
        let t = p.wait_next_with(&mut clock);
        assert_eq!(
            (t.index, t.deadline_ns, t.missed, t.overrun),
            (4, 4_000, 0, false)
        );
        assert_eq!(clock.sleeps, vec![0, 4_000]);
    }

    #[test]
    fn late_wake_of_several_periods_also_skips() {
        let mut clock = FakeClock {
            wake_latency: 2_500,
            ..Default::default()
        };
        let mut p = Pacer::new(1_000, 0).unwrap();
        let t = p.wait_next_with(&mut clock);
        assert_eq!((t.index, t.late_ns, t.missed, t.overrun), (2, 500, 2, true));
    }

    proptest! {
        /// Whatever the work durations and wake latencies, indices strictly
        /// increase, index jumps equal 1 + missed, late < period, the deadline
        /// formula holds and the tick is never released before its deadline.
        #[test]
        fn pacer_invariants(
            period in 1u64..10_000,
            start in 0u64..1_000_000,
            steps in proptest::collection::vec((0u64..40_000, 0u64..5_000), 1..60),
        ) {
            let mut clock = FakeClock::default();
            let mut p = Pacer::new(period, start).unwrap();
            let mut prev: Option<Tick> = None;
            let mut missed_sum = 0;
            for (work, lat) in steps {
                clock.wake_latency = lat;
                let t = p.wait_next_with(&mut clock);
                prop_assert_eq!(t.deadline_ns, start + t.index * period);
                prop_assert!(t.late_ns < period);
                prop_assert!(clock.now >= t.deadline_ns);
                prop_assert_eq!(clock.now - t.deadline_ns, t.late_ns);
                if let Some(pr) = prev {
                    prop_assert_eq!(t.index, pr.index + 1 + t.missed);
                } else {
                    prop_assert_eq!(t.index, t.missed);
                }
                missed_sum += t.missed;
                prev = Some(t);
                clock.now += work;
            }
            prop_assert_eq!(p.missed_total(), missed_sum);
        }
    }
}
