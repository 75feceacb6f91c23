//! Rate and gap statistics of a sample stream (O(1), no allocation).

/// Achieved rate and gaps of a stream of sample times.
///
/// Time is cut into consecutive windows of `window_ns`; the achieved rate is
/// the sample count of the last *completed* window divided by its length, so
/// a sender that stops is reported at 0 Hz one window later. Gaps are the
/// time between consecutive samples; [`RateStats::silent_for_ns`] is the gap
/// still open now (what the vision-lost failsafe compares to its timeout).
#[derive(Debug, Clone)]
pub struct RateStats {
    window_ns: u64,
    window_start_ns: Option<u64>,
    count_current: u64,
    count_last: u64,
    last_ns: Option<u64>,
    longest_gap_ns: u64,
    total: u64,
}

impl RateStats {
    /// New statistics with windows of `window_ns` (ns, clamped to ≥ 1 ms).
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns: window_ns.max(1_000_000),
            window_start_ns: None,
            count_current: 0,
            count_last: 0,
            last_ns: None,
            longest_gap_ns: 0,
            total: 0,
        }
    }

    fn roll(&mut self, now_ns: u64) {
        let start = *self.window_start_ns.get_or_insert(now_ns);
        if now_ns < start + self.window_ns {
            return;
        }
        let windows = (now_ns - start) / self.window_ns;
        self.count_last = if windows == 1 { self.count_current } else { 0 };
        self.count_current = 0;
        self.window_start_ns = Some(start + windows * self.window_ns);
    }

    /// Record a sample at `now_ns` (ns). Times going backwards are clamped.
    pub fn record(&mut self, now_ns: u64) {
        self.roll(now_ns);
        if let Some(last) = self.last_ns {
            let gap = now_ns.saturating_sub(last);
            self.longest_gap_ns = self.longest_gap_ns.max(gap);
        }
        self.last_ns = Some(self.last_ns.map_or(now_ns, |l| l.max(now_ns)));
        self.count_current += 1;
        self.total += 1;
    }

    /// Samples recorded in the window that is still open at `now_ns`
    /// (used for rate limiting).
    pub fn count_in_current_window(&mut self, now_ns: u64) -> u64 {
        self.roll(now_ns);
        self.count_current
    }

    /// Achieved rate over the last completed window before `now_ns`, Hz.
    pub fn achieved_rate_hz(&mut self, now_ns: u64) -> f64 {
        self.roll(now_ns);
        self.count_last as f64 * 1e9 / self.window_ns as f64
    }

    /// Longest gap between two consecutive samples, including the gap still
    /// open at `now_ns`, ns (0 before the second sample).
    pub fn longest_gap_ns(&self, now_ns: u64) -> u64 {
        self.longest_gap_ns
            .max(self.silent_for_ns(now_ns).unwrap_or(0))
    }

    /// Time since the last sample at `now_ns`, ns; `None` before the first.
    pub fn silent_for_ns(&self, now_ns: u64) -> Option<u64> {
        self.last_ns.map(|l| now_ns.saturating_sub(l))
    }

    /// Samples recorded since creation.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Window length, ns.
    pub fn window_ns(&self) -> u64 {
        self.window_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn steady_rate_then_silence() {
        let mut s = RateStats::new(1000 * MS);
        for k in 0..250u64 {
            s.record(k * 10 * MS);
        }
        // At 2.5 s: window [1 s, 2 s) is complete and held 100 samples.
        assert!((s.achieved_rate_hz(2500 * MS) - 100.0).abs() < 1e-9);
        assert_eq!(s.longest_gap_ns(2490 * MS), 10 * MS);
        // Silence: two windows later the rate is 0 and the open gap grows.
        assert_eq!(s.achieved_rate_hz(4100 * MS), 0.0);
        assert_eq!(s.silent_for_ns(4490 * MS), Some(2000 * MS));
        assert_eq!(s.longest_gap_ns(4490 * MS), 2000 * MS);
    }

    proptest! {
        #[test]
        fn longest_gap_is_max_of_diffs(mut ts in proptest::collection::vec(0u64..10_000_000_000, 2..50)) {
            ts.sort_unstable();
            let mut s = RateStats::new(100 * MS);
            for &t in &ts { s.record(t); }
            let expect = ts.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0);
            let last = *ts.last().unwrap();
            prop_assert_eq!(s.longest_gap_ns(last), expect);
            prop_assert_eq!(s.total(), ts.len() as u64);
        }
    }
}
