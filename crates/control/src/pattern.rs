//! The stick patterns excavator operators are trained on, and which one is in force.
//!
//! ISO 10968 (SAE J1177 calls it the same, "ISO controls"): the left stick swings (left/right)
//! and moves the arm — the dipper stick — out and in (forward/back); the right stick moves the
//! boom down and up (forward/back) and curls and dumps the bucket (left/right). The SAE
//! ("backhoe") pattern swaps boom and arm between the hands. `custom` is the configurable
//! mapping of each input. On vcr's machine the bucket's curl is the gripper's wrist pitch; the
//! gripper itself is on the triggers (or the mapping's buttons), as each input documents.
//!
//! A stick axis is positive pushed right or forward (away from the operator). A pattern change
//! takes effect only while the deadman is released ([`PatternSwitch`]): a person used to one
//! pattern is dangerous on the other mid-motion.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use serde::{Deserialize, Serialize};

/// The pattern the sticks follow.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum StickPattern {
    /// ISO 10968: left stick swing and arm, right stick boom and bucket (wrist).
    #[default]
    Iso,
    /// SAE backhoe: left stick swing and boom, right stick arm and bucket (wrist).
    Sae,
    /// Each input's own mapping (`[input.gamepad]`, `[live.joy]`, `[ros2.joy]`).
    Custom,
}

impl StickPattern {
    pub const ALL: [Self; 3] = [Self::Iso, Self::Sae, Self::Custom];

    pub fn name(self) -> &'static str {
        match self {
            Self::Iso => "iso",
            Self::Sae => "sae",
            Self::Custom => "custom",
        }
    }

    /// What each stick axis does, where the pattern fixes it (not for `custom`).
    pub fn layout(self) -> Option<Layout> {
        use StickAxis::{LeftX, LeftY, RightX, RightY};
        use StickSense::{Negative, Positive};
        // Joint directions on vcr's machine (checked against the kinematics by the tests):
        // swing +: to the operator's left; boom +: up; arm +: out (away from the cab);
        // wrist +: dump (away from the cab), so curl is −.
        match self {
            // Left: right = swing right (−), forward = arm out (+).
            // Right: forward = boom down (−), right = dump (+).
            Self::Iso => Some(Layout {
                swing: (LeftX, Negative),
                boom: (RightY, Negative),
                arm: (LeftY, Positive),
                wrist: (RightX, Positive),
            }),
            Self::Sae => Some(Layout {
                swing: (LeftX, Negative),
                boom: (LeftY, Negative),
                arm: (RightY, Positive),
                wrist: (RightX, Positive),
            }),
            Self::Custom => None,
        }
    }
}

impl std::str::FromStr for StickPattern {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("`{s}` is not a stick pattern (iso, sae or custom)"))
    }
}

/// One axis of one stick: X positive pushed right, Y positive pushed forward.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StickAxis {
    LeftX,
    LeftY,
    RightX,
    RightY,
}

/// Whether the stick's positive direction drives the joint's positive direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StickSense {
    Positive,
    Negative,
}

impl StickSense {
    pub fn sign(self) -> f64 {
        match self {
            Self::Positive => 1.0,
            Self::Negative => -1.0,
        }
    }
}

/// The stick axis (and its sense) of each of the four stick functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub swing: (StickAxis, StickSense),
    pub boom: (StickAxis, StickSense),
    pub arm: (StickAxis, StickSense),
    pub wrist: (StickAxis, StickSense),
}

impl Layout {
    /// Swing, boom, arm and wrist, in the order of the operator input's rates.
    pub fn functions(&self) -> [(StickAxis, StickSense); 4] {
        [self.swing, self.boom, self.arm, self.wrist]
    }

    /// The four joints' stick deflections (−1..1) from the sticks' axes, read by `axis`.
    pub fn deflections(&self, axis: impl Fn(StickAxis) -> f64) -> [f64; 4] {
        self.functions().map(|(a, d)| d.sign() * axis(a))
    }

    /// What each stick axis does, in words, for the display's diagram: left X, left Y,
    /// right X, right Y.
    pub fn words(&self) -> [&'static str; 4] {
        let mut out = [""; 4];
        for (k, (axis, _)) in self.functions().into_iter().enumerate() {
            let slot = match axis {
                StickAxis::LeftX => 0,
                StickAxis::LeftY => 1,
                StickAxis::RightX => 2,
                StickAxis::RightY => 3,
            };
            out[slot] = ["swing", "boom", "arm", "bucket"][k];
        }
        out
    }
}

/// The pattern in force and one asked for, shared by whoever reads the sticks and whoever
/// asks for a change (the window): a request takes effect at the first reading with the
/// deadman released. Clones share one switch.
#[derive(Clone, Debug, Default)]
pub struct PatternSwitch(Arc<[AtomicU8; 2]>);

const ACTIVE: usize = 0;
const REQUESTED: usize = 1;

fn code(p: StickPattern) -> u8 {
    p as u8
}

fn pattern(code: u8) -> StickPattern {
    StickPattern::ALL
        .into_iter()
        .find(|p| *p as u8 == code)
        .unwrap_or_default()
}

impl PatternSwitch {
    pub fn new(p: StickPattern) -> Self {
        Self(Arc::new([AtomicU8::new(code(p)), AtomicU8::new(code(p))]))
    }

    pub fn request(&self, p: StickPattern) {
        self.0[REQUESTED].store(code(p), Ordering::Relaxed);
    }

    /// The pattern for a reading whose deadman is `held`.
    pub fn at(&self, held: bool) -> StickPattern {
        if !held {
            let requested = self.0[REQUESTED].load(Ordering::Relaxed);
            self.0[ACTIVE].store(requested, Ordering::Relaxed);
        }
        self.active()
    }

    pub fn active(&self) -> StickPattern {
        pattern(self.0[ACTIVE].load(Ordering::Relaxed))
    }

    pub fn requested(&self) -> StickPattern {
        pattern(self.0[REQUESTED].load(Ordering::Relaxed))
    }

    /// Whether a change waits for the deadman's release.
    pub fn pending(&self) -> bool {
        self.active() != self.requested()
    }
}

/// Two switches are alike when they say the same (a configuration compares by value).
impl PartialEq for PatternSwitch {
    fn eq(&self, other: &Self) -> bool {
        self.active() == other.active() && self.requested() == other.requested()
    }
}

#[cfg(test)]
// Exact unit deflections are what these tests check.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;
    use kinematics::{MachineJoints, Robot};

    /// ISO 10968 / SAE J1177 as the standards' text gives them: (pattern, axis, pushed
    /// towards, function, its direction).
    const TABLE: [(StickPattern, StickAxis, &str, &str, &str); 16] = [
        (StickPattern::Iso, StickAxis::LeftX, "left", "swing", "left"),
        (
            StickPattern::Iso,
            StickAxis::LeftX,
            "right",
            "swing",
            "right",
        ),
        (StickPattern::Iso, StickAxis::LeftY, "forward", "arm", "out"),
        (StickPattern::Iso, StickAxis::LeftY, "back", "arm", "in"),
        (
            StickPattern::Iso,
            StickAxis::RightY,
            "forward",
            "boom",
            "down",
        ),
        (StickPattern::Iso, StickAxis::RightY, "back", "boom", "up"),
        (
            StickPattern::Iso,
            StickAxis::RightX,
            "left",
            "bucket",
            "curl",
        ),
        (
            StickPattern::Iso,
            StickAxis::RightX,
            "right",
            "bucket",
            "dump",
        ),
        (StickPattern::Sae, StickAxis::LeftX, "left", "swing", "left"),
        (
            StickPattern::Sae,
            StickAxis::LeftX,
            "right",
            "swing",
            "right",
        ),
        (
            StickPattern::Sae,
            StickAxis::LeftY,
            "forward",
            "boom",
            "down",
        ),
        (StickPattern::Sae, StickAxis::LeftY, "back", "boom", "up"),
        (
            StickPattern::Sae,
            StickAxis::RightY,
            "forward",
            "arm",
            "out",
        ),
        (StickPattern::Sae, StickAxis::RightY, "back", "arm", "in"),
        (
            StickPattern::Sae,
            StickAxis::RightX,
            "left",
            "bucket",
            "curl",
        ),
        (
            StickPattern::Sae,
            StickAxis::RightX,
            "right",
            "bucket",
            "dump",
        ),
    ];

    /// Where a small motion of the joints `dq` takes the machine, in the words of the table,
    /// from the forward kinematics, at zero swing in the operator's frame (facing the boom: +X
    /// ahead, Y up, so −Z is left). Boom, arm and bucket turn in the vertical plane: seen from
    /// the operator's right (+Z), the machine facing right, raising the boom, swinging the arm
    /// out (its end away from the cab) and dumping the bucket all turn the tool
    /// counter-clockwise, about +Z; curling it and pulling the arm in turn it clockwise.
    fn seen(robot: &Robot, dq: [f64; 4]) -> (&'static str, &'static str) {
        let at = |s: f64| {
            let mut q = MachineJoints::default();
            q.swing_rad += s * dq[0];
            q.boom_rad += s * dq[1];
            q.arm_rad += s * dq[2];
            q.wrist_pitch_rad += s * dq[3];
            robot.base_from_upper_tip(&q)
        };
        let (a, b) = (at(0.0), at(0.01));
        let d = b.translation.vector - a.translation.vector;
        // The tool's turn about +Z: the change of its x axis's angle in the X–Y plane.
        let angle = |t: &kinematics::Pose| {
            let x = t.rotation * nalgebra::Vector3::x();
            x.y.atan2(x.x)
        };
        let ccw = angle(&b) > angle(&a);
        if dq[0] != 0.0 {
            return ("swing", if d.z < 0.0 { "left" } else { "right" });
        }
        if dq[1] != 0.0 {
            assert_eq!(
                d.y > 0.0,
                ccw,
                "the boom raises the tip as it turns the tool"
            );
            return ("boom", if d.y > 0.0 { "up" } else { "down" });
        }
        if dq[2] != 0.0 {
            return ("arm", if ccw { "out" } else { "in" });
        }
        ("bucket", if ccw { "dump" } else { "curl" })
    }

    #[test]
    fn each_axis_of_each_preset_does_what_the_standard_says() {
        let robot = Robot::builtin().unwrap();
        for (pattern, axis, towards, function, direction) in TABLE {
            let layout = pattern.layout().unwrap();
            let push = match towards {
                "right" | "forward" => 1.0,
                _ => -1.0,
            };
            let dq = layout.deflections(|a| if a == axis { push } else { 0.0 });
            assert_eq!(
                dq.iter().filter(|v| **v != 0.0).count(),
                1,
                "{pattern:?} {axis:?} moves one joint"
            );
            assert_eq!(
                seen(&robot, dq),
                (function, direction),
                "{pattern:?}: {axis:?} pushed {towards}"
            );
        }
    }

    #[test]
    fn a_pattern_change_waits_for_the_deadman_release() {
        let s = PatternSwitch::new(StickPattern::Iso);
        let window = s.clone();
        window.request(StickPattern::Sae);
        assert_eq!(s.at(true), StickPattern::Iso, "held: still the old pattern");
        assert!(s.pending());
        assert_eq!(s.at(true), StickPattern::Iso);
        assert_eq!(s.at(false), StickPattern::Sae);
        assert_eq!(s.at(true), StickPattern::Sae);
        assert!(!s.pending());
    }

    #[test]
    fn the_diagram_names_what_each_axis_does_and_patterns_parse() {
        assert_eq!(
            StickPattern::Iso.layout().unwrap().words(),
            ["swing", "arm", "bucket", "boom"]
        );
        assert_eq!(
            StickPattern::Sae.layout().unwrap().words(),
            ["swing", "boom", "bucket", "arm"]
        );
        assert_eq!("sae".parse::<StickPattern>(), Ok(StickPattern::Sae));
        assert!("backhoe".parse::<StickPattern>().is_err());
    }
}
