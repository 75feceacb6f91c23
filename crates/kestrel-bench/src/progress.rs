//! A one-line progress indicator on stderr.

use std::io::Write as _;

/// Prints `\r<label> [#####     ]  42 %` on stderr when the percentage
/// changes, and a newline at [`finish`](Self::finish). Never call it from a
/// timed section (it writes to stderr).
#[derive(Debug, Clone)]
pub struct Progress {
    label: String,
    last_percent: Option<u64>,
    enabled: bool,
}

impl Progress {
    /// A progress line labelled `label`; `enabled = false` prints nothing
    /// (e.g. when stderr is not a terminal or in `--quiet` mode).
    pub fn new(label: impl Into<String>, enabled: bool) -> Self {
        Self {
            label: label.into(),
            last_percent: None,
            enabled,
        }
    }

    /// The text shown for `done` of `total`.
    pub fn line(&self, done: u64, total: u64) -> String {
        let pct = (done.min(total) * 100).checked_div(total).unwrap_or(100);
        let filled = (pct / 5) as usize;
        format!(
            "{} [{}{}] {pct:>3} %",
            self.label,
            "#".repeat(filled),
            " ".repeat(20 - filled)
        )
    }

    /// Report `done` of `total` units.
    pub fn update(&mut self, done: u64, total: u64) {
        let pct = (done.min(total) * 100).checked_div(total).unwrap_or(100);
        if !self.enabled || self.last_percent == Some(pct) {
            return;
        }
        self.last_percent = Some(pct);
        let mut e = std::io::stderr().lock();
        let _ = write!(e, "\r{}", self.line(done, total));
        let _ = e.flush();
    }

    /// End the line.
    pub fn finish(&mut self) {
        if self.enabled && self.last_percent.is_some() {
            let _ = writeln!(std::io::stderr());
        }
        self.last_percent = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_shows_percentage_and_bar() {
        let p = Progress::new("uds.poll", false);
        assert_eq!(
            p.line(50, 200),
            format!("uds.poll [{}{}]  25 %", "#".repeat(5), " ".repeat(15))
        );
        assert!(p.line(7, 0).ends_with("100 %"));
        assert!(p.line(300, 200).ends_with("100 %"));
    }
}
