//! Force feedback for the operator's joystick, as the paper's joysticks had: one effect that
//! grows with the grip force (from the gripper cylinder's chamber pressures in the telemetry)
//! and a distinct one as the collision guard nears a stop. Pure: machine state in, effect
//! strengths out; the device that plays them is the daemon's.

use kinematics::Robot;
use wire::protocol::CylinderState;

/// Below this share of the gripper cylinder's full force nothing is felt (its own friction
/// and the fingers' weight hold it there).
const GRIP_DEAD_BAND: f64 = 0.05;

/// The strengths (0 to 1) of the two effects.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Feedback {
    /// Grows with the grip force: a steady rumble on the strong (low-frequency) motor.
    pub grip: f32,
    /// Grows as the collision guard nears a stop: pulses on the weak (high-frequency) motor.
    pub guard: f32,
}

/// The gripper cylinder's force (N) from its chamber pressures: cap-end area times its
/// pressure less the annulus times the rod-end pressure.
pub fn cylinder_force_n(c: &CylinderState, bore_m: f64, rod_diameter_m: f64) -> f64 {
    let cap = core::f64::consts::FRAC_PI_4 * bore_m * bore_m;
    let annulus = cap - core::f64::consts::FRAC_PI_4 * rod_diameter_m * rod_diameter_m;
    f64::from(c.pressure_a_pa) * cap - f64::from(c.pressure_b_pa) * annulus
}

/// The gripper cylinder's force (N) at full supply pressure on the cap end: full grip.
pub fn full_grip_force_n(robot: &Robot) -> f64 {
    let d = robot.description();
    let g = &d.cylinders.gripper;
    core::f64::consts::FRAC_PI_4 * g.bore_m * g.bore_m * d.hydraulics.supply_pa
}

/// The effects for a grip force (N, either sign: squeezing either way is felt) against the
/// full grip force, and the guard's closeness to a stop (0 clear to 1 stopping).
pub fn feedback(grip_force_n: f64, full_grip_force_n: f64, guard_closeness: f64) -> Feedback {
    let share = if full_grip_force_n > 0.0 && grip_force_n.is_finite() {
        (grip_force_n.abs() / full_grip_force_n).min(1.0)
    } else {
        0.0
    };
    let grip = ((share - GRIP_DEAD_BAND) / (1.0 - GRIP_DEAD_BAND)).max(0.0);
    let guard = if guard_closeness.is_finite() {
        guard_closeness.clamp(0.0, 1.0)
    } else {
        0.0
    };
    Feedback {
        grip: grip as f32,
        guard: guard as f32,
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // the values compared are exact in binary
mod tests {
    use super::*;

    #[test]
    fn the_grip_effect_grows_with_the_force_beyond_a_dead_band() {
        let full = 10_000.0;
        assert_eq!(feedback(0.0, full, 0.0), Feedback::default());
        assert_eq!(feedback(400.0, full, 0.0).grip, 0.0, "inside the dead band");
        let half = feedback(5_000.0, full, 0.0).grip;
        let more = feedback(8_000.0, full, 0.0).grip;
        assert!(0.4 < half && half < more && more < 1.0);
        assert_eq!(
            feedback(-20_000.0, full, 0.0).grip,
            1.0,
            "either sign, capped"
        );
        assert_eq!(feedback(f64::NAN, full, 0.0).grip, 0.0);
    }

    #[test]
    fn the_guard_effect_follows_the_closeness_and_is_separate_from_the_grip() {
        let f = feedback(0.0, 10_000.0, 0.5);
        assert_eq!((f.grip, f.guard), (0.0, 0.5));
        assert_eq!(feedback(0.0, 10_000.0, 3.0).guard, 1.0);
        assert_eq!(feedback(0.0, 10_000.0, f64::NAN).guard, 0.0);
    }

    #[test]
    fn the_force_comes_from_both_chambers() {
        let c = CylinderState {
            stroke_m: 0.0,
            speed_m_s: 0.0,
            pressure_a_pa: 1.0e6,
            pressure_b_pa: 1.0e6,
        };
        // Equal pressures push with the rod's area only.
        let rod_area = core::f64::consts::FRAC_PI_4 * 0.02 * 0.02;
        assert!((cylinder_force_n(&c, 0.05, 0.02) - 1.0e6 * rod_area).abs() < 1e-6);
        let r = Robot::builtin().expect("the built-in robot loads");
        assert!(full_grip_force_n(&r) > 1_000.0);
    }
}
