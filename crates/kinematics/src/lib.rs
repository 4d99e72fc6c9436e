//! Kinematics of the virtual construction robot: the paper's D-H chain and everything derived
//! from it. No IO: descriptions come in as text, results go out as values.
//!
//! # The chain
//!
//! 0T5 = A1·A2·A3·A4·A5 (eqs. 1–6 of the paper) in its Y-up base frame; [`chain`] holds the
//! matrices exactly as printed and [`closed_form`] the fast path, property-tested against them.
//!
//! # What each θ_i is
//!
//! * θ1 — swing, about the base's vertical Y axis.
//! * θ2 — boom, about the boom-foot pin. With `a3 = (−L_boom, 0, 0)` it is the boom's elevation
//!   above horizontal.
//! * θ3 — arm, about the boom-tip pin, relative to the boom: with `a4 = (0, −L_arm, 0)` the arm
//!   points at θ2 + θ3 above horizontal (0 = in line with the boom, negative = folded down).
//! * θ4 — the upper gripper about its hinge at the wrist pin: wrist pitch ψ (the fixed plate
//!   relative to the arm, set by the wrist cylinder through knighthead and gripper rods) plus the
//!   upper finger's share of the opening, θ4 = ψ + ω/(1+g). The gears turn the lower finger g
//!   times as far the other way, so ω is the angle between the fingers; for g = 1 this is the
//!   reading "pitch plus half the opening".
//! * θ5 — the fingertip frame's attitude relative to the finger. It has no actuator; it is a
//!   constant of the tool (`chain.tip_attitude_rad`, 0 here: frame 5 parallel to frame 4).
//!
//! Every joint below the swing turns about the same axis (z1), so in the swing plane all
//! angles add: θ2+θ3+ψ is the gripper's pitch above horizontal, independent of the offsets.
//!
//! # Errata in the printed closed forms (eqs. 7–18)
//!
//! Found by `closed_form::printed`'s tests, which evaluate the equations as printed against the
//! matrix product for random angles and offsets:
//!
//! 1. Eq. (8), p_y: the printed trailing terms "+ Y4 + Y5" must read "+ Y2 + Y1".
//! 2. Eq. (9), p_z: inside the Y5 bracket, "− S1S2(C3S4 + S3C4)" must read
//!    "+ S1S2(C3S4 + S3C4)", i.e. −Y5[S1C2(S3S4 − C3C4) + S1S2(C3S4 + S3C4)].
//! 3. Eq. (16), a_x: "S1" must read "−S1" (the approach vector is −(0R1's third column)).
//!
//! Eq. (3) also lacks its last row (0 0 0 1). Eqs. (7), (10)–(15), (17) and (18) are right.
//!
//! # The lower gripper
//!
//! The lower finger's hinge sits on the fixed plate at the gears' centre distance from the upper
//! hinge (plate x axis). Its frame is the plate frame moved to that hinge, turned by π about the
//! plate's y axis (the mirror through the gripper's plane of symmetry made a proper rotation)
//! and by −g·α about its z axis, α = ω/(1+g) being the upper finger's angle from the plate. The
//! lower fingertip frame is that frame times A5, so for g = 1 it is the mirror image of 0T5.

pub mod chain;
pub mod closed_form;
pub mod cylinder;
pub mod description;
pub mod frames;
pub mod ik;
pub mod inclination;
pub mod jacobian;
pub mod robot;
pub mod trig;
pub mod urdf;

/// A rigid transform backed by a rotation matrix, as the closed form produces it.
pub type Pose = nalgebra::IsometryMatrix3<f64>;

pub use chain::{JOINT_COUNT, JointAngles, Offsets};
pub use description::{
    BusDescription, DescriptionError, DetailedPlantDescription, JointSensors, NodeIdentity,
    RobotDescription,
};
pub use frames::{Part, RobotFrames};
pub use robot::{ActuatorPositions, CHAIN_JOINT_NAMES, MachineJoints, Robot};
