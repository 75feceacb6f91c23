//! Timer lateness, `cyclictest`-style (issue 16): a thread sleeps with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to absolute deadlines
//! one period apart and records how late it wakes. `kestrel bench` measures
//! it before the runs and picks the scheduled spin's margin (`stack.spin_us`
//! of the sleep_spin runs) from it ([`margin_us`]).

use crate::histogram::{HistogramError, LatencyHistogram, LatencySummary};

/// Name of the lateness histogram.
pub const TIMER_LATENESS_NAME: &str = "timer.lateness";
/// Name of the lateness histogram measured under SCHED_FIFO (RT runs).
pub const TIMER_LATENESS_RT_NAME: &str = "timer.lateness.rt";
/// Timer slack of the measuring thread, ns (as the sleep-spin waiters set).
pub const TIMER_SLACK_NS: u64 = 1;
/// Margin bounds of [`margin_us`], µs.
pub const MARGIN_MIN_US: u32 = 50;
/// Upper bound of [`margin_us`], µs (bounds the spin's CPU cost).
pub const MARGIN_MAX_US: u32 = 200;

/// The measurement in the report. JSON keys (stable): `period_ns`,
/// `timer_slack_ns`, `lateness` (SUMMARY), `spin_margin_us`, `margin_rule`,
/// `lateness_rt` (SUMMARY or `null`), `rt_detail` (`null` without RT runs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TimerReport {
    /// Sleep period, ns.
    pub period_ns: u64,
    /// Timer slack of the measuring thread, ns.
    pub timer_slack_ns: u64,
    /// Wake-up lateness after the absolute deadline, ns.
    pub lateness: LatencySummary,
    /// The scheduled spin's margin used by the sleep_spin runs, µs.
    pub spin_margin_us: u32,
    /// How the margin was chosen.
    pub margin_rule: String,
    /// The same measurement on a SCHED_FIFO thread at the RT runs'
    /// priority (`cyclictest -p`): the machine's own wake-up lateness for a
    /// real-time thread, the floor under the RT runs' tails. `None` when
    /// the bench has no RT run.
    #[serde(default)]
    pub lateness_rt: Option<LatencySummary>,
    /// What the RT measurement's thread got: `"SCHED_FIFO <p>"`, or why
    /// the OS refused (then `lateness_rt` is SCHED_OTHER's again).
    #[serde(default)]
    pub rt_detail: Option<String>,
    /// The kernel's CPU latency request held during the bench
    /// (`--cpu-dma-latency-us` / `stack.cpu_dma_latency_us`): `"<us> µs held
    /// on /dev/cpu_dma_latency"` or `"<us> µs refused (<why>)"`; `None`
    /// when none was asked for.
    #[serde(default)]
    pub cpu_dma_latency: Option<String>,
}

/// The scheduling of a lateness measurement's thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimerScheduling {
    /// The default time-sharing scheduler (SCHED_OTHER), as the non-RT runs.
    Other,
    /// SCHED_FIFO at this priority (1..=99), as the RT runs.
    Fifo(u8),
}

/// A lateness measurement and what its thread's scheduling became.
#[derive(Debug)]
pub struct TimerMeasurement {
    /// Wake-up lateness per sleep, ns.
    pub histogram: LatencyHistogram,
    /// `"SCHED_OTHER"`, `"SCHED_FIFO <p>"`, or the OS's refusal.
    pub detail: String,
}

/// Sleep `samples` times to absolute deadlines `period_ns` apart (on a
/// new thread with timer slack [`TIMER_SLACK_NS`], SCHED_OTHER) and record
/// each wake-up's lateness, ns. A wake-up more than a period late skips
/// the missed deadlines (each late wake-up is recorded once).
///
/// # Errors
/// The histogram cannot be created, or the thread failed.
pub fn measure_timer_lateness(
    period_ns: u64,
    samples: u64,
) -> Result<LatencyHistogram, HistogramError> {
    measure_timer_lateness_with(period_ns, samples, TimerScheduling::Other).map(|m| m.histogram)
}

/// [`measure_timer_lateness`] on a thread with `scheduling`; the
/// histogram is [`TIMER_LATENESS_RT_NAME`] for [`TimerScheduling::Fifo`].
/// A SCHED_FIFO the OS refuses is not an error: the measurement runs under
/// SCHED_OTHER and `detail` says why.
///
/// # Errors
/// The histogram cannot be created, or the thread failed.
pub fn measure_timer_lateness_with(
    period_ns: u64,
    samples: u64,
    scheduling: TimerScheduling,
) -> Result<TimerMeasurement, HistogramError> {
    let period_ns = period_ns.max(1_000);
    let name = match scheduling {
        TimerScheduling::Other => TIMER_LATENESS_NAME,
        TimerScheduling::Fifo(_) => TIMER_LATENESS_RT_NAME,
    };
    let mut h = LatencyHistogram::new(name)?;
    let out = std::thread::scope(|s| {
        s.spawn(move || {
            let detail = match scheduling {
                TimerScheduling::Other => "SCHED_OTHER".to_string(),
                TimerScheduling::Fifo(p) => {
                    let report = kestrel_rt::apply(&kestrel_rt::RtSettings {
                        rt_priority: Some(p),
                        ..Default::default()
                    });
                    match report.refusals().next() {
                        None => format!("SCHED_FIFO {p}"),
                        Some((_, r)) => format!(
                            "SCHED_FIFO {p} refused ({}), measured under SCHED_OTHER",
                            r.reason
                        ),
                    }
                }
            };
            // SAFETY: PR_SET_TIMERSLACK only changes the calling thread's
            // timer slack; no memory is passed.
            let _ =
                unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, TIMER_SLACK_NS as libc::c_ulong) };
            let mut deadline = kestrel_bus::now_ns() + period_ns;
            for _ in 0..samples {
                kestrel_rt::sleep_until_ns(deadline);
                let now = kestrel_bus::now_ns();
                h.record(now.saturating_sub(deadline));
                deadline += period_ns;
                if now >= deadline {
                    deadline += (now - deadline) / period_ns * period_ns + period_ns;
                }
            }
            TimerMeasurement {
                histogram: h,
                detail,
            }
        })
        .join()
    });
    out.map_err(|_| HistogramError::Log {
        what: name.into(),
        reason: "the measuring thread panicked".into(),
    })
}

/// The scheduled spin's margin from a lateness measurement: 2 × p90 + 50 µs,
/// clamped to [[`MARGIN_MIN_US`], [`MARGIN_MAX_US`]] µs. The margin must
/// absorb the waiting process's own wake-up lateness *and* the jitter of the
/// publisher, whose wake-up is just as late; measured on the 2-vCPU VM
/// (p90 ≈ 20 µs): a 30 µs margin (p90 + 10) missed most samples (sensor→motor
/// p50 125 µs), 100 µs caught them (p50 17 µs) at ≤ 5 % CPU per process.
pub fn margin_us(lateness: &LatencySummary) -> u32 {
    let us = 2 * (lateness.p90_ns / 1_000) + 50;
    (us.min(u64::from(MARGIN_MAX_US)) as u32).max(MARGIN_MIN_US)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lateness_is_recorded_per_wake_and_margin_is_clamped() {
        let h = measure_timer_lateness(1_000_000, 20).unwrap();
        assert_eq!(h.count(), 20);
        let s = h.summary();
        assert!(s.p50_ns <= s.max_ns);
        let mut l = s;
        l.p90_ns = 0;
        assert_eq!(margin_us(&l), 50);
        l.p90_ns = 25_000;
        assert_eq!(margin_us(&l), 100);
        l.p90_ns = 5_000_000;
        assert_eq!(margin_us(&l), MARGIN_MAX_US);
    }

    /// The SCHED_FIFO measurement is its own histogram and says what its
    /// thread got: the priority, or the OS's refusal (then SCHED_OTHER).
    #[test]
    fn a_fifo_measurement_names_its_scheduling() {
        let m = measure_timer_lateness_with(1_000_000, 20, TimerScheduling::Fifo(80)).unwrap();
        assert_eq!(m.histogram.count(), 20);
        assert_eq!(m.histogram.name(), TIMER_LATENESS_RT_NAME);
        assert!(
            m.detail == "SCHED_FIFO 80" || m.detail.starts_with("SCHED_FIFO 80 refused ("),
            "{}",
            m.detail
        );
        let m = measure_timer_lateness_with(1_000_000, 5, TimerScheduling::Other).unwrap();
        assert_eq!(
            (m.histogram.name(), m.detail.as_str()),
            (TIMER_LATENESS_NAME, "SCHED_OTHER")
        );
    }
}
