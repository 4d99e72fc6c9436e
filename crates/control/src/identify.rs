//! Online identification of the machine from its telemetry against the commands it acted on.
//!
//! The predictor keeps its nominal model's structure; what it learns is three factors per
//! axis (the four cylinders and the swing) on that model's parameters: the flow gain (speed per
//! open spool: pump sharing, relief, load and wear all show here), the valve lag and the local
//! servo's gain. Each update replays the last `WINDOW_US` of commands from the state measured
//! then, with the current factors and with each factor nudged, and compares the result with
//! the state measured now: a normalised least-mean-squares step along the finite-difference
//! sensitivities. The factors stay within `BOUND` and an axis that did not move
//! (no sensitivity) is left alone, so the estimate is bounded and cannot drift while the
//! machine stands still. The same update keeps running, so it follows a change (a payload
//! picked up) as it converged in the first place.

use std::collections::VecDeque;

use serde::Serialize;

use plant::{Params, Setpoint, State};

/// How far back each update replays the commands.
const WINDOW_US: u64 = 300_000;
/// Telemetry samples between updates (100 Hz telemetry: 20 updates a second).
const EVERY: u32 = 5;
/// Each factor (flow gain, lag, servo gain) stays within [1/BOUND, BOUND] of nominal: a lag
/// may grow more, since compliance and a slower spool all add to it.
const BOUND: [f64; 3] = [2.0, 5.0, 2.0];
/// Finite-difference step on the log of a factor.
const NUDGE: f64 = 0.05;
/// Adaptation rate of the normalised step.
const RATE: f64 = 0.15;
/// Sensitivity below which an axis counts as unexcited, squared (stroke m, swing rad, per
/// unit of log factor): about a quarter of a millimetre or of a milliradian. The servo's
/// dead-band compensation tracks so closely that a machine's flow gain shows in little more.
const QUIET: [f64; 5] = [5.0e-8, 5.0e-8, 5.0e-8, 5.0e-8, 5.0e-8];
/// Samples kept to start the replays from (a little over the window at 100 Hz).
const KEPT: usize = 64;

/// Names of the identified axes, in order.
pub const AXIS_NAMES: [&str; 5] = ["boom", "arm", "wrist", "gripper", "swing"];

/// One axis's identified factors on its nominal parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AxisFactors {
    pub flow_gain: f64,
    pub lag: f64,
    pub servo_gain: f64,
}

impl Default for AxisFactors {
    fn default() -> Self {
        Self {
            flow_gain: 1.0,
            lag: 1.0,
            servo_gain: 1.0,
        }
    }
}

/// What the identification has found so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimates {
    /// Boom, arm, wrist, gripper, swing.
    pub axes: [AxisFactors; 5],
    /// Updates that moved an estimate (an axis excited enough to learn from).
    pub updates: u64,
}

/// The online identification.
#[derive(Clone, Debug)]
pub struct Identifier {
    nominal: Params,
    /// Log factors per axis: flow gain, lag, servo gain.
    theta: [[f64; 3]; 5],
    samples: VecDeque<(u64, State)>,
    since_update: u32,
    updates: u64,
}

impl Identifier {
    pub fn new(nominal: Params) -> Self {
        Self {
            nominal,
            theta: [[0.0; 3]; 5],
            samples: VecDeque::with_capacity(KEPT),
            since_update: 0,
            updates: 0,
        }
    }

    /// The nominal parameters with the factors found.
    pub fn params(&self) -> Params {
        with_factors(&self.nominal, &self.theta)
    }

    pub fn estimates(&self) -> Estimates {
        Estimates {
            axes: self.theta.map(|t| AxisFactors {
                flow_gain: t[0].exp(),
                lag: t[1].exp(),
                servo_gain: t[2].exp(),
            }),
            updates: self.updates,
        }
    }

    /// Forgets the samples (the link or the robot restarted); keeps what was learnt.
    pub fn forget_samples(&mut self) {
        self.samples.clear();
    }

    /// When an update is due for a sample at `sample_us`: the earlier measured state to replay
    /// from, and its time.
    pub fn due(&mut self, sample_us: u64) -> Option<(u64, State)> {
        self.since_update += 1;
        if self.since_update < EVERY {
            return None;
        }
        let from = sample_us.checked_sub(WINDOW_US)?;
        // The newest sample at least a window old.
        let start = self.samples.iter().rev().find(|(t, _)| *t <= from)?;
        // A sample much older than the window (a gap in telemetry) is no start.
        (from - start.0 <= WINDOW_US / 4).then_some(*start)
    }

    /// Remembers a measured state (in order of sample time; out-of-order ones are ignored).
    pub fn remember(&mut self, sample_us: u64, measured: State) {
        if self.samples.back().is_some_and(|(t, _)| *t >= sample_us) {
            return;
        }
        if self.samples.len() == KEPT {
            self.samples.pop_front();
        }
        self.samples.push_back((sample_us, measured));
    }

    /// One update: `steps` is the schedule of setpoints (each with its duration, s) the robot
    /// acted on from the start state's time to the measured state's.
    pub fn update(
        &mut self,
        start: &State,
        steps: &[(f64, Setpoint)],
        measured: &State,
        loads_n: &[f64; 4],
    ) {
        self.since_update = 0;
        let mut moved = false;
        for axis in 0..5 {
            let replay = |theta: &[f64; 3]| {
                let mut all = self.theta;
                all[axis] = *theta;
                replay_axis(
                    &with_factors(&self.nominal, &all),
                    axis,
                    start,
                    steps,
                    loads_n,
                )
            };
            let base = replay(&self.theta[axis]);
            let residual = measured_axis(measured, axis) - base;
            let mut grad = [0.0; 3];
            for (j, g) in grad.iter_mut().enumerate() {
                let mut nudged = self.theta[axis];
                nudged[j] += NUDGE;
                *g = (replay(&nudged) - base) / NUDGE;
            }
            let power: f64 = grad.iter().map(|g| g * g).sum();
            if power < QUIET[axis] {
                continue;
            }
            moved = true;
            for ((t, g), bound) in self.theta[axis].iter_mut().zip(grad).zip(BOUND) {
                *t = (*t + RATE * residual * g / power).clamp(-bound.ln(), bound.ln());
            }
        }
        if moved {
            self.updates += 1;
        }
    }
}

/// The value identification compares for an axis: a cylinder's stroke or the swing angle.
fn measured_axis(s: &State, axis: usize) -> f64 {
    if axis < 4 {
        s.axes[axis].stroke_m
    } else {
        s.swing_rad
    }
}

/// Replays one axis from `start` through `steps`, alone (the nominal model's axes are
/// independent given their loads).
fn replay_axis(
    params: &Params,
    axis: usize,
    start: &State,
    steps: &[(f64, Setpoint)],
    loads_n: &[f64; 4],
) -> f64 {
    let mut s = *start;
    for (dt, sp) in steps {
        if axis < 4 {
            plant::step_axis(
                &params.axes[axis],
                &mut s.axes[axis],
                sp.strokes_m[axis],
                sp.speeds_m_s[axis],
                sp.enabled,
                loads_n[axis],
                *dt,
            );
        } else {
            plant::step_swing(&params.swing, &mut s, sp, *dt);
        }
    }
    measured_axis(&s, axis)
}

/// `nominal` with each axis's log factors applied.
fn with_factors(nominal: &Params, theta: &[[f64; 3]; 5]) -> Params {
    let mut p = *nominal;
    for (a, t) in p.axes.iter_mut().zip(theta) {
        a.flow_gain *= t[0].exp();
        a.valve_lag_s *= t[1].exp();
        a.servo_gain_per_m *= t[2].exp();
    }
    let t = theta[4];
    p.swing.flow_gain *= t[0].exp();
    p.swing.lag_s *= t[1].exp();
    p.swing.servo_gain_per_rad *= t[2].exp();
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinematics::Robot;

    /// A machine with known factors, driven to and fro; the identifier, fed its samples,
    /// finds what it needs to replay them.
    /// Returns the boom's replay error over the last window, with what was learnt and with
    /// `reference`.
    fn drive(real: &Params, id: &mut Identifier, seconds: f64, reference: &Params) -> (f64, f64) {
        let mut state = State::default();
        for (a, p) in state.axes.iter_mut().zip(&real.axes) {
            a.stroke_m = 0.5 * p.stroke_m;
        }
        let dt = 0.002;
        let mut schedule: VecDeque<(u64, Setpoint)> = VecDeque::new();
        let mut last_err = (0.0, 0.0);
        let steps = (seconds / dt) as u64;
        for n in 0..steps {
            let t_us = n * 2000;
            let t = t_us as f64 * 1e-6;
            let mut sp = Setpoint {
                enabled: true,
                ..Setpoint::default()
            };
            for k in 0..4 {
                let w = 0.7 + 0.3 * k as f64;
                sp.strokes_m[k] = 0.5 * real.axes[k].stroke_m * (1.0 + 0.4 * (w * t).sin());
                sp.speeds_m_s[k] = 0.5 * real.axes[k].stroke_m * 0.4 * w * (w * t).cos();
            }
            sp.swing_rad = 0.6 * (0.5 * t).sin();
            sp.swing_rate_rad_s = 0.3 * (0.5 * t).cos();
            plant::step(real, &mut state, &sp, &[0.0; 4], dt);
            schedule.push_back((t_us, sp));
            if schedule.len() > 400 {
                schedule.pop_front();
            }
            if n % 5 == 0 {
                if let Some((from, start)) = id.due(t_us) {
                    let steps: Vec<_> = schedule
                        .iter()
                        .filter(|(ts, _)| *ts > from && *ts <= t_us)
                        .map(|(_, sp)| (dt, *sp))
                        .collect();
                    let err = |p: &Params| {
                        (replay_axis(p, 0, &start, &steps, &[0.0; 4]) - state.axes[0].stroke_m)
                            .abs()
                    };
                    last_err = (err(&id.params()), err(reference));
                    id.update(&start, &steps, &state, &[0.0; 4]);
                }
                id.remember(t_us, state);
            }
        }
        last_err
    }

    /// `p` with every cylinder axis's flow gain set to `flow_gain` and its valve lag scaled.
    fn axes_changed(mut p: Params, flow_gain: f64, lag_factor: f64) -> Params {
        for a in &mut p.axes {
            a.flow_gain = flow_gain;
            a.valve_lag_s *= lag_factor;
        }
        p
    }

    #[test]
    fn it_learns_a_slower_machine_and_stays_within_bounds() {
        let robot = Robot::builtin().unwrap();
        let nominal = Params::nominal(&robot);
        let mut real = axes_changed(nominal, 0.75, 1.4);
        real.swing.flow_gain = 0.8;
        let mut id = Identifier::new(nominal);
        let (learnt, nominal_err) = drive(&real, &mut id, 40.0, &nominal);
        let e = id.estimates();
        assert!(e.updates > 100, "{e:?}");
        for a in e.axes {
            for (f, bound) in [a.flow_gain, a.lag, a.servo_gain].into_iter().zip(BOUND) {
                assert!((1.0 / bound..=bound).contains(&f), "{e:?}");
            }
        }
        // The replay with what was learnt ends far closer to the machine than the nominal
        // model's replay.
        assert!(
            learnt < 0.2 * nominal_err && nominal_err > 1e-4,
            "{learnt} vs {nominal_err}: {e:?}"
        );
    }

    /// The machine changes under it (a payload picked up: every axis slower still): within
    /// thirty seconds of motion the estimate has followed, from where it had converged.
    #[test]
    fn it_follows_a_change_of_the_machine() {
        let robot = Robot::builtin().unwrap();
        let nominal = Params::nominal(&robot);
        let before = axes_changed(nominal, 0.9, 1.0);
        let after = axes_changed(nominal, 0.6, 1.3);
        let mut id = Identifier::new(nominal);
        drive(&before, &mut id, 30.0, &nominal);
        let was = id.estimates().axes[0].flow_gain;
        // What was learnt before the change, replayed against the changed machine.
        let stale = id.params();
        let (learnt, stale_err) = drive(&after, &mut id, 30.0, &stale);
        let now = id.estimates().axes[0].flow_gain;
        assert!(now < was - 0.1, "flow gain {was} → {now}");
        assert!(
            learnt < 0.5 * stale_err && stale_err > 1e-4,
            "{learnt} vs {stale_err}"
        );
    }
}
