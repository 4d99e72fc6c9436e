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

use crate::operator::{Mode, OperatorInput};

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

/// A person at the sticks, as studies of delayed teleoperation describe them.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct HumanModel {
    /// What the operator acts on is what the display showed this long ago (s).
    pub reaction_s: f64,
    /// Each step's reaction time varies by up to this much either way (s).
    pub reaction_spread_s: f64,
    /// An error below this is not seen, so not corrected (rad, each joint).
    pub threshold_rad: f64,
    /// The stick travels at most this many full deflections a second.
    pub stick_speed_per_s: f64,
    /// How long one move lasts before the operator lets go to look (s, ±20 % per move).
    pub move_s: f64,
    /// The picture is still when no shown joint moved by the threshold within this window
    /// (s): motion below it is not seen, as sensor noise is not...
    pub glance_s: f64,
    /// ...and it has settled when it has been still this long (s).
    pub settled_s: f64,
    /// Seed of the variability, so that a run can be repeated.
    pub seed: u64,
}

impl Default for HumanModel {
    fn default() -> Self {
        Self {
            reaction_s: 0.25,
            reaction_spread_s: 0.05,
            threshold_rad: 0.004,
            stick_speed_per_s: 4.0,
            move_s: 0.8,
            glance_s: 0.2,
            settled_s: 0.3,
            seed: 1,
        }
    }
}

impl HumanModel {
    fn validate(&self) -> Result<(), String> {
        let v = [
            self.reaction_s,
            self.reaction_spread_s,
            self.threshold_rad,
            self.stick_speed_per_s,
            self.move_s,
            self.glance_s,
            self.settled_s,
        ];
        if v.iter().any(|x| !x.is_finite() || *x < 0.0) {
            return Err("operator.human: every number must be finite and not negative".into());
        }
        if self.reaction_spread_s > self.reaction_s
            || self.stick_speed_per_s <= 0.0
            || self.move_s <= 0.0
            || self.glance_s <= 0.0
        {
            return Err(
                "operator.human: reaction_spread_s must not exceed reaction_s; stick_speed_per_s, move_s and glance_s must be positive"
                    .into(),
            );
        }
        Ok(())
    }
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
        let step = |name, target, instant| Step {
            name,
            target,
            instant,
        };
        Ok(vec![
            step("approach", at(b, up, open, "approach")?, None),
            step("descend", grip, None),
            step("close", at(b, 0.0, closed, "grip")?, Some("grasp")),
            step("lift", at(b, up, closed, "lift")?, None),
            step("swing", at(p, up, closed, "swing")?, Some("swing")),
            step("lower", at(p, 0.0, closed, "place")?, None),
            step("open", at(p, 0.0, open, "place")?, Some("release")),
            step("retreat", at(p, up, open, "retreat")?, None),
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
}

/// A person's state between samples: what they have seen, what they are doing, where the
/// stick is.
#[derive(Debug)]
struct Human {
    model: HumanModel,
    rng: rand::rngs::StdRng,
    /// What the display showed, oldest first: (time, joints).
    seen: std::collections::VecDeque<(f64, MachineJoints)>,
    phase: Phase,
    /// This step's reaction time.
    reaction_s: f64,
    stick: [f64; 5],
    last_t_s: Option<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Sticks let go, watching; the picture has been still since then, if at all.
    Looking { still_since_s: Option<f64> },
    /// Moving until then.
    Moving { until_s: f64 },
}

impl Human {
    fn new(model: HumanModel) -> Self {
        use rand::SeedableRng as _;
        Self {
            rng: rand::rngs::StdRng::seed_from_u64(model.seed),
            reaction_s: model.reaction_s,
            model,
            seen: std::collections::VecDeque::new(),
            phase: Phase::Looking {
                still_since_s: None,
            },
            stick: [0.0; 5],
            last_t_s: None,
        }
    }

    /// A new step: look first, with this step's own reaction time.
    fn begin_step(&mut self) {
        use rand::Rng as _;
        let spread = self.model.reaction_spread_s;
        self.reaction_s = self.model.reaction_s + self.rng.random_range(-spread..=spread);
        self.phase = Phase::Looking {
            still_since_s: None,
        };
    }

    /// What the display showed at `t_s`: the newest sample no later.
    fn shown_at(&self, t_s: f64) -> Option<&MachineJoints> {
        self.seen
            .iter()
            .rev()
            .find(|(t, _)| *t <= t_s)
            .map(|(_, q)| q)
    }

    /// The perceived pose and whether the perceived picture is still.
    fn perceive(&mut self, t_s: f64, shown: &MachineJoints) -> Option<(MachineJoints, bool)> {
        self.seen.push_back((t_s, *shown));
        // Keep a little more than the reaction time and the speed window.
        let keep = self.model.reaction_s + self.model.reaction_spread_s + self.model.glance_s + 0.1;
        while self.seen.front().is_some_and(|(t, _)| *t < t_s - keep) {
            self.seen.pop_front();
        }
        let now = *self.shown_at(t_s - self.reaction_s)?;
        let before = *self.shown_at(t_s - self.reaction_s - self.model.glance_s)?;
        let still = now
            .to_array()
            .iter()
            .zip(before.to_array())
            .all(|(a, b)| (a - b).abs() < self.model.threshold_rad);
        Some((now, still))
    }

    /// The stick this sample: towards `want`, no faster than a hand moves it.
    fn move_stick(&mut self, t_s: f64, want: [f64; 5], full: &[f64; 5]) -> [f64; 5] {
        let dt = self.last_t_s.map_or(0.0, |l| (t_s - l).max(0.0));
        self.last_t_s = Some(t_s);
        for k in 0..5 {
            let step = self.model.stick_speed_per_s * full[k] * dt;
            self.stick[k] += (want[k] - self.stick[k]).clamp(-step, step);
        }
        self.stick
    }

    /// One sample: the stick rates, or `None` once the perceived error is below the
    /// threshold with the picture settled (the step is reached, as far as the eye can tell).
    fn act(
        &mut self,
        t_s: f64,
        shown: &MachineJoints,
        target: &MachineJoints,
        gain: f64,
        full: &[f64; 5],
    ) -> Option<[f64; 5]> {
        use rand::Rng as _;
        let Some((seen, still)) = self.perceive(t_s, shown) else {
            return Some(self.move_stick(t_s, [0.0; 5], full));
        };
        let err: [f64; 5] = core::array::from_fn(|k| target.to_array()[k] - seen.to_array()[k]);
        let visible = err.iter().any(|e| e.abs() >= self.model.threshold_rad);
        let want = match self.phase {
            Phase::Moving { until_s } if t_s < until_s && visible => {
                core::array::from_fn(|k| (gain * err[k]).clamp(-full[k], full[k]))
            }
            Phase::Moving { .. } => {
                self.phase = Phase::Looking {
                    still_since_s: None,
                };
                [0.0; 5]
            }
            Phase::Looking { still_since_s } => {
                let since = if still {
                    still_since_s.or(Some(t_s))
                } else {
                    None
                };
                self.phase = Phase::Looking {
                    still_since_s: since,
                };
                let settled = since.is_some_and(|s| t_s - s >= self.model.settled_s);
                if settled && !visible && self.stick.iter().all(|s| *s == 0.0) {
                    return None;
                }
                if settled && visible {
                    let m = self.model.move_s * self.rng.random_range(0.8..=1.2);
                    self.phase = Phase::Moving { until_s: t_s + m };
                }
                [0.0; 5]
            }
        };
        Some(self.move_stick(t_s, want, full))
    }
}

impl ScenarioOperator {
    pub fn new(scenario: &Scenario, robot: &Robot) -> Result<Self, ScenarioError> {
        Ok(Self {
            steps: scenario.steps(robot)?,
            model: scenario.operator.clone(),
            settle_s: scenario.settle_s,
            current: 0,
            step_started_s: None,
            reached_s: None,
            human: (scenario.operator.kind == OperatorKind::Human)
                .then(|| Human::new(scenario.operator.human.clone())),
        })
    }

    pub fn step_name(&self) -> Option<&'static str> {
        self.steps.get(self.current).map(|s| s.name)
    }

    /// The operator at `t_s`, looking at the displayed robot `shown` (none yet: hold still).
    pub fn act(&mut self, t_s: f64, shown: Option<&MachineJoints>) -> Act {
        let hold = OperatorInput {
            mode: Mode::Joint,
            deadman: true,
            ..OperatorInput::default()
        };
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
                &step.target,
                self.model.gain_per_s,
                &self.model.max_rate_rad_s,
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

    fn human(seed: u64) -> (ScenarioOperator, Vec<Step>) {
        let mut s = scenario();
        s.operator.kind = OperatorKind::Human;
        s.operator.human.seed = seed;
        let robot = Robot::builtin().unwrap();
        let op = ScenarioOperator::new(&s, &robot).unwrap();
        let steps = s.steps(&robot).unwrap();
        (op, steps)
    }

    fn rates(a: Act) -> [f64; 5] {
        match a {
            Act::Input(i) | Act::Instant(_, i) => i.rates,
            other => panic!("{other:?}"),
        }
    }

    /// The first step's target, off by `by` on every joint.
    fn off(steps: &[Step], by: f64) -> MachineJoints {
        MachineJoints::from_array(steps[0].target.to_array().map(|v| v - by))
    }

    #[test]
    fn a_human_reacts_late_moves_a_while_then_lets_go_to_look() {
        let (mut op, steps) = human(1);
        // A picture that never changes: as if the machine answered nothing (a long delay).
        let shown = off(&steps, 0.2);
        let mut first_move = None;
        let mut let_go = None;
        for k in 0..400 {
            let t = f64::from(k) * 0.01;
            let moving = rates(op.act(t, Some(&shown))).iter().any(|r| *r != 0.0);
            match (moving, first_move, let_go) {
                (true, None, _) => first_move = Some(t),
                (false, Some(_), None) => let_go = Some(t),
                _ => {}
            }
        }
        let (first, go) = (first_move.unwrap(), let_go.unwrap());
        // Reaction (0.2–0.3 s) and a settled picture (0.3 s) before the first move...
        assert!(first >= 0.5, "moved at {first} s");
        // ...then a move of 0.8 s ± 20 % (and the stick's way back), then hands off though
        // the error is still there.
        assert!((0.6..1.3).contains(&(go - first)), "moved {first}..{go} s");
    }

    #[test]
    fn sensor_noise_below_the_threshold_is_a_still_picture() {
        let (mut op, steps) = human(4);
        let threshold = HumanModel::default().threshold_rad;
        let base = off(&steps, 0.2);
        let moved = (0..200).any(|k| {
            let jitter = if k % 2 == 0 { 0.3 } else { -0.3 } * threshold;
            let shown = MachineJoints::from_array(base.to_array().map(|v| v + jitter));
            rates(op.act(f64::from(k) * 0.01, Some(&shown)))
                .iter()
                .any(|r| *r != 0.0)
        });
        assert!(
            moved,
            "a jittering picture was never still enough to act on"
        );
    }

    #[test]
    fn a_human_waits_while_the_picture_still_moves() {
        let (mut op, steps) = human(2);
        let mut q = off(&steps, 0.2);
        let mut moved_while_it_moved = 0;
        for k in 0..300 {
            let t = f64::from(k) * 0.01;
            // After 1 s the shown robot drifts on its own (a lagging picture catching up).
            if t > 1.0 {
                q = MachineJoints::from_array(q.to_array().map(|v| v + 0.001));
            }
            let r = rates(op.act(t, Some(&q)));
            if t > 2.0 && r.iter().any(|r| *r != 0.0) {
                moved_while_it_moved += 1;
            }
        }
        assert_eq!(
            moved_while_it_moved, 0,
            "corrected while the picture was moving"
        );
    }

    #[test]
    fn a_human_does_not_correct_what_they_cannot_see() {
        let (mut op, steps) = human(3);
        let threshold = HumanModel::default().threshold_rad;
        let shown = off(&steps, 0.5 * threshold);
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
            let (mut op, steps) = human(seed);
            let shown = off(&steps, 0.2);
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
