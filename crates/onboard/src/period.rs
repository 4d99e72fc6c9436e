//! How regularly something periodic arrives: the intervals between arrivals against the
//! configured period — their mean, and the p99 and largest deviation (jitter).

use std::collections::VecDeque;

use serde::Serialize;

/// The intervals between arrivals.
#[derive(Clone, Debug, Default)]
pub struct PeriodStats {
    last_us: Option<u64>,
    intervals_us: VecDeque<u64>,
}

/// What the intervals came to, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PeriodSummary {
    pub count: usize,
    pub nominal_ms: f64,
    pub mean_ms: f64,
    pub p99_jitter_ms: f64,
    pub max_jitter_ms: f64,
}

/// At most this many intervals are kept (ten minutes at 100 Hz), the oldest dropped.
const MAX_INTERVALS: usize = 60_000;

impl PeriodStats {
    pub fn arrived(&mut self, now_us: u64) {
        if let Some(last) = self.last_us {
            if self.intervals_us.len() == MAX_INTERVALS {
                self.intervals_us.pop_front();
            }
            self.intervals_us.push_back(now_us.saturating_sub(last));
        }
        self.last_us = Some(now_us);
    }

    /// Against `nominal_ms`: `None` before two arrivals.
    pub fn summary(&self, nominal_ms: f64) -> Option<PeriodSummary> {
        if self.intervals_us.is_empty() {
            return None;
        }
        let ms: Vec<f64> = self
            .intervals_us
            .iter()
            .map(|&t| t as f64 / 1000.0)
            .collect();
        let mut jitter: Vec<f64> = ms.iter().map(|m| (m - nominal_ms).abs()).collect();
        jitter.sort_by(f64::total_cmp);
        let p99 = jitter[((jitter.len() as f64 * 0.99).ceil() as usize).clamp(1, jitter.len()) - 1];
        Some(PeriodSummary {
            count: ms.len(),
            nominal_ms,
            mean_ms: ms.iter().sum::<f64>() / ms.len() as f64,
            p99_jitter_ms: p99,
            max_jitter_ms: jitter.last().copied().unwrap_or(0.0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_against_the_period() {
        let mut s = PeriodStats::default();
        assert!(s.summary(10.0).is_none());
        // 99 intervals of 10 ms and one of 14 ms: the p99 is the worst of the 99 good ones.
        let mut t = 0;
        for k in 0..101 {
            s.arrived(t);
            t += if k == 50 { 14_000 } else { 10_000 };
        }
        let r = s.summary(10.0).unwrap();
        assert_eq!(r.count, 100);
        assert!((r.mean_ms - 10.04).abs() < 1e-9, "{r:?}");
        assert!(
            r.p99_jitter_ms.abs() < 1e-9 && (r.max_jitter_ms - 4.0).abs() < 1e-9,
            "{r:?}"
        );
    }
}
