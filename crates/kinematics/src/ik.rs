//! Inverse kinematics: an upper-fingertip target (position, gripper pitch, opening) to joint
//! angles and cylinder strokes, in closed form.
//!
//! The swing plane decouples the problem. The tip's frame-1 z coordinate is the constant
//! r_z = Z2 − Z3 − Z4 − Z5, so θ1 follows from the target's horizontal position (two
//! solutions: reaching forward, r_x ≥ 0, or back over the swing axis). In the swing plane the
//! chain is o5 − o2 = Rot(θ2)·b + Rot(θ2+θ3)·a + Rot(θ2+θ3+θ4)·f with b = (−X3, Y3),
//! a = (−Y4, −X4), f = (−Y5, −X5); the pitch and opening fix θ2+θ3+θ4 = pitch + ω/(1+g), which
//! leaves a two-link problem for θ2, θ3 (two elbow solutions) and ψ = pitch − θ2 − θ3.
//!
//! Choice among solutions (documented rule): the candidates that respect every joint range and
//! cylinder stroke are ranked forward reach first, then the higher boom (larger θ2). Without a
//! pitch, pitches are tried in order of distance from `ik.preferred_pitch_rad` in steps of
//! 0.5° over the whole circle, and the first pitch with an admissible solution wins.

use nalgebra::{Rotation2, Vector2, Vector3};
use serde::Serialize;

use crate::JointAngles;
use crate::cylinder::wrap_pi;
use crate::robot::{ActuatorPositions, MachineJoints, Range, Robot};

/// What the operator or a planner asks for.
#[derive(Clone, Copy, Debug)]
pub struct IkTarget {
    /// Upper fingertip (origin of frame 5) in the base frame.
    pub position_m: Vector3<f64>,
    /// Gripper pitch: the fixed plate's approach direction above horizontal, in the swing plane
    /// (0 = pointing straight out, −π/2 = pointing down). `None`: the solver chooses.
    pub pitch_rad: Option<f64>,
    /// Angle between the fingers. `None`: the description's default opening.
    pub opening_rad: Option<f64>,
}

/// One admissible solution.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct IkSolution {
    pub chain_rad: JointAngles,
    pub machine: MachineJoints,
    pub actuators: ActuatorPositions,
    pub pitch_rad: f64,
}

/// Why a target has no admissible solution.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("target {what} is not a finite number")]
    NotFinite { what: &'static str },
    #[error("target is out of reach: {why}")]
    OutOfReach { why: String },
    #[error(
        "target needs {joint} = {value_rad:.4} rad, outside its range [{lower_rad:.4}, {upper_rad:.4}] rad"
    )]
    JointLimit {
        joint: &'static str,
        value_rad: f64,
        lower_rad: f64,
        upper_rad: f64,
    },
    #[error("target needs a cylinder outside its stroke: {0}")]
    Stroke(String),
    #[error("no gripper pitch reaches the target within the joint ranges")]
    NoPitch,
}

/// The turn of `a` nearest the middle of `r`.
fn nearest_turn(a: f64, r: &Range) -> f64 {
    let center = 0.5 * (r.lower + r.upper);
    a + core::f64::consts::TAU * ((center - a) / core::f64::consts::TAU).round()
}

fn angle(v: Vector2<f64>) -> f64 {
    v.y.atan2(v.x)
}

/// Solves for a target. See the module docs for the rule that picks among solutions.
pub fn solve(robot: &Robot, target: &IkTarget) -> Result<IkSolution, IkError> {
    let p = target.position_m;
    if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
        return Err(IkError::NotFinite { what: "position" });
    }
    let opening = target
        .opening_rad
        .unwrap_or(robot.description().gripper.default_opening_rad);
    if !opening.is_finite() {
        return Err(IkError::NotFinite { what: "opening" });
    }
    // The opening is the caller's choice, not the solver's: report it before any geometry.
    let opening_range = robot.limits()[4];
    if !opening_range.contains(opening) {
        return Err(IkError::JointLimit {
            joint: "opening",
            value_rad: opening,
            lower_rad: opening_range.lower,
            upper_rad: opening_range.upper,
        });
    }
    match target.pitch_rad {
        Some(pitch) if !pitch.is_finite() => Err(IkError::NotFinite { what: "pitch" }),
        Some(pitch) => solve_with_pitch(robot, &p, pitch, opening),
        None => {
            let preferred = robot.description().ik.preferred_pitch_rad;
            let step = 0.5_f64.to_radians();
            let steps = (core::f64::consts::PI / step).ceil() as i32;
            let mut first_error = None;
            for k in 0..=steps {
                for sign in [1.0, -1.0] {
                    if k == 0 && sign < 0.0 {
                        continue;
                    }
                    let pitch = wrap_pi(preferred + sign * f64::from(k) * step);
                    match solve_with_pitch(robot, &p, pitch, opening) {
                        Ok(s) => return Ok(s),
                        Err(e) => {
                            first_error.get_or_insert(e);
                        }
                    }
                }
            }
            // Out of reach at every pitch is the more useful report than "no pitch".
            match first_error {
                Some(e @ IkError::OutOfReach { .. }) => Err(e),
                _ => Err(IkError::NoPitch),
            }
        }
    }
}

/// All closed-form candidates for a given pitch, ranked, then the first admissible one.
fn solve_with_pitch(
    robot: &Robot,
    p: &Vector3<f64>,
    pitch_rad: f64,
    opening_rad: f64,
) -> Result<IkSolution, IkError> {
    let o = robot.offsets_m();
    let limits = robot.limits();
    let d = p - o[0];
    let r_z = o[1].z - o[2].z - o[3].z - o[4].z;
    let rho2 = d.x * d.x + d.z * d.z;
    if rho2 < r_z * r_z {
        return Err(IkError::OutOfReach {
            why: format!(
                "horizontal distance {:.4} m from the swing axis is less than the chain's lateral offset {:.4} m",
                rho2.sqrt(),
                r_z.abs()
            ),
        });
    }
    let r_x_abs = (rho2 - r_z * r_z).sqrt();
    let alpha = opening_rad / (1.0 + robot.gear_ratio());
    let b = Vector2::new(-o[2].x, o[2].y);
    let a = Vector2::new(-o[3].y, -o[3].x);
    let f = Vector2::new(-o[4].y, -o[4].x);
    let (la, lb) = (a.norm(), b.norm());

    let mut candidates = Vec::with_capacity(4);
    let mut reach_error = None;
    for r_x in [r_x_abs, -r_x_abs] {
        let theta1 = nearest_turn(wrap_pi(r_z.atan2(r_x) - d.z.atan2(d.x)), &limits[0]);
        let w = Vector2::new(r_x - o[1].x, d.y - o[1].y);
        let w_arm = w - Rotation2::new(pitch_rad + alpha) * f;
        let cos_q = (w_arm.norm_squared() - la * la - lb * lb) / (2.0 * la * lb);
        if !(-1.0..=1.0).contains(&cos_q) {
            reach_error.get_or_insert_with(|| IkError::OutOfReach {
                why: format!(
                    "wrist pin {:.4} m from the boom foot; boom and arm span [{:.4}, {:.4}] m",
                    w_arm.norm(),
                    (la - lb).abs(),
                    la + lb
                ),
            });
            continue;
        }
        let q = cos_q.acos();
        let mut elbows = Vec::with_capacity(2);
        for sign in [1.0, -1.0] {
            let theta3 = nearest_turn(angle(b) - angle(a) + sign * q, &limits[2]);
            let theta2 = nearest_turn(
                angle(w_arm) - angle(b + Rotation2::new(theta3) * a),
                &limits[1],
            );
            let psi = nearest_turn(pitch_rad - theta2 - theta3, &limits[3]);
            elbows.push(MachineJoints {
                swing_rad: theta1,
                boom_rad: theta2,
                arm_rad: theta3,
                wrist_pitch_rad: psi,
                opening_rad,
            });
        }
        // Higher boom first.
        elbows.sort_by(|x, y| y.boom_rad.total_cmp(&x.boom_rad));
        candidates.extend(elbows);
    }
    if candidates.is_empty() {
        return Err(reach_error.unwrap_or(IkError::OutOfReach {
            why: "no candidate".into(),
        }));
    }

    let mut first_error = None;
    for m in candidates {
        match admissible(robot, &m) {
            Ok(actuators) => {
                return Ok(IkSolution {
                    chain_rad: robot.chain_angles(&m),
                    machine: m,
                    actuators,
                    pitch_rad,
                });
            }
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    Err(first_error.unwrap_or(IkError::NoPitch))
}

fn admissible(robot: &Robot, m: &MachineJoints) -> Result<ActuatorPositions, IkError> {
    for ((name, range), value) in MachineJoints::NAMES
        .iter()
        .zip(robot.limits())
        .zip(m.to_array())
    {
        if !range.contains(value) {
            return Err(IkError::JointLimit {
                joint: name,
                value_rad: value,
                lower_rad: range.lower,
                upper_rad: range.upper,
            });
        }
    }
    robot
        .actuators(m)
        .map_err(|e| IkError::Stroke(e.to_string()))
}

/// Machine joints that put the midpoint between the two fingertips (where a grasped brick's
/// centre sits) at `mid_m`, at the given pitch and opening: the fingertip target is shifted by
/// the upper tip's offset from that midpoint, which depends on the pitch and opening only.
pub fn solve_grip_midpoint(
    robot: &Robot,
    mid_m: Vector3<f64>,
    pitch_rad: f64,
    opening_rad: f64,
) -> Result<IkSolution, IkError> {
    let target = |position_m| IkTarget {
        position_m,
        pitch_rad: Some(pitch_rad),
        opening_rad: Some(opening_rad),
    };
    let probe = solve(robot, &target(mid_m))?;
    let f = robot.frames(&probe.chain_rad, opening_rad);
    let up = f.chain[4].translation.vector;
    let low = f.base_from_lower_tip.translation.vector;
    solve(robot, &target(mid_m + (up - 0.5 * (up + low))))
}
