//! The predicted path of the fingertip, drawn as a trail: over the in-flight horizon (the
//! setpoints already sent that the machine has not yet acted on — the virtual robot's own
//! recent poses, which the machine reaches one uplink delay later) and over the next second
//! under the current stick input (the virtual robot run on at the rates safety allows now).

use std::collections::VecDeque;

use kinematics::{MachineJoints, Robot};
use nalgebra::Point3;

/// How far ahead the trail goes under the current input.
pub const LOOKAHEAD_S: f64 = 1.0;
const LOOKAHEAD_STEPS: usize = 10;
/// Poses kept: enough for a 2 s uplink at the display's sampling.
const KEPT: usize = 256;
/// The in-flight part is sampled at most this often (µs).
const SAMPLE_US: u64 = 20_000;

/// The two parts of the trail, base frame, metres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PredictedPath {
    /// From the predicted machine now through the setpoints in flight, oldest first.
    pub in_flight: Vec<Point3<f64>>,
    /// From the virtual robot now, one second on under the current rates.
    pub ahead: Vec<Point3<f64>>,
}

/// Remembers the virtual robot's recent fingertip positions.
#[derive(Clone, Debug, Default)]
pub struct PathTracker {
    tips: VecDeque<(u64, Point3<f64>)>,
}

fn tip(robot: &Robot, q: &MachineJoints) -> Point3<f64> {
    robot.base_from_upper_tip(q).translation.vector.into()
}

impl PathTracker {
    /// Takes the virtual robot at `t_us`.
    pub fn observe(&mut self, robot: &Robot, t_us: u64, virtual_q: &MachineJoints) {
        if self
            .tips
            .back()
            .is_some_and(|(t, _)| t_us < t + SAMPLE_US && t_us >= *t)
        {
            return;
        }
        // A clock that went back (a replay scrubbed backwards) starts the trail again.
        if self.tips.back().is_some_and(|(t, _)| t_us < *t) {
            self.tips.clear();
        }
        if self.tips.len() == KEPT {
            self.tips.pop_front();
        }
        self.tips.push_back((t_us, tip(robot, virtual_q)));
    }

    /// The trail at `t_us`, for an uplink delay of `uplink_us`: the in-flight part starts at
    /// the predicted machine (where it is now) and runs through the setpoints sent since
    /// `t_us − uplink_us`; the part ahead runs the virtual robot on at `rates` (rad/s) within
    /// the joint limits.
    pub fn path(
        &self,
        robot: &Robot,
        t_us: u64,
        uplink_us: u64,
        predicted: Option<&MachineJoints>,
        virtual_q: &MachineJoints,
        rates: &[f64; 5],
    ) -> PredictedPath {
        let since = t_us.saturating_sub(uplink_us);
        let in_flight = predicted
            .map(|p| tip(robot, p))
            .into_iter()
            .chain(
                self.tips
                    .iter()
                    .filter(|(t, _)| *t >= since && *t <= t_us)
                    .map(|(_, p)| *p),
            )
            .chain(std::iter::once(tip(robot, virtual_q)))
            .collect();
        PredictedPath {
            in_flight,
            ahead: ahead(robot, virtual_q, rates),
        }
    }
}

fn ahead(robot: &Robot, q: &MachineJoints, rates: &[f64; 5]) -> Vec<Point3<f64>> {
    let limits = robot.limits();
    let start = q.to_array();
    let dt = LOOKAHEAD_S / LOOKAHEAD_STEPS as f64;
    (0..=LOOKAHEAD_STEPS)
        .map(|k| {
            let t = dt * k as f64;
            let at = MachineJoints::from_array(core::array::from_fn(|j| {
                (start[j] + rates[j] * t).clamp(limits[j].lower, limits[j].upper)
            }));
            tip(robot, &at)
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact where the same arithmetic gives the same bits
mod tests {
    use super::*;

    fn robot() -> Robot {
        Robot::builtin().expect("the built-in robot loads")
    }

    /// Mid-range in every joint but the swing.
    fn pose(swing: f64) -> MachineJoints {
        let l = robot().limits().map(|r| 0.5 * (r.lower + r.upper));
        let mut a = l;
        a[0] = swing;
        MachineJoints::from_array(a)
    }

    #[test]
    fn the_in_flight_part_runs_from_the_machine_through_the_setpoints_sent_within_the_uplink() {
        let r = robot();
        let mut tracker = PathTracker::default();
        for k in 0..50u64 {
            tracker.observe(&r, k * 20_000, &pose(k as f64 * 0.01));
        }
        let now = 49 * 20_000;
        let machine = pose(0.0);
        let p = tracker.path(&r, now, 200_000, Some(&machine), &pose(0.49), &[0.0; 5]);
        // The machine, the ten setpoints from the last 200 ms (and the one at its edge), now.
        assert_eq!(p.in_flight.len(), 1 + 11 + 1);
        assert_eq!(p.in_flight[0], tip(&r, &machine));
        assert_eq!(p.in_flight[1], tip(&r, &pose(0.39)));
        assert_eq!(
            *p.in_flight.last().unwrap_or(&Point3::origin()),
            tip(&r, &pose(0.49))
        );
        // A longer delay shows more of what is in flight.
        let longer = tracker.path(&r, now, 600_000, Some(&machine), &pose(0.49), &[0.0; 5]);
        assert!(longer.in_flight.len() > p.in_flight.len());
    }

    #[test]
    fn the_part_ahead_follows_the_rates_and_stops_at_the_joint_limits() {
        let r = robot();
        let tracker = PathTracker::default();
        let still = tracker.path(&r, 0, 0, None, &pose(0.0), &[0.0; 5]);
        assert!(still.ahead.windows(2).all(|w| (w[1] - w[0]).norm() < 1e-12));
        let swinging = tracker.path(&r, 0, 0, None, &pose(0.0), &[0.5, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(swinging.ahead.len(), LOOKAHEAD_STEPS + 1);
        assert_eq!(swinging.ahead[LOOKAHEAD_STEPS], tip(&r, &pose(0.5)));
        let upper = r.limits()[0].upper;
        let past = tracker.path(&r, 0, 0, None, &pose(upper), &[1.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(past.ahead.windows(2).all(|w| (w[1] - w[0]).norm() < 1e-12));
    }
}
