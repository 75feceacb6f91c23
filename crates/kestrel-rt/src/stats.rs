//! Allocation-free per-loop accounting.

use crate::clock::{cpu_time_ns, monotonic_ns};
use crate::pacer::Tick;

/// A copy of a [`LoopStats`]' figures, for status messages
/// (`ProcessStatus`) and end-of-run summaries. Times in ns, rates in Hz.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopSnapshot {
    /// Iterations recorded since start (or the last [`LoopStats::reset`]).
    pub iterations: u64,
    /// Iterations flagged as overrun (see [`Tick::overrun`]).
    pub overruns: u64,
    /// Periods skipped by the pacer (sum of [`Tick::missed`]).
    pub missed_periods: u64,
    /// Achieved loop rate over the last completed window, Hz; before the first
    /// window completes, over the partial window (0 with fewer than 2 iterations).
    pub achieved_rate_hz: f64,
    /// Nominal period, ns.
    pub period_ns: u64,
    /// Period error (jitter) = measured interval between consecutive
    /// iteration starts − nominal period, ns: minimum (0 if no interval yet).
    pub period_error_min_ns: i64,
    /// Period error maximum, ns (0 if no interval yet).
    pub period_error_max_ns: i64,
    /// Period error mean, ns (0 if no interval yet).
    pub period_error_mean_ns: f64,
    /// Worst [`Tick::late_ns`] seen (wake-up latency), ns.
    pub worst_late_ns: u64,
    /// CPU time of the last iteration (thread CPU clock), ns.
    pub cpu_last_ns: u64,
    /// Worst CPU time of one iteration, ns.
    pub cpu_max_ns: u64,
    /// Mean CPU time per iteration, ns (0 if none).
    pub cpu_mean_ns: f64,
}

/// Per-loop statistics: iteration count, windowed achieved rate, period
/// error (jitter) min/max/mean, overruns, skipped periods and CPU time per
/// iteration. Fixed-size state; [`record`](Self::record) is pure integer and
/// float arithmetic (no allocation, locks or logging), so it may run in the
/// fast loop.
///
/// Typical use with a [`crate::Pacer`]:
/// ```no_run
/// # use kestrel_rt::*;
/// let mut pacer = Pacer::new(1_000_000, monotonic_ns()).unwrap();
/// let mut stats = LoopStats::new(pacer.period_ns(), 1_000_000_000);
/// loop {
///     let tick = pacer.wait_next();
///     stats.begin(&tick);
///     // ... work ...
///     stats.end();
/// #   break;
/// }
/// let s = stats.snapshot();
/// ```
#[derive(Debug, Clone)]
pub struct LoopStats {
    period_ns: u64,
    window_ns: u64,
    iterations: u64,
    overruns: u64,
    missed: u64,
    last_start_ns: Option<u64>,
    err_min: i64,
    err_max: i64,
    err_sum: i128,
    err_count: u64,
    worst_late: u64,
    cpu_last: u64,
    cpu_max: u64,
    cpu_sum: u128,
    window_start_ns: Option<u64>,
    window_iters: u64,
    window_rate_hz: Option<f64>,
    // begin()/end() bookkeeping
    pending: Option<Pending>,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    start_ns: u64,
    cpu0_ns: u64,
    overrun: bool,
    missed: u64,
    late_ns: u64,
}

impl LoopStats {
    /// Statistics for a loop of nominal period `period_ns` (ns); the achieved
    /// rate is measured over windows of `window_ns` (ns, e.g. the status period;
    /// 0 is treated as 1 ns, i.e. a rate per interval).
    pub fn new(period_ns: u64, window_ns: u64) -> Self {
        Self {
            period_ns,
            window_ns: window_ns.max(1),
            iterations: 0,
            overruns: 0,
            missed: 0,
            last_start_ns: None,
            err_min: 0,
            err_max: 0,
            err_sum: 0,
            err_count: 0,
            worst_late: 0,
            cpu_last: 0,
            cpu_max: 0,
            cpu_sum: 0,
            window_start_ns: None,
            window_iters: 0,
            window_rate_hz: None,
            pending: None,
        }
    }

    /// Forget everything recorded (keeps period and window).
    pub fn reset(&mut self) {
        *self = Self::new(self.period_ns, self.window_ns);
    }

    /// Mark the start of an iteration released by `tick`: reads
    /// [`monotonic_ns`] and the thread CPU clock. Pair with [`end`](Self::end).
    #[inline]
    pub fn begin(&mut self, tick: &Tick) {
        self.pending = Some(Pending {
            start_ns: monotonic_ns(),
            cpu0_ns: cpu_time_ns(),
            overrun: tick.overrun,
            missed: tick.missed,
            late_ns: tick.late_ns,
        });
    }

    /// Mark the end of the iteration started by [`begin`](Self::begin) and
    /// record it (CPU time = thread CPU clock difference). Does nothing without
    /// a matching `begin`.
    #[inline]
    pub fn end(&mut self) {
        if let Some(p) = self.pending.take() {
            let cpu = cpu_time_ns().saturating_sub(p.cpu0_ns);
            self.record(p.start_ns, cpu, p.overrun, p.missed, p.late_ns);
        }
    }

    /// Record one iteration from explicit figures (pure arithmetic; this is
    /// what [`end`](Self::end) calls, and what tests and lockstep callers use):
    /// it started at `start_ns` (ns, non-decreasing between calls), used
    /// `cpu_ns` of CPU time, was flagged `overrun`, followed `missed` skipped
    /// periods and resumed `late_ns` after its deadline.
    pub fn record(&mut self, start_ns: u64, cpu_ns: u64, overrun: bool, missed: u64, late_ns: u64) {
        self.iterations += 1;
        if overrun {
            self.overruns += 1;
        }
        self.missed = self.missed.saturating_add(missed);
        self.worst_late = self.worst_late.max(late_ns);
        self.cpu_last = cpu_ns;
        self.cpu_max = self.cpu_max.max(cpu_ns);
        self.cpu_sum += cpu_ns as u128;

        if let Some(prev) = self.last_start_ns {
            let interval = start_ns.saturating_sub(prev) as i128;
            let err = (interval - self.period_ns as i128).clamp(i64::MIN as i128, i64::MAX as i128)
                as i64;
            if self.err_count == 0 {
                self.err_min = err;
                self.err_max = err;
            } else {
                self.err_min = self.err_min.min(err);
                self.err_max = self.err_max.max(err);
            }
            self.err_sum += err as i128;
            self.err_count += 1;
        }
        self.last_start_ns = Some(start_ns);

        match self.window_start_ns {
            None => {
                self.window_start_ns = Some(start_ns);
                self.window_iters = 0;
            }
            Some(w0) => {
                self.window_iters += 1;
                let span = start_ns.saturating_sub(w0);
                if span >= self.window_ns {
                    self.window_rate_hz = Some(self.window_iters as f64 * 1e9 / span as f64);
                    self.window_start_ns = Some(start_ns);
                    self.window_iters = 0;
                }
            }
        }
    }

    /// Number of iterations recorded.
    pub fn iterations(&self) -> u64 {
        self.iterations
    }

    /// The current figures (cheap copy, no allocation).
    pub fn snapshot(&self) -> LoopSnapshot {
        let partial_rate = || match (self.window_start_ns, self.last_start_ns) {
            (Some(w0), Some(last)) if self.window_iters > 0 && last > w0 => {
                self.window_iters as f64 * 1e9 / (last - w0) as f64
            }
            _ => 0.0,
        };
        LoopSnapshot {
            iterations: self.iterations,
            overruns: self.overruns,
            missed_periods: self.missed,
            achieved_rate_hz: self.window_rate_hz.unwrap_or_else(partial_rate),
            period_ns: self.period_ns,
            period_error_min_ns: self.err_min,
            period_error_max_ns: self.err_max,
            period_error_mean_ns: if self.err_count == 0 {
                0.0
            } else {
                self.err_sum as f64 / self.err_count as f64
            },
            worst_late_ns: self.worst_late,
            cpu_last_ns: self.cpu_last,
            cpu_max_ns: self.cpu_max,
            cpu_mean_ns: if self.iterations == 0 {
                0.0
            } else {
                self.cpu_sum as f64 / self.iterations as f64
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn empty_snapshot_is_zero() {
        let s = LoopStats::new(1_000, 10_000).snapshot();
        assert_eq!(s.iterations, 0);
        assert_eq!(s.achieved_rate_hz, 0.0);
        assert_eq!(s.period_error_mean_ns, 0.0);
        assert_eq!(s.cpu_mean_ns, 0.0);
        assert_eq!(s.period_ns, 1_000);
    }

    #[test]
    fn jitter_cpu_and_counts() {
        let mut st = LoopStats::new(1_000, 1_000_000);
        // starts at 0, 1000, 2100, 2900, 4000: errors 0, +100, -200, +100
        let starts = [0u64, 1_000, 2_100, 2_900, 4_000];
        let cpus = [10u64, 30, 20, 50, 40];
        for (i, (&s, &c)) in starts.iter().zip(cpus.iter()).enumerate() {
            st.record(s, c, i == 2, if i == 3 { 2 } else { 0 }, 5 * i as u64);
        }
        let s = st.snapshot();
        assert_eq!(s.iterations, 5);
        assert_eq!(s.overruns, 1);
        assert_eq!(s.missed_periods, 2);
        assert_eq!(s.period_error_min_ns, -200);
        assert_eq!(s.period_error_max_ns, 100);
        assert_relative_eq!(s.period_error_mean_ns, 0.0);
        assert_eq!(s.worst_late_ns, 20);
        assert_eq!(s.cpu_last_ns, 40);
        assert_eq!(s.cpu_max_ns, 50);
        assert_relative_eq!(s.cpu_mean_ns, 30.0);
        // window not complete: partial rate = 4 intervals over 4000 ns = 1 MHz
        assert_relative_eq!(s.achieved_rate_hz, 1e6);
    }

    #[test]
    fn windowed_rate() {
        // 1 kHz loop, 0.1 s windows; iterations every 2 ms (500 Hz achieved).
        let mut st = LoopStats::new(1_000_000, 100_000_000);
        for k in 0..=50u64 {
            st.record(k * 2_000_000, 0, false, 0, 0);
        }
        assert_relative_eq!(st.snapshot().achieved_rate_hz, 500.0, max_relative = 1e-12);
        // Next window at 1 kHz: the snapshot keeps the last completed window
        // until the new one completes.
        let t0 = 100_000_000u64;
        for k in 1..=99u64 {
            st.record(t0 + k * 1_000_000, 0, false, 0, 0);
        }
        assert_relative_eq!(st.snapshot().achieved_rate_hz, 500.0, max_relative = 1e-12);
        st.record(t0 + 100 * 1_000_000, 0, false, 0, 0);
        assert_relative_eq!(st.snapshot().achieved_rate_hz, 1000.0, max_relative = 1e-12);
        st.reset();
        assert_eq!(st.snapshot().iterations, 0);
    }

    #[test]
    fn begin_end_records_one_iteration() {
        let mut st = LoopStats::new(1_000_000, 1_000_000_000);
        st.end(); // without begin: ignored
        assert_eq!(st.iterations(), 0);
        let tick = Tick {
            overrun: true,
            missed: 3,
            late_ns: 7,
            ..Tick::default()
        };
        st.begin(&tick);
        st.end();
        let s = st.snapshot();
        assert_eq!(
            (s.iterations, s.overruns, s.missed_periods, s.worst_late_ns),
            (1, 1, 3, 7)
        );
    }

    proptest! {
        /// mean error = (last - first)/(n-1) - period; min <= mean <= max.
        #[test]
        fn error_mean_identity(period in 1u64..1_000_000, gaps in proptest::collection::vec(0u64..3_000_000, 1..100)) {
            let mut st = LoopStats::new(period, u64::MAX);
            let mut t = 0u64;
            st.record(t, 0, false, 0, 0);
            for g in &gaps {
                t += g;
                st.record(t, 0, false, 0, 0);
            }
            let s = st.snapshot();
            let expect = t as f64 / gaps.len() as f64 - period as f64;
            prop_assert!((s.period_error_mean_ns - expect).abs() <= 1e-6 * (1.0 + expect.abs()));
            prop_assert!(s.period_error_min_ns as f64 <= s.period_error_mean_ns + 1e-9);
            prop_assert!(s.period_error_max_ns as f64 >= s.period_error_mean_ns - 1e-9);
        }
    }
}
