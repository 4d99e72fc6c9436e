//! Conversions between the plant's types and the wire messages: the setpoint a command
//! carries and the command for a setpoint, the state and the joints a telemetry message shows.
//! The daemon, its predictor and the simulated robot all convert here.

use kinematics::{ActuatorPositions, MachineJoints, Robot};
use wire::protocol::{Command, CylinderTarget, Telemetry, command_flags};

use crate::{AxisState, Params, Setpoint, State};

/// Valve setpoint for machine joints and their rates (strokes and speed feed-forward).
pub fn setpoint_for(robot: &Robot, q: &MachineJoints, rates: &MachineJoints) -> Option<Setpoint> {
    let a = robot.actuators(q).ok()?;
    let (swing_rate, speeds) = robot.cylinder_speeds(q, rates).ok()?;
    Some(Setpoint {
        strokes_m: a.strokes_m,
        speeds_m_s: speeds,
        swing_rad: a.swing_rad,
        swing_rate_rad_s: swing_rate,
        enabled: true,
    })
}

/// The wire command carrying a setpoint.
pub fn command_for(seq: u32, now_us: u64, sp: &Setpoint) -> Command {
    Command {
        seq,
        send_time_us: now_us,
        flags: if sp.enabled { command_flags::ENABLE } else { 0 },
        swing_target_rad: sp.swing_rad as f32,
        swing_rate_rad_s: sp.swing_rate_rad_s as f32,
        cylinders: core::array::from_fn(|k| CylinderTarget {
            stroke_m: sp.strokes_m[k] as f32,
            speed_m_s: sp.speeds_m_s[k] as f32,
        }),
    }
}

/// The setpoint a received command asks for.
pub fn setpoint_from_command(c: &Command) -> Setpoint {
    Setpoint {
        strokes_m: c.cylinders.map(|t| f64::from(t.stroke_m)),
        speeds_m_s: c.cylinders.map(|t| f64::from(t.speed_m_s)),
        swing_rad: f64::from(c.swing_target_rad),
        swing_rate_rad_s: f64::from(c.swing_rate_rad_s),
        enabled: c.flags & command_flags::ENABLE != 0,
    }
}

/// The plant state a telemetry message shows (the spool, not measured, inferred from the speed).
pub fn state_from_telemetry(t: &Telemetry, params: &Params) -> State {
    let mut s = State {
        swing_rad: f64::from(t.swing_rad),
        swing_rate_rad_s: f64::from(t.swing_rate_rad_s),
        ..State::default()
    };
    for (k, (axis, c)) in s.axes.iter_mut().zip(&t.cylinders).enumerate() {
        let p = &params.axes[k];
        *axis = AxisState {
            stroke_m: f64::from(c.stroke_m),
            speed_m_s: f64::from(c.speed_m_s),
            // The spool is not measured: the speed it must have to move so fast.
            spool: (f64::from(c.speed_m_s) / p.max_speed_m_s).clamp(-1.0, 1.0),
            pressure_a_pa: f64::from(c.pressure_a_pa),
            pressure_b_pa: f64::from(c.pressure_b_pa),
        };
    }
    s
}

/// Machine joints of a telemetry message's strokes (the delayed real robot).
pub fn telemetry_joints(robot: &Robot, t: &Telemetry) -> Option<MachineJoints> {
    robot
        .joints_from_actuators(&ActuatorPositions {
            swing_rad: f64::from(t.swing_rad),
            strokes_m: t.cylinders.map(|c| f64::from(c.stroke_m)),
        })
        .ok()
}
