//! Operator input: what the sticks and buttons ask for, from a scripted (timed) command file
//! or the built-in demo operator. Every input is checked before it reaches the control loop.

use std::sync::mpsc::{SyncSender, TrySendError};

use serde::{Deserialize, Serialize};
use wire::{Clock as _, MonotonicClock};

/// How the sticks are read.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Rates of swing, boom, arm, wrist pitch and opening (rad/s), as in the paper.
    #[default]
    Joint,
    /// Fingertip velocity (x, y, z in m/s), pitch rate and opening rate (rad/s): straight lines.
    Cartesian,
}

/// One sample of the operator's controls.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OperatorInput {
    #[serde(default)]
    pub mode: Mode,
    pub rates: [f64; 5],
    /// Held to allow motion.
    pub deadman: bool,
    #[serde(default)]
    pub estop: bool,
    /// Clears a latched e-stop (only with the deadman released).
    #[serde(default)]
    pub reset: bool,
}

/// How a `sensor_msgs/Joy` message (from ROS or the Foxglove Joystick panel) maps to joint
/// rates and buttons. Indices count from 0; −1 is none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JoyMapping {
    /// Axis index for swing, boom, arm, wrist pitch and opening.
    pub axes: [i32; 5],
    /// Rate at full deflection (rad/s; negative inverts).
    pub scale: [f64; 5],
    /// Held for motion.
    pub deadman_button: i32,
    pub estop_button: i32,
    /// Clears a latched e-stop (with the deadman released).
    pub reset_button: i32,
    /// Axis travel ignored around the centre.
    pub dead_zone: f64,
    /// The stick pattern, set from `[input] pattern` (not per table); with `custom` the
    /// `axes` above say which axis does what. The presets read `sensor_msgs/Joy` as ROS's
    /// `joy` driver gives an Xbox-layout pad: sticks on axes 0, 1 (left) and 3, 4 (right),
    /// horizontal axes positive to the left, vertical ones positive forward.
    #[serde(skip)]
    pub pattern: crate::pattern::PatternSwitch,
}

impl Default for JoyMapping {
    fn default() -> Self {
        Self {
            axes: [0, 1, 4, 3, 2],
            scale: [0.3, 0.2, 0.2, 0.4, 0.5],
            deadman_button: 4,
            estop_button: 1,
            reset_button: 7,
            dead_zone: 0.0,
            pattern: crate::pattern::PatternSwitch::new(crate::pattern::StickPattern::Custom),
        }
    }
}

impl JoyMapping {
    /// Refuses indices below −1 (or a missing deadman), a dead zone outside [0, 1) and
    /// non-finite scales, naming the table (`key`).
    pub fn validate(&self, key: &str) -> Result<(), String> {
        if self.axes.iter().any(|a| *a < -1)
            || self.deadman_button < 0
            || self.estop_button < -1
            || self.reset_button < -1
        {
            return Err(format!(
                "{key}: axes and buttons are indices from 0 (-1: none; the deadman must be a button)"
            ));
        }
        if !(self.dead_zone.is_finite() && (0.0..1.0).contains(&self.dead_zone)) {
            return Err(format!(
                "{key}.dead_zone {} must be within [0, 1)",
                self.dead_zone
            ));
        }
        if self
            .scale
            .iter()
            .any(|s| !s.is_finite() || s.abs() > MAX_INPUT_RATE)
        {
            return Err(format!(
                "{key}.scale must hold finite rates within ±{MAX_INPUT_RATE}"
            ));
        }
        Ok(())
    }

    /// One Joy message as operator input (joint mode); axes and buttons the message lacks
    /// read as centred and released. A corrupt axis (NaN, far beyond ±1) gives a rate that
    /// [`OperatorInput::validate`] refuses and counts, as for every input.
    pub fn input(&self, axes: &[f64], buttons: &[i64]) -> OperatorInput {
        let axis = |k: i32| {
            usize::try_from(k)
                .ok()
                .and_then(|k| axes.get(k))
                .copied()
                .unwrap_or(0.0)
        };
        let button = |k: i32| {
            usize::try_from(k)
                .ok()
                .and_then(|k| buttons.get(k))
                .is_some_and(|b| *b != 0)
        };
        let shaped = |a: f64, scale: f64| {
            if a.abs() <= self.dead_zone {
                0.0
            } else {
                a * scale
            }
        };
        let deadman = button(self.deadman_button);
        let mut rates: [f64; 5] =
            core::array::from_fn(|k| shaped(axis(self.axes[k]), self.scale[k]));
        if let Some(layout) = self.pattern.at(deadman).layout() {
            let stick = |s: crate::pattern::StickAxis| {
                use crate::pattern::StickAxis::{LeftX, LeftY, RightX, RightY};
                match s {
                    // Positive to the left on the driver's horizontal axes.
                    LeftX => -axis(0),
                    LeftY => axis(1),
                    RightX => -axis(3),
                    RightY => axis(4),
                }
            };
            for (k, d) in layout.deflections(stick).into_iter().enumerate() {
                rates[k] = shaped(d, self.scale[k].abs());
            }
        }
        OperatorInput {
            mode: Mode::Joint,
            rates,
            deadman,
            estop: button(self.estop_button),
            reset: button(self.reset_button),
        }
    }
}

/// Largest rate an input may ask for (rad/s or m/s); beyond is refused as corrupt.
pub const MAX_INPUT_RATE: f64 = 5.0;

/// Where operator input goes: the control loop's bounded queue, each input stamped on the
/// daemon's clock. Every source (window, keyboard, gamepad, script, live app, ROS) sends
/// through one, and never waits: a full queue drops the sample, which the next replaces.
#[derive(Clone, Debug)]
pub struct InputQueue {
    tx: SyncSender<(u64, OperatorInput)>,
    clock: MonotonicClock,
}

impl InputQueue {
    pub fn new(tx: SyncSender<(u64, OperatorInput)>, clock: MonotonicClock) -> Self {
        Self { tx, clock }
    }

    pub fn clock(&self) -> MonotonicClock {
        self.clock
    }

    /// Sends stamped now.
    pub fn send(&self, input: OperatorInput) -> Result<(), Refused> {
        self.send_at(self.clock.now_us(), input)
    }

    /// Sends stamped `t_us` (when the source read it).
    pub fn send_at(&self, t_us: u64, input: OperatorInput) -> Result<(), Refused> {
        self.tx.try_send((t_us, input)).map_err(|e| match e {
            TrySendError::Full(_) => Refused::Full,
            TrySendError::Disconnected(_) => Refused::Closed,
        })
    }
}

/// Why the queue did not take an input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    /// The control loop has not taken the last ones yet.
    Full,
    /// The control loop has stopped.
    Closed,
}

impl OperatorInput {
    /// The sticks at rest, the deadman held: an operator holding still.
    pub fn hold() -> Self {
        Self {
            mode: Mode::Joint,
            deadman: true,
            ..Self::default()
        }
    }

    /// A Cartesian request from a `geometry_msgs/Twist`, as ROS and the Foxglove Teleop panel
    /// send it, in ROS's `world` frame (z up, REP 103): `linear` is the fingertip velocity
    /// (m/s), `angular.y` the pitch rate and `angular.x` the opening rate (rad/s). A zero twist
    /// is a released deadman, as teleop nodes send when their enable button is let go; any
    /// motion holds it. Values are taken as they come: a corrupt one (NaN, out of range) is
    /// refused and counted where every input is, by [`OperatorInput::validate`] in safety.
    pub fn from_twist(linear: [f64; 3], angular: [f64; 3]) -> Self {
        let base_from_world = kinematics::urdf::world_from_base().inverse();
        let v = base_from_world * nalgebra::Vector3::from(linear);
        let rates = [v.x, v.y, v.z, angular[1], angular[0]];
        Self {
            mode: Mode::Cartesian,
            rates,
            deadman: rates.iter().any(|r| *r != 0.0),
            estop: false,
            reset: false,
        }
    }

    /// Refuses NaN, infinite and out-of-range rates.
    pub fn validate(&self) -> Result<(), String> {
        for (k, r) in self.rates.iter().enumerate() {
            if !r.is_finite() || r.abs() > MAX_INPUT_RATE {
                return Err(format!(
                    "rate {k} = {r} is not a finite number within ±{MAX_INPUT_RATE}"
                ));
            }
        }
        Ok(())
    }
}

/// How long a scripted operator lets go of the deadman when the display asks for a re-press.
pub const REARM_RELEASE_US: u64 = 150_000;

/// What a scripted operator (demo, script, scenario) does when the display says "release the
/// deadman and press it again": lets go of it for a moment. Human inputs (a gamepad, the
/// Foxglove panels) never pass through it: their operator re-presses.
#[derive(Clone, Copy, Debug, Default)]
pub struct Rearm {
    releasing_until_us: Option<u64>,
}

impl Rearm {
    /// At `now_us`, whether the display asks for a re-press: a release begins if none is under
    /// way (or the last one ended a release ago without the display letting go of it).
    pub fn note(&mut self, now_us: u64, asked: bool) {
        if asked
            && self
                .releasing_until_us
                .is_none_or(|u| now_us >= u + REARM_RELEASE_US)
        {
            self.releasing_until_us = Some(now_us + REARM_RELEASE_US);
        }
    }

    /// The input the operator gives at `now_us`: deadman released and sticks at rest while a
    /// release lasts, else as meant.
    pub fn filter(&self, now_us: u64, input: OperatorInput) -> OperatorInput {
        if self.releasing_until_us.is_some_and(|u| now_us < u) {
            OperatorInput {
                deadman: false,
                rates: [0.0; 5],
                ..input
            }
        } else {
            input
        }
    }
}

/// A timed command file: inputs held from each step's time until the next.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Script {
    #[serde(rename = "step")]
    pub steps: Vec<ScriptStep>,
}

#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptStep {
    pub at_s: f64,
    #[serde(flatten)]
    pub input: OperatorInput,
}

impl Script {
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let s: Script =
            toml::from_str(text).map_err(|e| kinematics::description::toml_error_line(text, &e))?;
        let mut last = f64::NEG_INFINITY;
        for (k, step) in s.steps.iter().enumerate() {
            if !step.at_s.is_finite() || step.at_s < last {
                return Err(format!(
                    "step {k}: at_s {} must be finite and not decrease",
                    step.at_s
                ));
            }
            last = step.at_s;
            step.input
                .validate()
                .map_err(|e| format!("step {k}: {e}"))?;
        }
        Ok(s)
    }

    /// The input in force at `t_s` (none before the first step).
    pub fn at(&self, t_s: f64) -> Option<OperatorInput> {
        self.steps
            .iter()
            .take_while(|s| s.at_s <= t_s)
            .last()
            .map(|s| s.input)
    }

    pub fn duration_s(&self) -> f64 {
        self.steps.last().map_or(0.0, |s| s.at_s)
    }
}

/// The scripted operator: smooth, overlapping motions of every joint (rad/s).
pub fn scripted_rates(t: f64) -> [f64; 5] {
    let w = |period: f64, phase: f64| (core::f64::consts::TAU * t / period + phase).sin();
    [
        0.35 * w(9.0, 0.0),
        0.12 * w(7.0, 1.0),
        0.18 * w(5.5, 2.0),
        0.25 * w(4.0, 0.5),
        0.4 * w(3.0, 0.0),
    ]
}

/// The demo operator used when no joystick is present: smooth motions of every joint with
/// the deadman held.
pub fn demo(t_s: f64) -> OperatorInput {
    OperatorInput {
        mode: Mode::Joint,
        rates: scripted_rates(t_s),
        deadman: true,
        estop: false,
        reset: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn asked_to_re_press_a_scripted_operator_lets_go_for_a_moment_then_presses_again() {
        let moving = OperatorInput {
            deadman: true,
            rates: [0.1; 5],
            ..OperatorInput::default()
        };
        let mut r = Rearm::default();
        r.note(0, false);
        assert_eq!(
            r.filter(0, moving),
            moving,
            "nothing asked, nothing changed"
        );
        r.note(1_000, true);
        let released = r.filter(1_000, moving);
        assert!(!released.deadman && released.rates.iter().all(|r| *r == 0.0));
        // Still asked within the release: it does not start over.
        r.note(100_000, true);
        assert!(!r.filter(100_000, moving).deadman);
        // Pressed again once the release is over, though the display still asks...
        let after = 1_000 + REARM_RELEASE_US;
        r.note(after, true);
        assert_eq!(r.filter(after, moving), moving);
        // ...and released again a release later, if it asks still.
        r.note(after + REARM_RELEASE_US, true);
        assert!(!r.filter(after + REARM_RELEASE_US, moving).deadman);
    }

    #[test]
    fn scripts_parse_hold_and_refuse_bad_steps() {
        let s = Script::from_toml(
            "[[step]]\nat_s = 0.0\nrates = [0.1, 0, 0, 0, 0]\ndeadman = true\n\
             [[step]]\nat_s = 2.0\nrates = [0, 0, 0, 0, 0]\ndeadman = false\n",
        )
        .unwrap();
        assert_eq!(s.at(-1.0), None);
        assert!((s.at(1.0).unwrap().rates[0] - 0.1).abs() < 1e-12);
        assert!(!s.at(5.0).unwrap().deadman);
        assert!(
            Script::from_toml("[[step]]\nat_s = 0.0\nrates = [nan, 0, 0, 0, 0]\ndeadman = true\n")
                .is_err()
        );
        assert!(Script::from_toml("[[step]]\nat_s = 1.0\nrates = [0, 0, 0, 0, 0]\ndeadman = true\n[[step]]\nat_s = 0.5\nrates = [0, 0, 0, 0, 0]\ndeadman = true\n").is_err());
        assert!(
            Script::from_toml("[[step]]\nat_s = 0.0\nrates = [9, 0, 0, 0, 0]\ndeadman = true\n")
                .is_err()
        );
    }

    #[test]
    fn joy_presets_read_ros_joy_axes_as_the_patterns_say() {
        use crate::pattern::{PatternSwitch, StickPattern};
        let map = JoyMapping {
            pattern: PatternSwitch::new(StickPattern::Iso),
            ..JoyMapping::default()
        };
        let deadman = [0, 0, 0, 0, 1];
        // ROS's joy: axis 0 is the left stick, +1 to the left: swing left (+).
        let i = map.input(&[1.0, 0.0, 0.0, 0.0, 0.0], &deadman);
        assert!(
            i.rates[0] > 0.0 && i.rates[1..4] == [0.0; 3],
            "{:?}",
            i.rates
        );
        // Axis 4, the right stick forward: ISO's boom down.
        let i = map.input(&[0.0, 0.0, 0.0, 0.0, 1.0], &deadman);
        assert!(i.rates[1] < 0.0 && i.rates[2] == 0.0, "{:?}", i.rates);
        // Asked for SAE while held: still ISO; released, the right stick forward is arm out.
        map.pattern.request(StickPattern::Sae);
        assert!(map.input(&[0.0, 0.0, 0.0, 0.0, 1.0], &deadman).rates[1] < 0.0);
        let i = map.input(&[0.0, 0.0, 0.0, 0.0, 1.0], &[0, 0, 0, 0, 0]);
        assert!(i.rates[2] > 0.0 && i.rates[1] == 0.0, "{:?}", i.rates);
        // Custom keeps the table's axes: axis 4 is the arm there.
        let custom = JoyMapping::default();
        assert!(custom.input(&[0.0, 0.0, 0.0, 0.0, 1.0], &deadman).rates[2] > 0.0);
    }
}
