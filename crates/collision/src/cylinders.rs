//! The four hydraulic cylinders as solids built each frame from their two pins, like the paper's
//! OpenGL function modelling: the barrel is fixed at its cap-end pin and keeps its length, the
//! piston rod reaches the rod-end pin, so the visible rod is exactly the stroke plus the rod
//! eye.

use kinematics::cylinder::CylinderBody;
use kinematics::robot::CylinderPins;
use nalgebra::Point3;

/// Distance from the barrel's head to the rod-end pin when fully retracted (the rod eye and
/// gland), as a fraction of the retracted length.
const ROD_EYE_FRACTION: f64 = 0.12;

/// A round solid between two points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub from_m: Point3<f64>,
    pub to_m: Point3<f64>,
    pub radius_m: f64,
}

impl Segment {
    pub fn length_m(&self) -> f64 {
        (self.to_m - self.from_m).norm()
    }
}

/// One cylinder's barrel and rod at a pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CylinderSolid {
    pub name: &'static str,
    pub barrel: Segment,
    pub rod: Segment,
}

/// Barrel length of a cylinder body: retracted length less the rod eye.
pub fn barrel_length_m(body: &CylinderBody) -> f64 {
    body.retracted_length_m * (1.0 - ROD_EYE_FRACTION)
}

/// Piston-to-rod-eye length: the stroke, the eye, and half the barrel's spare length inside.
pub fn rod_length_m(body: &CylinderBody) -> f64 {
    let eye = body.retracted_length_m * ROD_EYE_FRACTION;
    body.stroke_m + eye + 0.5 * (barrel_length_m(body) - body.stroke_m).max(0.0)
}

/// Builds the cylinder's solids from its pins; `None` when the rod-end pin is unknown (the
/// wrist linkage cannot close at this pose).
pub fn solid(state: &CylinderPins, body: &CylinderBody) -> Option<CylinderSolid> {
    let rod_pin = state.rod_pin_base_m?;
    let axis = rod_pin - state.barrel_pin_base_m;
    let length = axis.norm();
    if length <= 0.0 {
        return None;
    }
    let dir = axis / length;
    let barrel_end = state.barrel_pin_base_m + dir * barrel_length_m(body);
    // The rod has a fixed length, piston to rod eye: long enough to stay in the barrel at full
    // stroke, short enough to fit it at full retraction.
    let piston = rod_pin - dir * rod_length_m(body);
    Some(CylinderSolid {
        name: state.name,
        barrel: Segment {
            from_m: state.barrel_pin_base_m,
            to_m: barrel_end,
            radius_m: 0.5 * body.bore_m + 0.006,
        },
        rod: Segment {
            from_m: piston,
            to_m: rod_pin,
            radius_m: 0.5 * body.rod_diameter_m,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinematics::{MachineJoints, Robot};

    #[test]
    fn rod_extension_follows_the_stroke_exactly() {
        let r = Robot::builtin().unwrap();
        for u in [0.0, 0.3, 0.7, 1.0] {
            let l = r.limits();
            let m = MachineJoints::from_array(core::array::from_fn(|k| {
                l[k].lower + u * (l[k].upper - l[k].lower)
            }));
            let frames = r.frames_at(&m);
            for (state, body) in r.cylinders(&frames, &m).iter().zip(r.cylinder_bodies()) {
                let s = solid(state, body).unwrap();
                let stroke = state.stroke_m.unwrap();
                // Ends on the pins.
                assert!((s.barrel.from_m - state.barrel_pin_base_m).norm() < 1e-12);
                assert!((s.rod.to_m - state.rod_pin_base_m.unwrap()).norm() < 1e-12);
                // Visible rod (barrel head to rod pin) = stroke + rod eye.
                let exposed = (s.rod.to_m - s.barrel.to_m).norm();
                let eye = body.retracted_length_m - barrel_length_m(body);
                assert!((exposed - (stroke + eye)).abs() < 1e-12, "{}", state.name);
                // The rod keeps its length and its piston stays inside the barrel.
                assert!((s.rod.length_m() - rod_length_m(body)).abs() < 1e-12);
                let piston = (s.rod.from_m - s.barrel.from_m)
                    .dot(&(s.barrel.to_m - s.barrel.from_m))
                    / s.barrel.length_m();
                assert!(
                    piston > 0.0 && piston < s.barrel.length_m(),
                    "{}: piston at {piston}",
                    state.name
                );
            }
        }
    }
}
