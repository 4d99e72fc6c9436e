//! The robot: a validated description with its derived cylinder and gripper models.
//!
//! Two joint spaces meet here. The *chain* angles θ1..θ5 are the paper's. The *machine* joints
//! are what the hydraulics move: swing (θ1), boom (θ2), arm (θ3), wrist pitch ψ and opening ω,
//! with θ4 = ψ + ω/(1+g) (g the gear ratio) and θ5 the tool constant `chain.tip_attitude_rad`.

use nalgebra::{Matrix4, Point3, Rotation3, Translation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::Pose;
use crate::chain::{self, JointAngles, Offsets};
use crate::closed_form;
use crate::cylinder::{CylinderBody, CylinderError, PinTriangle, WristFourBar};
use crate::description::{DescriptionError, JointRange, RobotDescription};
use crate::frames::{Part, RobotFrames};

/// The built-in description: the lab-scale machine of `assets/robot.toml`.
pub const BUILTIN_DESCRIPTION: &str = include_str!("../../../assets/robot.toml");

/// Names of the five chain joints, as in the URDF and the `fk` output.
pub const CHAIN_JOINT_NAMES: [&str; 5] = [
    "swing_joint",
    "boom_joint",
    "arm_joint",
    "upper_gripper_joint",
    "upper_tip_joint",
];

/// Names of the four cylinders, in the order used everywhere.
pub const CYLINDER_NAMES: [&str; 4] = ["boom", "arm", "wrist", "gripper"];

/// The part each cylinder's barrel (cap-end) pin is on, in [`CYLINDER_NAMES`] order.
pub const CYLINDER_BARREL_ON: [Part; 4] = [Part::Swing, Part::Boom, Part::Arm, Part::FixedPlate];

/// The actuated degrees of freedom (also used for their rates, in rad/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MachineJoints {
    pub swing_rad: f64,
    pub boom_rad: f64,
    pub arm_rad: f64,
    pub wrist_pitch_rad: f64,
    pub opening_rad: f64,
}

impl MachineJoints {
    pub const NAMES: [&'static str; 5] = ["swing", "boom", "arm", "wrist", "opening"];

    pub fn to_array(self) -> [f64; 5] {
        [
            self.swing_rad,
            self.boom_rad,
            self.arm_rad,
            self.wrist_pitch_rad,
            self.opening_rad,
        ]
    }

    pub fn from_array(a: [f64; 5]) -> Self {
        Self {
            swing_rad: a[0],
            boom_rad: a[1],
            arm_rad: a[2],
            wrist_pitch_rad: a[3],
            opening_rad: a[4],
        }
    }
}

/// Swing angle and the four cylinders' strokes (boom, arm, wrist, gripper).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ActuatorPositions {
    pub swing_rad: f64,
    pub strokes_m: [f64; 4],
}

/// A closed interval of one machine joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range {
    pub lower: f64,
    pub upper: f64,
}

impl Range {
    pub fn contains(&self, v: f64) -> bool {
        (self.lower..=self.upper).contains(&v)
    }

    fn from_pair(a: f64, b: f64) -> Self {
        Self {
            lower: a.min(b),
            upper: a.max(b),
        }
    }
}

impl From<&JointRange> for Range {
    fn from(r: &JointRange) -> Self {
        Self {
            lower: r.lower_rad,
            upper: r.upper_rad,
        }
    }
}

/// One cylinder at a pose: its pins in the base frame and its length.
#[derive(Clone, Copy, Debug)]
pub struct CylinderPins {
    pub name: &'static str,
    pub barrel_pin_base_m: Point3<f64>,
    /// `None` only for the wrist cylinder when its linkage cannot close.
    pub rod_pin_base_m: Option<Point3<f64>>,
    pub length_m: Option<f64>,
    pub stroke_m: Option<f64>,
    pub within_limits: bool,
}

/// The robot model: chain offsets, cylinders, gripper gears and limits, all checked.
#[derive(Clone, Debug)]
pub struct Robot {
    description: RobotDescription,
    offsets_m: Offsets,
    bodies: [CylinderBody; 4],
    boom: PinTriangle,
    arm: PinTriangle,
    wrist: WristFourBar,
    gripper: PinTriangle,
    /// Configured working ranges (description `joints`).
    limits: [Range; 5],
    /// What the cylinder strokes allow (swing: its configured range).
    stroke_limits: [Range; 5],
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn planar_pose(origin: Vector2<f64>, toward: Vector2<f64>) -> Pose {
    let d = toward - origin;
    Pose::from_parts(
        Translation3::new(origin.x, origin.y, 0.0),
        Rotation3::from_axis_angle(&Vector3::z_axis(), d.y.atan2(d.x)),
    )
}

fn rot_z_neg(theta_rad: f64) -> Pose {
    Pose::from_parts(
        Translation3::identity(),
        Rotation3::from_axis_angle(&Vector3::z_axis(), -theta_rad),
    )
}

/// Each stated joint range (but the swing's) lies within what its cylinder's stroke allows.
fn within_strokes(limits: &[Range; 5], stroke_limits: &[Range; 5]) -> Result<(), DescriptionError> {
    for (k, name) in MachineJoints::NAMES.iter().enumerate().skip(1) {
        let (stated, allowed) = (limits[k], stroke_limits[k]);
        let slack = 1e-9;
        for (bound, value) in [("lower_rad", stated.lower), ("upper_rad", stated.upper)] {
            if value < allowed.lower - slack || value > allowed.upper + slack {
                return Err(DescriptionError::invalid(
                    format!("joints.{name}.{bound}"),
                    format!(
                        "{value:.6} rad is outside what the cylinder stroke allows [{:.6}, {:.6}] rad",
                        allowed.lower, allowed.upper
                    ),
                ));
            }
        }
    }
    Ok(())
}

impl Robot {
    /// The built-in lab machine.
    pub fn builtin() -> Result<Self, DescriptionError> {
        Self::from_toml_str(BUILTIN_DESCRIPTION)
    }

    pub fn from_toml_str(text: &str) -> Result<Self, DescriptionError> {
        Self::from_description(RobotDescription::from_toml_str(text)?)
    }

    /// Builds the derived models and checks the geometry: each cylinder spans its joint's range
    /// within its stroke, no linkage passes a dead point, the wrist loop closes everywhere.
    pub fn from_description(description: RobotDescription) -> Result<Self, DescriptionError> {
        description.validate()?;
        let d = &description;
        let offsets_m = [
            v3(d.chain.a1_m),
            v3(d.chain.a2_m),
            v3(d.chain.a3_m),
            v3(d.chain.a4_m),
            v3(d.chain.a5_m),
        ];
        let c = &d.cylinders;
        let bodies = [
            CylinderBody::new("boom", &c.boom),
            CylinderBody::new("arm", &c.arm),
            CylinderBody::new("wrist", &c.wrist),
            CylinderBody::new("gripper", &c.gripper),
        ];
        let g = d.gripper.gear_ratio;
        let j = &d.joints;
        let limits = [
            Range::from(&j.swing),
            Range::from(&j.boom),
            Range::from(&j.arm),
            Range::from(&j.wrist),
            Range::from(&j.opening),
        ];
        // The gripper cylinder turns the upper finger by α = ω/(1+g) relative to the plate.
        let alpha = |r: Range| Range {
            lower: r.lower / (1.0 + g),
            upper: r.upper / (1.0 + g),
        };

        let (p2, p3) = (offsets_m[1], offsets_m[2]);
        let boom = triangle(
            "boom",
            |t| chain::a2(t, &p2),
            &c.boom.barrel_pin_m,
            c.boom.rod_pin_m,
            limits[1],
            &bodies[0],
        )?;
        let arm = triangle(
            "arm",
            |t| chain::a3(t, &p3),
            &c.arm.barrel_pin_m,
            c.arm.rod_pin_m,
            limits[2],
            &bodies[1],
        )?;
        let zero = Vector3::zeros();
        let gripper = triangle(
            "gripper",
            |t| chain::a4(t, &zero),
            &c.gripper.barrel_pin_m,
            c.gripper.rod_pin_m,
            alpha(limits[4]),
            &bodies[3],
        )?;
        let ((boom_tri, boom_range), (arm_tri, arm_range)) = (boom, arm);
        let (gripper_tri, alpha_range) = gripper;

        let l = &d.linkage;
        let four_bar = WristFourBar::new(
            Vector2::new(offsets_m[3].x, offsets_m[3].y),
            Vector2::from(l.knighthead_pivot_arm_m),
            l.knighthead_length_m,
            l.rod_length_m,
            Vector2::from(l.rod_pin_plate_m),
            Vector2::from(c.wrist.barrel_pin_m),
            f64::from(l.knuckle_side),
        );
        let wrist = four_bar
            .with_range(limits[3].lower, limits[3].upper)
            .map_err(|why| DescriptionError::invalid("linkage", why))?;
        let wrist_range = wrist_stroke_range(&wrist, &bodies[2])?;

        let stroke_limits = [
            limits[0],
            boom_range,
            arm_range,
            wrist_range,
            Range {
                lower: alpha_range.lower * (1.0 + g),
                upper: alpha_range.upper * (1.0 + g),
            },
        ];
        within_strokes(&limits, &stroke_limits)?;

        Ok(Self {
            description,
            offsets_m,
            bodies,
            boom: boom_tri,
            arm: arm_tri,
            wrist,
            gripper: gripper_tri,
            limits,
            stroke_limits,
        })
    }

    pub fn description(&self) -> &RobotDescription {
        &self.description
    }

    pub fn name(&self) -> &str {
        &self.description.name
    }

    pub fn offsets_m(&self) -> &Offsets {
        &self.offsets_m
    }

    pub fn gear_ratio(&self) -> f64 {
        self.description.gripper.gear_ratio
    }

    pub fn cylinder_bodies(&self) -> &[CylinderBody; 4] {
        &self.bodies
    }

    /// Configured working ranges, in [`MachineJoints::NAMES`] order.
    pub fn limits(&self) -> &[Range; 5] {
        &self.limits
    }

    /// Ranges the cylinder strokes allow, derived from the stroke ends.
    pub fn stroke_limits(&self) -> &[Range; 5] {
        &self.stroke_limits
    }

    /// The parked pose from the description.
    pub fn home(&self) -> MachineJoints {
        MachineJoints::from_array(self.description.joints.home_rad)
    }

    /// The upper fingertip (frame 5) in the base frame at these machine joints, by the closed
    /// form.
    pub fn base_from_upper_tip(&self, m: &MachineJoints) -> Pose {
        closed_form::base_from_upper_tip(&self.chain_angles(m), self.offsets_m())
    }

    /// Machine joints → chain angles θ1..θ5.
    pub fn chain_angles(&self, m: &MachineJoints) -> JointAngles {
        [
            m.swing_rad,
            m.boom_rad,
            m.arm_rad,
            m.wrist_pitch_rad + m.opening_rad / (1.0 + self.gear_ratio()),
            self.description.chain.tip_attitude_rad,
        ]
    }

    /// Chain angles plus opening → machine joints (θ5 is the tool constant and is dropped).
    pub fn machine_joints(&self, chain: &JointAngles, opening_rad: f64) -> MachineJoints {
        MachineJoints {
            swing_rad: chain[0],
            boom_rad: chain[1],
            arm_rad: chain[2],
            wrist_pitch_rad: chain[3] - opening_rad / (1.0 + self.gear_ratio()),
            opening_rad,
        }
    }

    /// Whether every machine joint is inside its configured range.
    pub fn within_limits(&self, m: &MachineJoints) -> bool {
        self.limits
            .iter()
            .zip(m.to_array())
            .all(|(r, v)| r.contains(v))
    }

    /// Every frame at machine joints: the chain angles they map to, and their opening.
    pub fn frames_at(&self, m: &MachineJoints) -> RobotFrames {
        self.frames(&self.chain_angles(m), m.opening_rad)
    }

    /// Every link frame for chain angles θ1..θ5 and an opening.
    pub fn frames(&self, chain: &JointAngles, opening_rad: f64) -> RobotFrames {
        let frames = closed_form::all_frames(chain, &self.offsets_m);
        let m = self.machine_joints(chain, opening_rad);
        let alpha = opening_rad / (1.0 + self.gear_ratio());
        let base_from_arm = frames[2];
        let p4 = self.offsets_m[3];
        let base_from_fixed_plate = base_from_arm
            * Pose::from_parts(Translation3::from(p4), Rotation3::identity())
            * rot_z_neg(m.wrist_pitch_rad);
        let d = self.description.gripper.gear_center_distance_m;
        let base_from_lower_gripper = base_from_fixed_plate
            * Pose::from_parts(
                Translation3::new(d, 0.0, 0.0),
                Rotation3::from_axis_angle(&Vector3::y_axis(), core::f64::consts::PI),
            )
            * rot_z_neg(self.gear_ratio() * alpha);
        let base_from_lower_tip =
            base_from_lower_gripper * upper_tip_local(chain[4], &self.offsets_m[4]);
        let linkage = self.wrist.pose(m.wrist_pitch_rad);
        RobotFrames {
            chain: frames,
            base_from_fixed_plate,
            base_from_lower_gripper,
            base_from_lower_tip,
            base_from_knighthead: linkage
                .map(|p| base_from_arm * planar_pose(self.wrist.knighthead_pivot_m, p.knuckle_m)),
            base_from_gripper_rods: linkage
                .map(|p| base_from_arm * planar_pose(p.knuckle_m, p.plate_pin_m)),
        }
    }

    /// The four cylinders at a pose: pins in the base frame, lengths, strokes and limits.
    pub fn cylinders(&self, frames: &RobotFrames, m: &MachineJoints) -> [CylinderPins; 4] {
        let c = &self.description.cylinders;
        let pin = |frame: &Pose, p: [f64; 2]| frame * Point3::new(p[0], p[1], 0.0);
        let rod_pin =
            |cyl: &crate::description::CylinderDescription| cyl.rod_pin_m.unwrap_or_default();
        let alpha = m.opening_rad / (1.0 + self.gear_ratio());
        let linkage = self.wrist.pose(m.wrist_pitch_rad);
        let lengths = [
            Some(self.boom.length_m(m.boom_rad)),
            Some(self.arm.length_m(m.arm_rad)),
            linkage.map(|p| p.length_m),
            Some(self.gripper.length_m(alpha)),
        ];
        let barrels = [
            c.boom.barrel_pin_m,
            c.arm.barrel_pin_m,
            c.wrist.barrel_pin_m,
            c.gripper.barrel_pin_m,
        ];
        let rods = [
            Some(pin(&frames.chain[1], rod_pin(&c.boom))),
            Some(pin(&frames.chain[2], rod_pin(&c.arm))),
            linkage.map(|p| pin(&frames.chain[2], p.knuckle_m.into())),
            Some(pin(&frames.chain[3], rod_pin(&c.gripper))),
        ];
        core::array::from_fn(|k| {
            let body = &self.bodies[k];
            CylinderPins {
                name: CYLINDER_NAMES[k],
                barrel_pin_base_m: pin(&CYLINDER_BARREL_ON[k].base_from_rigid(frames), barrels[k]),
                rod_pin_base_m: rods[k],
                length_m: lengths[k],
                stroke_m: lengths[k].map(|l| body.stroke_of(l)),
                within_limits: lengths[k].is_some_and(|l| body.contains_length(l)),
            }
        })
    }

    /// Machine joints → swing and strokes; fails if a cylinder would leave its stroke.
    pub fn actuators(&self, m: &MachineJoints) -> Result<ActuatorPositions, CylinderError> {
        let lengths = self.cylinder_lengths(m)?;
        let mut strokes_m = [0.0; 4];
        for (k, (body, length)) in self.bodies.iter().zip(lengths).enumerate() {
            if !body.contains_length(length) {
                return Err(body.out_of_range(length));
            }
            strokes_m[k] = body.stroke_of(length);
        }
        Ok(ActuatorPositions {
            swing_rad: m.swing_rad,
            strokes_m,
        })
    }

    /// Pin-to-pin lengths of the four cylinders (not range-checked).
    pub fn cylinder_lengths(&self, m: &MachineJoints) -> Result<[f64; 4], CylinderError> {
        let alpha = m.opening_rad / (1.0 + self.gear_ratio());
        let wrist = self
            .wrist
            .pose(m.wrist_pitch_rad)
            .ok_or(CylinderError::CannotClose {
                cylinder: "wrist",
                what: "wrist pitch",
            })?;
        Ok([
            self.boom.length_m(m.boom_rad),
            self.arm.length_m(m.arm_rad),
            wrist.length_m,
            self.gripper.length_m(alpha),
        ])
    }

    /// Swing and strokes → machine joints, exactly (the inverse of [`Self::actuators`]).
    pub fn joints_from_actuators(
        &self,
        a: &ActuatorPositions,
    ) -> Result<MachineJoints, CylinderError> {
        if !a.swing_rad.is_finite() {
            return Err(CylinderError::NotFinite {
                cylinder: "swing",
                what: "angle",
            });
        }
        let l = |k: usize| self.bodies[k].length_of_stroke(a.strokes_m[k]);
        let cannot = |cylinder, what| CylinderError::CannotClose { cylinder, what };
        let boom_rad = self.boom.angle_rad(l(0)?).ok_or(cannot("boom", "stroke"))?;
        let arm_rad = self.arm.angle_rad(l(1)?).ok_or(cannot("arm", "stroke"))?;
        let wrist_pitch_rad = self
            .wrist
            .angle_rad(l(2)?)
            .ok_or(cannot("wrist", "stroke"))?;
        let alpha = self
            .gripper
            .angle_rad(l(3)?)
            .ok_or(cannot("gripper", "stroke"))?;
        Ok(MachineJoints {
            swing_rad: a.swing_rad,
            boom_rad,
            arm_rad,
            wrist_pitch_rad,
            opening_rad: alpha * (1.0 + self.gear_ratio()),
        })
    }

    /// dL/dq for each cylinder at a pose (m/rad; the gripper's per radian of opening).
    pub fn cylinder_lever_arms(&self, m: &MachineJoints) -> Result<[f64; 4], CylinderError> {
        let g1 = 1.0 + self.gear_ratio();
        let wrist =
            self.wrist
                .dlength_dangle(m.wrist_pitch_rad)
                .ok_or(CylinderError::CannotClose {
                    cylinder: "wrist",
                    what: "wrist pitch",
                })?;
        Ok([
            self.boom.dlength_dangle(m.boom_rad),
            self.arm.dlength_dangle(m.arm_rad),
            wrist,
            self.gripper.dlength_dangle(m.opening_rad / g1) / g1,
        ])
    }

    /// Joint rates → swing rate and cylinder speeds (m/s) at a pose.
    pub fn cylinder_speeds(
        &self,
        m: &MachineJoints,
        rates_rad_s: &MachineJoints,
    ) -> Result<(f64, [f64; 4]), CylinderError> {
        let arms = self.cylinder_lever_arms(m)?;
        let r = rates_rad_s.to_array();
        Ok((
            rates_rad_s.swing_rad,
            core::array::from_fn(|k| arms[k] * r[k + 1]),
        ))
    }

    /// Swing rate and cylinder speeds → joint rates at a pose.
    pub fn joint_rates(
        &self,
        m: &MachineJoints,
        swing_rate_rad_s: f64,
        speeds_m_s: &[f64; 4],
    ) -> Result<MachineJoints, CylinderError> {
        let arms = self.cylinder_lever_arms(m)?;
        let mut out = [swing_rate_rad_s, 0.0, 0.0, 0.0, 0.0];
        for k in 0..4 {
            out[k + 1] = speeds_m_s[k] / arms[k];
        }
        Ok(MachineJoints::from_array(out))
    }
}

/// A5 as an isometry: the fingertip frame in its finger's frame.
fn upper_tip_local(theta5_rad: f64, p5: &Vector3<f64>) -> Pose {
    Pose::from_parts(Translation3::from(*p5), Rotation3::identity()) * rot_z_neg(theta5_rad)
}

/// Builds a pin triangle for a joint and derives its stroke-limited range.
fn triangle(
    name: &'static str,
    parent_from_child: impl Fn(f64) -> Matrix4<f64>,
    barrel: &[f64; 2],
    rod: Option<[f64; 2]>,
    range: Range,
    body: &CylinderBody,
) -> Result<(PinTriangle, Range), DescriptionError> {
    let field = format!("cylinders.{name}");
    let rod =
        rod.ok_or_else(|| DescriptionError::invalid(format!("{field}.rod_pin_m"), "missing"))?;
    let tri = PinTriangle::new(parent_from_child, *barrel, rod)
        .with_range(range.lower, range.upper)
        .ok_or_else(|| {
            DescriptionError::invalid(
                field.clone(),
                "the cylinder passes in line with its joint within the joint range (dead point)",
            )
        })?;
    let ends = [body.retracted_length_m, body.extended_length_m()];
    let [a, b] = ends.map(|l| tri.angle_rad(l));
    let (Some(a), Some(b)) = (a, b) else {
        return Err(DescriptionError::invalid(
            format!("{field}.stroke_m"),
            "the pins cannot span the cylinder's full length range",
        ));
    };
    let stroke_range = Range::from_pair(a, b);
    // The stroke range itself must not cross a dead point either.
    tri.with_range(stroke_range.lower, stroke_range.upper)
        .ok_or_else(|| {
            DescriptionError::invalid(
                format!("{field}.stroke_m"),
                "the stroke range passes a dead point of the pin triangle",
            )
        })?;
    Ok((tri, stroke_range))
}

fn wrist_stroke_range(
    wrist: &WristFourBar,
    body: &CylinderBody,
) -> Result<Range, DescriptionError> {
    let ends = [body.retracted_length_m, body.extended_length_m()];
    let [a, b] = ends.map(|l| wrist.angle_rad(l));
    let (Some(a), Some(b)) = (a, b) else {
        return Err(DescriptionError::invalid(
            "cylinders.wrist.stroke_m",
            "the wrist linkage cannot reach one end of the cylinder's stroke",
        ));
    };
    let range = Range::from_pair(a, b);
    // The stroke range must close, keep one assembly branch and be monotonic throughout. It
    // contains the working range (checked by the caller), so that branch is the working one.
    wrist
        .with_range(range.lower, range.upper)
        .map_err(|why| DescriptionError::invalid("cylinders.wrist.stroke_m", why))?;
    Ok(range)
}
