//! The robot's frames and its rigid parts: the one table of the parts' names (URDF link, mesh)
//! and of the frame each one moves with, so that the renderer, the collision scene, the URDF
//! and the recorded transforms cannot disagree about which frame carries which part.

use serde::Serialize;

use crate::Pose;

/// A rigid part of the robot that has a mesh and a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Part {
    Base,
    Swing,
    Boom,
    Arm,
    FixedPlate,
    UpperGripper,
    LowerGripper,
    GripperRods,
    Knighthead,
}

impl Part {
    /// Every part, in the order of the paper's list (the meshes' order).
    pub const ALL: [Part; 9] = [
        Part::Base,
        Part::Swing,
        Part::Boom,
        Part::Arm,
        Part::FixedPlate,
        Part::UpperGripper,
        Part::LowerGripper,
        Part::GripperRods,
        Part::Knighthead,
    ];

    /// The parts that always have a frame: [`Part::ALL`] but the wrist linkage's moving links,
    /// which come last.
    pub const RIGID_CHAIN: [Part; 7] = {
        let mut out = [Part::Base; 7];
        let mut k = 0;
        while k < out.len() {
            out[k] = Self::ALL[k];
            k += 1;
        }
        out
    };

    /// The mesh's name (and its file's stem under `assets/meshes`).
    pub const fn mesh_name(self) -> &'static str {
        match self {
            Part::Base => "base",
            Part::Swing => "swing",
            Part::Boom => "boom",
            Part::Arm => "arm",
            Part::FixedPlate => "fixed_plate",
            Part::UpperGripper => "upper_gripper",
            Part::LowerGripper => "lower_gripper",
            Part::GripperRods => "gripper_rods",
            Part::Knighthead => "knighthead",
        }
    }

    /// The URDF link (and TF frame) the part is: REP 105's `base_link` for the base.
    pub const fn link_name(self) -> &'static str {
        match self {
            Part::Base => "base_link",
            other => other.mesh_name(),
        }
    }

    /// The part's frame in the base frame; `None` for the wrist linkage's moving links when
    /// the linkage cannot close at this pitch.
    pub fn base_from(self, f: &RobotFrames) -> Option<Pose> {
        match self {
            Part::Base => Some(Pose::identity()),
            Part::Swing => Some(f.chain[0]),
            Part::Boom => Some(f.chain[1]),
            Part::Arm => Some(f.chain[2]),
            Part::FixedPlate => Some(f.base_from_fixed_plate),
            Part::UpperGripper => Some(f.chain[3]),
            Part::LowerGripper => Some(f.base_from_lower_gripper),
            Part::GripperRods => f.base_from_gripper_rods,
            Part::Knighthead => f.base_from_knighthead,
        }
    }

    /// The frame of a part that always has one ([`Part::RIGID_CHAIN`]); the base's for the
    /// wrist linkage's links when they cannot close.
    pub fn base_from_rigid(self, f: &RobotFrames) -> Pose {
        self.base_from(f).unwrap_or_else(Pose::identity)
    }
}

/// Every link frame of the robot in the base frame.
#[derive(Clone, Copy, Debug)]
pub struct RobotFrames {
    /// 0T1..0T5: swing, boom, arm, upper gripper, upper fingertip.
    pub chain: [Pose; 5],
    pub base_from_fixed_plate: Pose,
    pub base_from_lower_gripper: Pose,
    pub base_from_lower_tip: Pose,
    /// The wrist linkage's moving links, when it can close at this pitch.
    pub base_from_knighthead: Option<Pose>,
    pub base_from_gripper_rods: Option<Pose>,
}

impl RobotFrames {
    /// (name, frame) pairs, base first: every part that has a frame ([`Part`]'s table), then
    /// the fingertips; the names are the URDF's link names.
    pub fn named(&self) -> Vec<(&'static str, Pose)> {
        let mut out: Vec<(&'static str, Pose)> = Part::ALL
            .iter()
            .filter_map(|p| Some((p.link_name(), p.base_from(self)?)))
            .collect();
        out.push(("upper_tip", self.chain[4]));
        out.push(("lower_tip", self.base_from_lower_tip));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_is_a_urdf_link_and_every_rigid_part_has_a_frame() {
        let robot = crate::Robot::builtin().unwrap();
        let urdf = crate::urdf::robot_urdf(&robot);
        for p in Part::ALL {
            assert!(
                urdf.links.iter().any(|l| l.name == p.link_name()),
                "{p:?} is no URDF link"
            );
        }
        let f = robot.frames_at(&crate::MachineJoints::default());
        for p in Part::RIGID_CHAIN {
            assert!(p.base_from(&f).is_some(), "{p:?} has no frame");
        }
        let names: Vec<&str> = f.named().iter().map(|(n, _)| *n).collect();
        assert_eq!(names[0], "base_link");
        assert!(names.contains(&"upper_tip") && names.contains(&"lower_tip"));
    }
}
