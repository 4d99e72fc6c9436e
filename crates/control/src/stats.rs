//! Sample statistics for the figures the daemon and the evaluation report.

/// Fixed-capacity sample store: pushes never allocate; the oldest are overwritten.
#[derive(Debug)]
pub struct Samples {
    values: Vec<f64>,
    next: usize,
    full: bool,
}

impl Samples {
    /// Filled rather than zeroed, so that every page is resident from the start: a zeroed
    /// buffer's pages would be faulted in one by one as the run goes on, on the control thread
    /// and as apparent memory growth.
    pub fn new(capacity: usize) -> Self {
        Self {
            values: vec![f64::NAN; capacity.max(1)],
            next: 0,
            full: false,
        }
    }

    pub fn push(&mut self, v: f64) {
        self.values[self.next] = v;
        self.next = (self.next + 1) % self.values.len();
        self.full |= self.next == 0;
    }

    pub fn sorted(&self) -> Vec<f64> {
        let n = if self.full {
            self.values.len()
        } else {
            self.next
        };
        let mut v = self.values[..n].to_vec();
        v.sort_by(f64::total_cmp);
        v
    }
}

/// p50, p99, max of a sorted slice.
pub fn percentiles(v: &[f64]) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let at = |q: f64| v[((v.len() as f64 * q) as usize).min(v.len() - 1)];
    (at(0.5), at(0.99), v[v.len() - 1])
}

/// p50, p95, max of a sorted slice; None when empty.
pub fn p50_p95_max(v: &[f64]) -> Option<[f64; 3]> {
    let at = |q: f64| v[((v.len() as f64 * q) as usize).min(v.len() - 1)];
    (!v.is_empty()).then(|| [at(0.5), at(0.95), v[v.len() - 1]])
}

/// Root mean square (NaN when empty).
pub fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
}

/// A straight line fitted by least squares, and how much of the variance it explains.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Fit {
    pub intercept: f64,
    pub slope: f64,
    pub r_squared: f64,
}

/// The least-squares line through the points; none for fewer than two distinct x.
pub fn fit_line(points: &[(f64, f64)]) -> Option<Fit> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = points.iter().map(|p| (p.1 - my).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let r_squared = if syy > 0.0 {
        (sxy * sxy) / (sxx * syy)
    } else {
        1.0
    };
    Some(Fit {
        intercept: my - slope * mx,
        slope,
        r_squared,
    })
}

/// The upper bounds of the tick-lateness histogram's buckets, µs (the metrics' buckets): from
/// what a real-time loop achieves to what the window or a busy machine costs.
pub const LATENESS_BOUNDS_US: [f64; 10] = [
    5.0, 10.0, 25.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 5000.0, 20000.0,
];

/// Counts of `samples` (µs) per bucket of [`LATENESS_BOUNDS_US`], the last above them all.
pub fn lateness_counts(samples: &[f64]) -> [u32; LATENESS_BOUNDS_US.len() + 1] {
    let mut counts = [0; LATENESS_BOUNDS_US.len() + 1];
    for s in samples {
        let k = LATENESS_BOUNDS_US.partition_point(|b| b < s);
        counts[k] += 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_fit_recovers_a_known_line_and_its_scatter() {
        let f = fit_line(&[(0.0, 30.0), (1.0, 45.0), (2.0, 60.0), (4.0, 90.0)]).unwrap();
        assert!((f.slope - 15.0).abs() < 1e-9 && (f.intercept - 30.0).abs() < 1e-9);
        assert!((f.r_squared - 1.0).abs() < 1e-12);
        let g = fit_line(&[(0.0, 0.0), (1.0, 1.0), (2.0, 0.0), (3.0, 1.0)]).unwrap();
        assert!(g.r_squared < 0.5, "{g:?}");
        assert!(fit_line(&[(1.0, 2.0)]).is_none());
        assert!(fit_line(&[(1.0, 2.0), (1.0, 3.0)]).is_none());
    }

    #[test]
    fn ring_keeps_the_latest_and_percentiles_rank_them() {
        let mut s = Samples::new(4);
        for v in [9.0, 1.0, 2.0, 3.0, 4.0] {
            s.push(v);
        }
        let sorted = s.sorted();
        assert_eq!(sorted.len(), 4);
        assert!(
            sorted.iter().all(|v| *v < 9.0),
            "the oldest was overwritten"
        );
        let (p50, _, max) = percentiles(&sorted);
        assert!((p50 - 3.0).abs() < 1e-12 && (max - 4.0).abs() < 1e-12);
        assert!((rms(&[3.0, 4.0]) - 12.5f64.sqrt()).abs() < 1e-12);
        assert!(rms(&[]).is_nan());
    }

    #[test]
    fn lateness_counts_fall_in_the_first_bucket_at_or_above_them() {
        let c = lateness_counts(&[0.0, 5.0, 5.1, 99.0, 30_000.0]);
        assert_eq!(c[0], 2, "at or below 5 µs");
        assert_eq!(c[1], 1);
        assert_eq!(c[4], 1, "99 µs in the 100 µs bucket");
        assert_eq!(c[LATENESS_BOUNDS_US.len()], 1, "above every bound");
        assert_eq!(c.iter().sum::<u32>(), 5);
    }
}
