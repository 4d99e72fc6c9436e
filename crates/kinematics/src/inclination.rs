//! The links' inclinations as inclinometers on them read them, and the joints back from them:
//! a retrofit machine without cylinder encoders measures the boom, the arm and the wrist (the
//! gripper's fixed plate, which pitches with the wrist but not with the fingers) each with a CiA
//! 410 inclinometer (its long axis along the link frame's x-axis, in the swing plane; its
//! lateral axis along the joint axis, the frame's z), and the chassis with one
//! more (long along the base's x, lateral along its z), whose tilt is taken out of the others.
//! The slope of an axis is the angle between it and the horizontal plane, positive when it
//! points up: `asin(axis · up)`, with `up` the world's up in the base frame, whose vertical is
//! its Y axis (the swing's).

use nalgebra::Vector3;

use crate::robot::{MachineJoints, Robot};

/// The chassis's tilt on the site: its pitch (about the base's lateral z-axis) and roll (about
/// its x-axis).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Tilt {
    pub pitch_rad: f64,
    pub roll_rad: f64,
}

impl Tilt {
    /// The world's up in the base frame, for a chassis turned by pitch, then roll.
    pub fn up_in_base(self) -> Vector3<f64> {
        let r = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), self.pitch_rad)
            * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), self.roll_rad);
        r.inverse() * Vector3::y()
    }
}

/// What the four inclinometers read: (long, lateral) slopes in radians.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Inclinations {
    pub chassis: (f64, f64),
    /// The boom, the arm and the gripper body.
    pub links: [(f64, f64); 3],
}

/// Why inclinations give no joints.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum InclinationError {
    #[error("the {what} inclinometer reads {slope_deg:.2}°, beyond ±90°")]
    OutOfRange { what: &'static str, slope_deg: f64 },
    #[error("no {what} angle reads {slope_deg:.2}° on its inclinometer")]
    NoAngle { what: &'static str, slope_deg: f64 },
}

const LINKS: [&str; 3] = ["boom", "arm", "wrist"];

fn slope(axis: Vector3<f64>, up: &Vector3<f64>) -> f64 {
    axis.normalize().dot(up).clamp(-1.0, 1.0).asin()
}

/// The world's up in the base frame from the chassis inclinometer's slopes.
fn up_from_chassis((long, lateral): (f64, f64)) -> Vector3<f64> {
    let (x, z) = (long.sin(), lateral.sin());
    Vector3::new(x, (1.0 - x * x - z * z).max(0.0).sqrt(), z)
}

/// The frame inclinometer k is fixed to: the boom's, the arm's, the gripper's fixed plate.
fn sensor_frame(f: &crate::RobotFrames, k: usize) -> crate::Pose {
    match k {
        0 => f.chain[1],
        1 => f.chain[2],
        _ => f.base_from_fixed_plate,
    }
}

/// The boom's, the arm's or the wrist's angle (k = 0, 1, 2).
fn joint_mut(j: &mut MachineJoints, k: usize) -> &mut f64 {
    match k {
        0 => &mut j.boom_rad,
        1 => &mut j.arm_rad,
        _ => &mut j.wrist_pitch_rad,
    }
}

impl Robot {
    /// What the inclinometers read at `m` with the chassis tilted by `tilt`.
    pub fn inclinations(&self, m: &MachineJoints, tilt: Tilt) -> Inclinations {
        let up = tilt.up_in_base();
        let f = self.frames_at(m);
        let link = |k: usize| {
            let r = sensor_frame(&f, k).rotation;
            (slope(r * Vector3::x(), &up), slope(r * Vector3::z(), &up))
        };
        Inclinations {
            chassis: (slope(Vector3::x(), &up), slope(Vector3::z(), &up)),
            links: [link(0), link(1), link(2)],
        }
    }

    /// The boom, arm and wrist angles whose inclinometers read `read` (their long slopes, the
    /// chassis's two), at the swing angle and opening `m` has; the chassis's tilt taken out.
    /// Each link's slope depends on its own joint and those before it, so each angle is found
    /// in turn, from the boom out, by Newton's method on the chain's own geometry.
    pub fn joints_from_inclinations(
        &self,
        m: &MachineJoints,
        read: &Inclinations,
    ) -> Result<MachineJoints, InclinationError> {
        let limit = core::f64::consts::FRAC_PI_2;
        let slopes = [("chassis", read.chassis.0), ("chassis", read.chassis.1)]
            .into_iter()
            .chain(LINKS.iter().zip(read.links).map(|(w, (l, _))| (*w, l)));
        for (what, s) in slopes {
            if s.is_nan() || s.abs() > limit {
                return Err(InclinationError::OutOfRange {
                    what,
                    slope_deg: s.to_degrees(),
                });
            }
        }
        let up = up_from_chassis(read.chassis);
        let home = self.home();
        let mut j = MachineJoints {
            boom_rad: home.boom_rad,
            arm_rad: home.arm_rad,
            wrist_pitch_rad: home.wrist_pitch_rad,
            ..*m
        };
        for (k, (what, (want, _))) in LINKS.iter().zip(read.links).enumerate() {
            let reads = |j: &MachineJoints| {
                let r = sensor_frame(&self.frames_at(j), k).rotation;
                slope(r * Vector3::x(), &up)
            };
            let mut solved = false;
            for _ in 0..30 {
                let err = reads(&j) - want;
                if err.abs() < 1e-12 {
                    solved = true;
                    break;
                }
                let mut ahead = j;
                *joint_mut(&mut ahead, k) += 1e-7;
                let slope_per_rad = (reads(&ahead) - reads(&j)) / 1e-7;
                if slope_per_rad.abs() < 1e-6 {
                    break;
                }
                *joint_mut(&mut j, k) -= (err / slope_per_rad).clamp(-0.5, 0.5);
            }
            if !solved && (reads(&j) - want).abs() > 1e-9 {
                return Err(InclinationError::NoAngle {
                    what,
                    slope_deg: want.to_degrees(),
                });
            }
        }
        Ok(j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_joints_come_back_from_the_inclinations_on_a_tilted_chassis() {
        let robot = Robot::builtin().unwrap();
        let tilt = Tilt {
            pitch_rad: 0.06,
            roll_rad: -0.04,
        };
        let home = robot.home();
        for (swing, boom, arm, wrist) in [
            (0.0, 0.0, 0.0, 0.0),
            (0.8, 0.1, -0.2, 0.15),
            (-1.2, -0.1, 0.25, -0.3),
        ] {
            let m = MachineJoints {
                swing_rad: home.swing_rad + swing,
                boom_rad: home.boom_rad + boom,
                arm_rad: home.arm_rad + arm,
                wrist_pitch_rad: home.wrist_pitch_rad + wrist,
                opening_rad: home.opening_rad + wrist,
            };
            let read = robot.inclinations(&m, tilt);
            // The fingers' opening moves no inclinometer: solved at home's opening.
            let at = MachineJoints {
                opening_rad: home.opening_rad,
                ..m
            };
            let back = robot.joints_from_inclinations(&at, &read).unwrap();
            let back = MachineJoints {
                opening_rad: m.opening_rad,
                ..back
            };
            for (a, b) in back.to_array().iter().zip(m.to_array()) {
                assert!((a - b).abs() < 1e-9, "{back:?} from {m:?}");
            }
            // Without the chassis's tilt taken out, the angles are off by about the tilt.
            let level = Inclinations {
                chassis: (0.0, 0.0),
                ..read
            };
            let wrong = robot.joints_from_inclinations(&m, &level).unwrap();
            assert!((wrong.boom_rad - m.boom_rad).abs() > 0.01, "{wrong:?}");
        }
        let beyond = Inclinations {
            links: [(1.7, 0.0), (0.0, 0.0), (0.0, 0.0)],
            ..Inclinations::default()
        };
        let e = robot.joints_from_inclinations(&home, &beyond).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the boom inclinometer reads 97.40°, beyond ±90°"
        );
        let nan = Inclinations {
            chassis: (f64::NAN, 0.0),
            ..beyond
        };
        assert!(robot.joints_from_inclinations(&home, &nan).is_err());
    }
}
