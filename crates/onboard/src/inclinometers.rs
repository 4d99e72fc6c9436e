//! The boom, arm and wrist strokes from inclinometers, for a machine without cylinder encoders:
//! each fresh set of slopes (boom, arm, gripper body, chassis: one SYNC's TPDOs) turned once
//! into joint angles on the chain's own geometry (the chassis's tilt taken out), then into the
//! strokes the servo closes on, with speeds from their change between sets, smoothed.

use kinematics::inclination::{InclinationError, Inclinations};
use kinematics::{MachineJoints, Robot};

/// The speeds' smoothing time constant: the slopes' quantum differentiated at the SYNC rate
/// would otherwise be centimetres a second of noise.
const SPEED_TAU_S: f64 = 0.05;

/// The latest slopes and what they make of the machine.
#[derive(Clone, Debug)]
pub struct JointsFromSlopes {
    robot: Robot,
    /// (long, lateral) in radians, by inclinometer: boom, arm, gripper body, chassis.
    slopes: [(f64, f64); 4],
    /// Which of them have come since the last set was turned into strokes (bit k).
    fresh: u8,
    /// The last strokes derived and when, for their speeds.
    last: Option<(u64, [f64; 3])>,
    speeds_m_s: [f64; 3],
}

/// Every inclinometer's bit in [`JointsFromSlopes::fresh`].
const ALL: u8 = 0b1111;

impl JointsFromSlopes {
    pub fn new(robot: &Robot) -> Self {
        Self {
            robot: robot.clone(),
            slopes: [(0.0, 0.0); 4],
            fresh: 0,
            last: None,
            speeds_m_s: [0.0; 3],
        }
    }

    /// Inclinometer `k`'s slopes (radians) as its TPDO said them at `now_us`. Once all four
    /// have come anew, the boom's, arm's and wrist's strokes and speeds in `state` (whose swing
    /// the encoder sets) are derived from them: `Some(Ok)`; a slope beyond ±90° or one no angle
    /// reads is refused, `Some(Err)`, the strokes left as they were. `None` until a set is whole.
    pub fn take(
        &mut self,
        k: usize,
        (long_rad, lateral_rad): (f64, f64),
        state: &mut plant::State,
        now_us: u64,
    ) -> Option<Result<(), InclinationError>> {
        *self.slopes.get_mut(k)? = (long_rad, lateral_rad);
        self.fresh |= 1 << k;
        if self.fresh != ALL {
            return None;
        }
        self.fresh = 0;
        Some(self.derive(state, now_us))
    }

    fn derive(&mut self, state: &mut plant::State, now_us: u64) -> Result<(), InclinationError> {
        let [boom, arm, wrist, chassis] = self.slopes;
        let read = Inclinations {
            chassis,
            links: [boom, arm, wrist],
        };
        let at = MachineJoints {
            swing_rad: state.swing_rad,
            ..self.robot.home()
        };
        let joints = self.robot.joints_from_inclinations(&at, &read)?;
        let Ok(a) = self.robot.actuators(&joints) else {
            return Err(InclinationError::NoAngle {
                what: "wrist",
                slope_deg: wrist.0.to_degrees(),
            });
        };
        let strokes = [a.strokes_m[0], a.strokes_m[1], a.strokes_m[2]];
        if let Some((t, before)) = self.last {
            let dt = now_us.saturating_sub(t) as f64 * 1e-6;
            if dt > 0.0 {
                let blend = dt / (SPEED_TAU_S + dt);
                for ((speed, now_m), then_m) in self.speeds_m_s.iter_mut().zip(strokes).zip(before)
                {
                    *speed += blend * ((now_m - then_m) / dt - *speed);
                }
            }
        }
        self.last = Some((now_us, strokes));
        for ((axis, stroke), speed) in state.axes.iter_mut().zip(strokes).zip(self.speeds_m_s) {
            axis.stroke_m = stroke;
            axis.speed_m_s = speed;
        }
        Ok(())
    }
}
