//! How late the sends were against their deadlines, and the drift.

use std::time::Instant;

/// Samples kept at each end of a run for the drift estimate.
pub const DRIFT_WINDOW: usize = 64;

/// Running statistics of how late sends were against their deadlines, in
/// constant memory: mean and maximum, and the drift, which compares the
/// median lateness of the first [`DRIFT_WINDOW`] sends with that of the last
/// ones. Medians, because one send delayed by a busy machine says nothing
/// about drift, while a sender that paces relative to its previous send
/// (instead of absolute deadlines) shows its accumulated error there.
#[derive(Clone, Debug, PartialEq)]
pub struct Lateness {
    count: u64,
    sum_s: f64,
    max_s: f64,
    first_at: Option<Instant>,
    last_at: Option<Instant>,
    head: [f64; DRIFT_WINDOW],
    tail: [f64; DRIFT_WINDOW],
}

impl Default for Lateness {
    fn default() -> Self {
        Lateness {
            count: 0,
            sum_s: 0.0,
            max_s: 0.0,
            first_at: None,
            last_at: None,
            head: [0.0; DRIFT_WINDOW],
            tail: [0.0; DRIFT_WINDOW],
        }
    }
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => 0.0,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

impl Lateness {
    /// Records one send that happened `late_s` seconds after its deadline
    /// (negative if early), the deadline being at `deadline`.
    pub fn record(&mut self, deadline: Instant, late_s: f64) {
        self.first_at.get_or_insert(deadline);
        self.last_at = Some(deadline);
        let k = self.count as usize;
        if k < DRIFT_WINDOW {
            self.head[k] = late_s;
        }
        self.tail[k % DRIFT_WINDOW] = late_s;
        self.max_s = if self.count == 0 {
            late_s
        } else {
            self.max_s.max(late_s)
        };
        self.count += 1;
        self.sum_s += late_s;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Mean lateness in seconds (0 with no samples).
    pub fn mean_s(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_s / self.count as f64
        }
    }

    /// Largest lateness in seconds.
    pub fn max_s(&self) -> f64 {
        self.max_s
    }

    /// Median lateness of the first and of the last sends (s).
    pub fn head_tail_medians_s(&self) -> (f64, f64) {
        let n = (self.count as usize).min(DRIFT_WINDOW);
        (median(&self.head[..n]), median(&self.tail[..n]))
    }

    /// Drift over the run (s): how much later the last sends were than the
    /// first ones (median against median). Absolute deadlines keep it near 0.
    pub fn drift_s(&self) -> f64 {
        let (h, t) = self.head_tail_medians_s();
        t - h
    }

    /// Time from the first deadline to the last (s).
    pub fn span_s(&self) -> f64 {
        match (self.first_at, self.last_at) {
            (Some(a), Some(b)) => b.saturating_duration_since(a).as_secs_f64(),
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn lateness_mean_max_and_zero_drift() {
        let t0 = Instant::now();
        let mut l = Lateness::default();
        for k in 0..1000u64 {
            let at = t0 + Duration::from_millis(10 * k);
            // Jitter, and one send held up by a busy machine near the end.
            let late = if k == 991 {
                0.040
            } else if k % 2 == 0 {
                0.0001
            } else {
                0.0003
            };
            l.record(at, late);
        }
        assert_eq!(l.count(), 1000);
        let mean = (0.0001 * 500.0 + 0.0003 * 499.0 + 0.040) / 1000.0;
        assert!((l.mean_s() - mean).abs() < 1e-12, "{}", l.mean_s());
        assert!((l.max_s() - 0.040).abs() < 1e-12);
        assert!(l.drift_s().abs() < 1e-9, "{}", l.drift_s());
        assert!((l.span_s() - 9.99).abs() < 1e-9);
    }

    #[test]
    fn lateness_detects_drift() {
        // A sender that computes deadlines relative to its last send drifts
        // by its own lateness every frame: 0.1 ms per frame.
        let t0 = Instant::now();
        let mut l = Lateness::default();
        for k in 0..300u64 {
            l.record(t0 + Duration::from_micros(33_333 * k), 0.0001 * k as f64);
        }
        // Medians of frames 0..64 and 236..300: 31.5 and 267.5 frames.
        assert!((l.drift_s() - 0.0236).abs() < 1e-6, "{}", l.drift_s());
        let empty = Lateness::default();
        assert_eq!(
            (empty.mean_s(), empty.drift_s(), empty.span_s()),
            (0.0, 0.0, 0.0)
        );
        let mut one = Lateness::default();
        one.record(t0, -0.001);
        assert_eq!((one.max_s(), one.drift_s()), (-0.001, 0.0));
    }
}
