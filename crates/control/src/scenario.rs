//! Scenarios: a task for the scripted operator, as in the paper's section IV — pick up a
//! brick, swing to a scheduled location, put it down. The operator is modelled as a person
//! at the control PC: it looks at the display (the virtual robot, or with the predictor off
//! the delayed real one) and moves each stick in proportion to what is left to go, step by
//! step, holding still at the task's instants so that they can be compared once settled.

use std::path::Path;

use collision::{GraspEvent, Scene};
use kinematics::ik::solve_grip_midpoint;
use kinematics::{MachineJoints, Robot};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::human::{Aim, Human};
pub use crate::human::{Cycle, CycleMode, HumanModel, WaitEnd};
use crate::operator::OperatorInput;

/// A scenario file (`assets/scenarios/*.toml`).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Where the brick lies, and the scheduled location to put it (centre of the bottom face
    /// on the work surface, base frame, m). Each lies across the swing plane through it, the
    /// way the gripper closes on it.
    pub brick_m: [f64; 3],
    pub place_m: [f64; 3],
    /// Height of the fingertips' midpoint above the surface when gripping.
    pub grip_height_m: f64,
    /// Height above the grip point for approach, lift and swing.
    pub clearance_m: f64,
    /// Opening on approach; closing goes this far past first contact (a firm grip).
    pub open_rad: f64,
    pub squeeze_rad: f64,
    /// How long the operator holds still at each instant (grasp, swing, release).
    pub settle_s: f64,
    pub operator: OperatorModel,
    pub link: plant::SimulatedMachine,
    /// Pass marks for the acceptance test.
    pub tolerances: Tolerances,
}

/// The operator's hand: stick rate in proportion to the error, up to a limit; as `kind`
/// says, at once (`proportional`) or as a person moves it (`human`).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorModel {
    pub gain_per_s: f64,
    pub max_rate_rad_s: [f64; 5],
    /// A step is done when every joint is this close.
    pub tolerance_rad: f64,
    /// A step that takes longer is abandoned (and the run reported as not completed).
    pub step_timeout_s: f64,
    #[serde(default)]
    pub kind: OperatorKind,
    #[serde(default)]
    pub human: HumanModel,
}

/// Which operator works the sticks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OperatorKind {
    /// The stick follows the error at once, every instant: a controller, not a person.
    #[default]
    Proportional,
    /// Reaction time, a threshold below which nothing is corrected, a stick that cannot jump,
    /// and move-and-wait: move a while, let go, wait until the picture settles, then correct.
    Human,
}

#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    pub brick_error_m: f64,
    pub tip_disagreement_m: f64,
}

/// The three instants of the paper's Fig. 5.
pub const INSTANTS: [&str; 3] = ["grasp", "swing", "release"];

/// One step of the task: joint targets, and the instant it ends on, if any.
#[derive(Clone, Debug, Serialize)]
pub struct Step {
    pub name: &'static str,
    pub target: MachineJoints,
    pub instant: Option<&'static str>,
    /// The error the step tolerates at the gripper (m), for an operator who judges by eye:
    /// where the gripper goes to the brick or the spot, half the task's placing tolerance;
    /// in transit, twice it; the fingers, none (they close on the brick or open off it
    /// until they are seen to).
    pub tolerance_m: f64,
    /// How far the gripper moves per radian of each joint at the target (m): what an error
    /// in that joint looks like on the display.
    pub lever_m: [f64; 5],
}

/// Each joint's effect on the upper fingertip at `q` (m/rad): the Jacobian's columns.
fn levers(robot: &Robot, q: &MachineJoints) -> [f64; 5] {
    let frames = robot.frames_at(q);
    let j = kinematics::jacobian::upper_tip_machine(&frames.chain, robot.gear_ratio());
    core::array::from_fn(|k| j.fixed_view::<3, 1>(0, k).norm())
}

/// The brick's yaw lying across the swing plane through it.
pub fn across_swing_plane(p: &[f64; 3]) -> f64 {
    core::f64::consts::FRAC_PI_2 + (-p[2]).atan2(p[0])
}

/// Why a scenario could not be loaded or planned.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A TOML or validation error, as one line naming the field.
    #[error("{path}: {why}")]
    Invalid { path: String, why: String },
    #[error("the {what} pose is out of reach: {why}")]
    Unreachable { what: String, why: String },
    #[error("closing at the grip pose never grasps the brick")]
    NeverGrasps,
    #[error("the collision scene: {0}")]
    Scene(#[from] collision::MeshError),
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: shown.clone(),
            source,
        })?;
        Self::from_toml_str(&text).map_err(|why| ScenarioError::Invalid { path: shown, why })
    }

    /// A scenario from its TOML text, checked; the error names the line or the field.
    pub fn from_toml_str(text: &str) -> Result<Self, String> {
        let s: Self =
            toml::from_str(text).map_err(|e| kinematics::description::toml_error_line(text, &e))?;
        s.validate()?;
        Ok(s)
    }

    fn validate(&self) -> Result<(), String> {
        let finite = self
            .brick_m
            .iter()
            .chain(&self.place_m)
            .chain(&self.operator.max_rate_rad_s)
            .chain(&[
                self.grip_height_m,
                self.clearance_m,
                self.open_rad,
                self.squeeze_rad,
                self.settle_s,
                self.operator.gain_per_s,
                self.operator.tolerance_rad,
                self.operator.step_timeout_s,
            ])
            .all(|v| v.is_finite());
        if !finite {
            return Err("every number must be finite".into());
        }
        if self.operator.gain_per_s <= 0.0 || self.operator.tolerance_rad <= 0.0 {
            return Err("operator.gain_per_s and operator.tolerance_rad must be positive".into());
        }
        if self.settle_s < 0.0 || self.operator.step_timeout_s <= 0.0 {
            return Err("settle_s must not be negative, step_timeout_s must be positive".into());
        }
        self.operator.human.validate()
    }

    /// The brick as the daemon's scene and the simulator take it: x, y, z, yaw.
    pub fn brick(&self) -> [f64; 4] {
        let [x, y, z] = self.brick_m;
        [x, y, z, across_swing_plane(&self.brick_m)]
    }

    /// The task's steps in joint space, by inverse kinematics; closing stops `squeeze_rad`
    /// past the opening at which the fingers first hold the brick.
    pub fn steps(&self, robot: &Robot) -> Result<Vec<Step>, ScenarioError> {
        let down = -core::f64::consts::FRAC_PI_2;
        let at = |p: &[f64; 3], above: f64, opening: f64, what: &str| {
            let mid = Vector3::new(p[0], p[1] + self.grip_height_m + above, p[2]);
            solve_grip_midpoint(robot, mid, down, opening)
                .map(|s| s.machine)
                .map_err(|e| ScenarioError::Unreachable {
                    what: what.to_owned(),
                    why: e.to_string(),
                })
        };
        let (b, p, open, up) = (
            &self.brick_m,
            &self.place_m,
            self.open_rad,
            self.clearance_m,
        );
        let grip = at(b, 0.0, open, "grip")?;
        let closed = self.closing_opening(robot, |o| at(b, 0.0, o, "grip"))? - self.squeeze_rad;
        let tol = self.tolerances.brick_error_m;
        let (placing, transit, fingers) = (0.5 * tol, 2.0 * tol, 0.0);
        let step = |name, target: MachineJoints, instant, tolerance_m| Step {
            name,
            lever_m: levers(robot, &target),
            target,
            instant,
            tolerance_m,
        };
        Ok(vec![
            step("approach", at(b, up, open, "approach")?, None, transit),
            step("descend", grip, None, placing),
            step("close", at(b, 0.0, closed, "grip")?, Some("grasp"), fingers),
            step("lift", at(b, up, closed, "lift")?, None, transit),
            step("swing", at(p, up, closed, "swing")?, Some("swing"), placing),
            step("lower", at(p, 0.0, closed, "place")?, None, placing),
            step("open", at(p, 0.0, open, "place")?, Some("release"), fingers),
            step("retreat", at(p, up, open, "retreat")?, None, transit),
        ])
    }

    /// The opening at which closing at the grip point (the fingertips' midpoint held still,
    /// as the operator closes) first grasps the brick.
    fn closing_opening(
        &self,
        robot: &Robot,
        grip_at: impl Fn(f64) -> Result<MachineJoints, ScenarioError>,
    ) -> Result<f64, ScenarioError> {
        let mut scene = Scene::generated(robot)?;
        let [x, y, z, yaw] = self.brick();
        scene.add_brick([x, y, z], yaw);
        let lower = robot.limits()[4].lower;
        let mut opening = self.open_rad;
        while opening > lower {
            let q = grip_at(opening)?;
            let f = robot.frames_at(&q);
            if scene
                .update(&f, q.opening_rad)
                .events
                .iter()
                .any(|e| matches!(e, GraspEvent::Grasped { .. }))
            {
                return Ok(q.opening_rad);
            }
            opening -= 0.1f64.to_radians();
        }
        Err(ScenarioError::NeverGrasps)
    }
}

/// What the scripted operator does next.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Act {
    Input(OperatorInput),
    /// An instant's hold has ended: the moment to compare the robots.
    Instant(&'static str, OperatorInput),
    /// A step timed out: the task cannot be completed.
    Abandoned(&'static str),
    Done,
}

/// The scripted operator working through the steps.
#[derive(Debug)]
pub struct ScenarioOperator {
    steps: Vec<Step>,
    model: OperatorModel,
    settle_s: f64,
    current: usize,
    step_started_s: Option<f64>,
    reached_s: Option<f64>,
    human: Option<Human>,
    /// What the human aims at in each step: the step's target, except that the fingers are
    /// closed (or opened) until they are seen past it, by the visual threshold.
    human_targets: Vec<MachineJoints>,
}

/// The targets a human aims at: a fingers-only step (no tolerance of its own) goes past its
/// target in the direction it moves by what the eye can see, so that an undershoot within
/// the threshold still squeezes the brick (or clears it).
fn human_targets(steps: &[Step], threshold_m: f64) -> Vec<MachineJoints> {
    let mut from = None::<f64>;
    steps
        .iter()
        .map(|s| {
            let mut q = s.target;
            if let Some(prev) = from
                && s.tolerance_m == 0.0
            {
                let dir = (q.opening_rad - prev).signum();
                q.opening_rad += dir * threshold_m / s.lever_m[4].max(1e-3);
            }
            from = Some(s.target.opening_rad);
            q
        })
        .collect()
}

impl ScenarioOperator {
    pub fn new(scenario: &Scenario, robot: &Robot) -> Result<Self, ScenarioError> {
        let steps = scenario.steps(robot)?;
        Ok(Self {
            human_targets: human_targets(&steps, scenario.operator.human.visual_threshold_m),
            steps,
            model: scenario.operator.clone(),
            settle_s: scenario.settle_s,
            current: 0,
            step_started_s: None,
            reached_s: None,
            human: (scenario.operator.kind == OperatorKind::Human)
                .then(|| Human::new(scenario.operator.human.clone())),
        })
    }

    /// The display lag the HUD shows the operator (s): the link's round trip where the
    /// display shows the delayed machine, none where it shows the virtual robot.
    pub fn set_shown_lag_s(&mut self, lag_s: f64) {
        if let Some(h) = &mut self.human {
            h.set_shown_lag_s(lag_s);
        }
    }

    /// The human operator's move-and-wait cycles so far (none for a proportional one).
    pub fn cycles(&self) -> &[Cycle] {
        self.human.as_ref().map_or(&[], |h| h.cycles())
    }

    pub fn step_name(&self) -> Option<&'static str> {
        self.steps.get(self.current).map(|s| s.name)
    }

    /// The operator at `t_s`, looking at the displayed robot `shown` (none yet: hold still).
    pub fn act(&mut self, t_s: f64, shown: Option<&MachineJoints>) -> Act {
        let hold = OperatorInput::hold();
        let Some(step) = self.steps.get(self.current) else {
            return Act::Done;
        };
        let Some(q) = shown else {
            return Act::Input(hold);
        };
        if self.step_started_s.is_none()
            && let Some(h) = &mut self.human
        {
            h.begin_step();
        }
        let started = *self.step_started_s.get_or_insert(t_s);
        let err: [f64; 5] = core::array::from_fn(|k| step.target.to_array()[k] - q.to_array()[k]);
        let human_rates = match &mut self.human {
            Some(h) if self.reached_s.is_none() => h.act(
                t_s,
                q,
                &Aim {
                    step: step.name,
                    target: &self.human_targets[self.current],
                    lever_m: &step.lever_m,
                    tolerance_m: step.tolerance_m,
                    full: &self.model.max_rate_rad_s,
                },
            ),
            _ => None,
        };
        let close = match &self.human {
            // As far as the eye can tell: the human says when.
            Some(_) => human_rates.is_none(),
            None => err.iter().all(|e| e.abs() < self.model.tolerance_rad),
        };
        if close && self.reached_s.is_none() {
            self.reached_s = Some(t_s);
        }
        if let Some(r) = self.reached_s {
            let wait = if step.instant.is_some() {
                self.settle_s
            } else {
                0.0
            };
            if t_s - r >= wait {
                let instant = step.instant;
                self.current += 1;
                self.step_started_s = None;
                self.reached_s = None;
                return match instant {
                    Some(name) => Act::Instant(name, hold),
                    None => Act::Input(hold),
                };
            }
            // Holding still: the sticks at rest, the deadman held.
            return Act::Input(hold);
        }
        if t_s - started > self.model.step_timeout_s {
            if let Some(h) = &mut self.human {
                h.abandon(t_s, step.name);
            }
            self.current = self.steps.len();
            return Act::Abandoned(step.name);
        }
        let rates = human_rates.unwrap_or_else(|| {
            core::array::from_fn(|k| {
                let m = self.model.max_rate_rad_s[k];
                (self.model.gain_per_s * err[k]).clamp(-m, m)
            })
        });
        Act::Input(OperatorInput { rates, ..hold })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scenarios/paper_iv.toml"),
        )
        .unwrap()
    }

    /// A human operator on the paper's task, the display lag on the HUD as given.
    fn human(seed: u64, lag_s: f64) -> (ScenarioOperator, Vec<Step>) {
        let mut s = scenario();
        s.operator.kind = OperatorKind::Human;
        s.operator.human.seed = seed;
        let robot = Robot::builtin().unwrap();
        let mut op = ScenarioOperator::new(&s, &robot).unwrap();
        op.set_shown_lag_s(lag_s);
        let steps = s.steps(&robot).unwrap();
        (op, steps)
    }

    fn rates(a: Act) -> [f64; 5] {
        match a {
            Act::Input(i) | Act::Instant(_, i) => i.rates,
            other => panic!("{other:?}"),
        }
    }

    /// The first step's target, each joint off by `by` times what moves the gripper by the
    /// visual threshold.
    fn off(steps: &[Step], by: f64) -> MachineJoints {
        let threshold = HumanModel::default().visual_threshold_m;
        let s = &steps[0];
        MachineJoints::from_array(core::array::from_fn(|k| {
            s.target.to_array()[k] - by * threshold / s.lever_m[k]
        }))
    }

    /// When the stick first left rest and when it came back, over `secs` of a picture from
    /// `shown(t)`.
    fn first_move(
        op: &mut ScenarioOperator,
        secs: f64,
        shown: impl Fn(f64) -> MachineJoints,
    ) -> (Option<f64>, Option<f64>) {
        let (mut first, mut back) = (None, None);
        for k in 0..(secs * 100.0) as u32 {
            let t = f64::from(k) * 0.01;
            let moving = rates(op.act(t, Some(&shown(t)))).iter().any(|r| *r != 0.0);
            match (moving, first, back) {
                (true, None, _) => first = Some(t),
                (false, Some(_), None) => back = Some(t),
                _ => {}
            }
        }
        (first, back)
    }

    #[test]
    fn under_a_long_lag_a_human_reacts_late_moves_open_loop_then_lets_go_to_wait() {
        let (mut op, steps) = human(1, 4.0);
        // A picture that never changes: as if the machine answered nothing yet.
        let shown = off(&steps, 20.0);
        let (first, back) = first_move(&mut op, 6.0, |_| shown);
        let (first, back) = (first.unwrap(), back.unwrap());
        let m = HumanModel::default();
        // A reaction time and a fixation of a still picture before the first move...
        assert!(
            first >= m.reaction_s - m.reaction_spread_s + m.fixation_s - 0.02,
            "moved at {first} s"
        );
        // ...then hands off though the error is still there, and no new move within the
        // round trip that the answer takes.
        assert!(back > first, "{first}..{back}");
        let again = (0..400).find_map(|k| {
            let t = 6.0 + f64::from(k) * 0.01;
            rates(op.act(t, Some(&shown)))
                .iter()
                .any(|r| *r != 0.0)
                .then_some(t)
        });
        assert!(
            again.is_none_or(|t| t - back >= 4.0),
            "moved again at {again:?}, {back} s after letting go"
        );
        let c = op.cycles();
        assert_eq!(c[0].mode, CycleMode::MoveAndWait, "{c:?}");
        // The stick's way back to rest (a quarter second at most) follows the logged hold.
        let held = back - first;
        assert!(
            c[0].move_s <= held + 0.01 && held <= c[0].move_s + 0.26,
            "{held} s: {c:?}"
        );
    }

    #[test]
    fn under_a_short_lag_a_human_tracks_without_letting_go() {
        let (mut op, steps) = human(1, 0.0);
        let shown = off(&steps, 20.0);
        let (first, back) = first_move(&mut op, 6.0, |_| shown);
        assert!(first.is_some() && back.is_none(), "{first:?} {back:?}");
        assert!(op.cycles().is_empty(), "no cycle ends while tracking");
    }

    #[test]
    fn sensor_noise_below_the_threshold_is_a_still_picture() {
        let (mut op, steps) = human(4, 4.0);
        let base = off(&steps, 20.0);
        let jitter = off(&steps, 20.3);
        let (first, _) = first_move(&mut op, 2.0, |t| {
            if ((t * 100.0).round() as u64).is_multiple_of(2) {
                base
            } else {
                jitter
            }
        });
        assert!(
            first.is_some(),
            "a jittering picture was never still enough to act on"
        );
    }

    #[test]
    fn a_human_waits_while_the_picture_still_moves() {
        let (mut op, steps) = human(2, 4.0);
        let start = off(&steps, 20.0);
        // The picture drifts on its own from the start (a lagging picture catching up),
        // by a threshold every tenth of a second.
        let (first, _) = first_move(&mut op, 3.0, |t| {
            MachineJoints::from_array(core::array::from_fn(|k| {
                start.to_array()[k]
                    + 10.0 * t * (off(&steps, 0.0).to_array()[k] - off(&steps, 1.0).to_array()[k])
            }))
        });
        assert_eq!(first, None, "corrected while the picture was moving");
    }

    #[test]
    fn a_human_does_not_correct_what_they_cannot_see() {
        let (mut op, steps) = human(3, 4.0);
        let shown = off(&steps, 0.5);
        assert_eq!(op.step_name(), Some("approach"));
        for k in 0..100 {
            let r = rates(op.act(f64::from(k) * 0.01, Some(&shown)));
            assert!(r.iter().all(|r| *r == 0.0), "{r:?}");
            if op.step_name() != Some("approach") {
                break;
            }
        }
        // Reached as far as the eye can tell, without a correction.
        assert_eq!(op.step_name(), Some("descend"));
    }

    #[test]
    fn the_same_seed_gives_the_same_operator_and_another_seed_another() {
        let run = |seed| {
            let (mut op, steps) = human(seed, 4.0);
            let shown = off(&steps, 20.0);
            (0..300)
                .map(|k| rates(op.act(f64::from(k) * 0.01, Some(&shown))))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn malformed_scenarios_name_the_line_or_the_field() {
        let e = Scenario::from_toml_str("settle_s = [").unwrap_err();
        assert!(e.contains("line 1"), "{e}");
        let e = Scenario::from_toml_str("no_such_key = 1\n").unwrap_err();
        assert!(e.contains("no_such_key"), "{e}");
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/scenarios/paper_iv.toml"
        ))
        .unwrap();
        assert!(Scenario::from_toml_str(&text).is_ok());
        // The human model's numbers are checked, and a parameter of the old model is named.
        for (bad, named) in [
            ("reaction_s = -0.1", "operator.human"),
            ("crossover_rad = 2.0", "crossover_rad"),
            ("fixation_s = nan", "operator.human"),
            ("move_s = 0.8", "move_s"),
        ] {
            let e =
                Scenario::from_toml_str(&format!("{text}\n[operator.human]\n{bad}\n")).unwrap_err();
            assert!(e.contains(named), "{bad}: {e}");
        }
        let e = Scenario::load(Path::new("/no/such/scenario.toml")).unwrap_err();
        assert!(e.to_string().contains("/no/such/scenario.toml"), "{e}");
    }

    #[test]
    fn the_paper_scenario_has_reachable_steps_that_grasp() {
        let r = Robot::builtin().unwrap();
        let s = scenario();
        let steps = s.steps(&r).unwrap();
        assert_eq!(steps.len(), 8);
        let instants: Vec<_> = steps.iter().filter_map(|s| s.instant).collect();
        assert_eq!(instants, INSTANTS);
        // Closing stops past first contact, and short of the fingers' limit.
        let close = &steps[2].target;
        assert!(close.opening_rad < s.open_rad && close.opening_rad > r.limits()[4].lower);
    }

    #[test]
    fn the_operator_follows_the_display_and_marks_each_instant() {
        let r = Robot::builtin().unwrap();
        let s = scenario();
        let mut op = ScenarioOperator::new(&s, &r).unwrap();
        // A display that does exactly what the sticks say (no delay, no lag).
        let mut q = r.home();
        let mut instants = Vec::new();
        let dt = 0.01;
        // On a perfect machine the task grasps the brick and puts it on the scheduled spot.
        let mut scene = Scene::generated(&r).unwrap();
        let [x, y, z, yaw] = s.brick();
        scene.add_brick([x, y, z], yaw);
        let mut events = Vec::new();
        for k in 0..20_000 {
            let input = match op.act(k as f64 * dt, Some(&q)) {
                Act::Input(i) => i,
                Act::Instant(name, i) => {
                    instants.push(name);
                    i
                }
                Act::Done => break,
                Act::Abandoned(step) => panic!("abandoned {step}"),
            };
            assert!(input.deadman);
            let mut a = q.to_array();
            for (j, v) in a.iter_mut().enumerate() {
                *v += input.rates[j] * dt;
            }
            q = MachineJoints::from_array(a);
            let f = r.frames_at(&q);
            events.extend(scene.update(&f, q.opening_rad).events.iter().copied());
        }
        assert_eq!(
            events,
            [
                GraspEvent::Grasped { brick: 0 },
                GraspEvent::Released {
                    brick: 0,
                    tipped: false
                }
            ]
        );
        let placed = scene.bricks()[0].base_from_brick.translation.vector;
        let e = (placed - Vector3::from(s.place_m)).norm();
        assert!(e < 0.01, "placed {e} m from the scheduled spot: {placed}");
        assert_eq!(op.step_name(), None, "finished");
        assert_eq!(instants, INSTANTS);
        // It ended where the last step asked.
        let last = s.steps(&r).unwrap().last().unwrap().target;
        for (a, b) in q.to_array().iter().zip(last.to_array()) {
            assert!((a - b).abs() < s.operator.tolerance_rad);
        }
    }
}
