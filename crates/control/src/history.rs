//! The delayed machine's recent poses by the time the machine sampled them, so that a picture
//! taken at one instant is compared with the pose of that instant (a camera's frame and a
//! telemetry sample are seldom taken at the same moment).

use std::collections::VecDeque;

use kinematics::MachineJoints;

/// How far beyond the newest (or before the oldest) sample a pose is still given (µs).
const REACH_US: u64 = 50_000;

/// Poses by sample time on the machine's clock, newest last, at most `capacity`.
#[derive(Clone, Debug)]
pub struct PoseHistory {
    samples: VecDeque<(u64, MachineJoints)>,
    capacity: usize,
}

/// Linear between two poses, `s` in [0, 1].
fn blend(a: &MachineJoints, b: &MachineJoints, s: f64) -> MachineJoints {
    let (a, b) = (a.to_array(), b.to_array());
    MachineJoints::from_array(core::array::from_fn(|k| a[k] + (b[k] - a[k]) * s))
}

impl PoseHistory {
    pub fn new(capacity: usize) -> Self {
        Self {
            samples: VecDeque::with_capacity(capacity.max(2)),
            capacity: capacity.max(2),
        }
    }

    /// Takes a sample; one no newer than the newest is passed over.
    pub fn push(&mut self, t_us: u64, q: MachineJoints) {
        if self.samples.back().is_some_and(|(last, _)| *last >= t_us) {
            return;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((t_us, q));
    }

    pub fn newest(&self) -> Option<MachineJoints> {
        self.samples.back().map(|(_, q)| *q)
    }

    /// The pose at `t_us`: between the two samples around it, or the nearest within 50 ms
    /// beyond the ends; None further out.
    pub fn at(&self, t_us: u64) -> Option<MachineJoints> {
        let k = self.samples.partition_point(|(t, _)| *t <= t_us);
        match (
            k.checked_sub(1).map(|i| self.samples[i]),
            self.samples.get(k),
        ) {
            (Some((t0, a)), Some((t1, b))) => {
                Some(blend(&a, b, (t_us - t0) as f64 / (t1 - t0).max(1) as f64))
            }
            (Some((t0, a)), None) if t_us - t0 <= REACH_US => Some(a),
            (None, Some((t1, b))) if t1 - t_us <= REACH_US => Some(*b),
            _ => None,
        }
    }

    /// How fast the fastest joint moved around `t_us` (rad/s: every machine joint is an
    /// angle), from the two samples around it.
    pub fn speed_at(&self, t_us: u64) -> Option<f64> {
        let k = self.samples.partition_point(|(t, _)| *t <= t_us);
        let (t0, a) = self.samples.get(k.checked_sub(1)?)?;
        let (t1, b) = self.samples.get(k)?;
        let dt = (t1 - t0) as f64 * 1e-6;
        let (a, b) = (a.to_array(), b.to_array());
        (dt > 0.0).then(|| (0..5).map(|j| (b[j] - a[j]).abs() / dt).fold(0.0, f64::max))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(swing: f64) -> MachineJoints {
        MachineJoints {
            swing_rad: swing,
            ..MachineJoints::default()
        }
    }

    #[test]
    fn a_pose_is_found_between_its_samples_and_not_far_beyond_them() {
        let mut h = PoseHistory::new(8);
        for (t, s) in [
            (1_000_000, 0.0),
            (1_020_000, 0.2),
            (1_020_000, 9.0),
            (1_040_000, 0.4),
        ] {
            h.push(t, q(s));
        }
        let at = |t| h.at(t).map(|q| q.swing_rad);
        assert!((at(1_010_000).unwrap() - 0.1).abs() < 1e-12);
        assert!((at(1_030_000).unwrap() - 0.3).abs() < 1e-12);
        // A repeated sample time keeps the first.
        assert!((at(1_020_000).unwrap() - 0.2).abs() < 1e-12);
        assert_eq!(at(1_060_000), Some(0.4));
        assert_eq!(at(2_000_000), None);
        assert_eq!(at(900_000), None);
        assert!((h.speed_at(1_030_000).unwrap() - 10.0).abs() < 1e-9);
    }
}
