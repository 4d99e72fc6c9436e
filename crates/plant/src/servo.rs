//! The machine controller's servo laws: each cylinder's spool command from its stroke error
//! and the speed feed-forward, and the swing valve's rate command from its angle error. The
//! onboard controller runs them against its sensors; the nominal model runs the same ones so
//! that the predictor's machine is the controller's.

use crate::{AxisParams, Params, Setpoint, State, SwingParams};

/// What the controller tells the valves: each cylinder's spool (−1..1 of full travel) and the
/// swing drive's rate.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ValveCommand {
    pub spools: [f64; 4],
    pub swing_rate_rad_s: f64,
}

/// Below this stroke error the dead-band compensation fades out (linearly to zero), so that
/// sensor noise around the target cannot make the spool jump across its dead band.
pub const COMPENSATION_RAMP_M: f64 = 1.0e-4;

/// One cylinder's spool command: proportional to the stroke error, plus the feed-forward as a
/// share of full speed, plus the spool's dead band in the direction of the error (a valve's
/// dead-band compensation: without it the stroke stops where the proportional term alone no
/// longer opens the valve, dead band / gain short of the target); within the spool's travel,
/// closed when not enabled.
pub fn spool_command(
    p: &AxisParams,
    target_m: f64,
    ff_m_s: f64,
    stroke_m: f64,
    enabled: bool,
) -> f64 {
    if !enabled {
        return 0.0;
    }
    let error_m = target_m - stroke_m;
    let compensation = p.dead_band * (error_m / COMPENSATION_RAMP_M).clamp(-1.0, 1.0);
    (p.servo_gain_per_m * error_m + ff_m_s / p.max_speed_m_s + compensation).clamp(-1.0, 1.0)
}

/// The swing valve's rate command: proportional to the angle error plus the feed-forward rate,
/// within the drive's top speed; zero when not enabled.
pub fn swing_rate_command(
    s: &SwingParams,
    target_rad: f64,
    ff_rad_s: f64,
    swing_rad: f64,
    enabled: bool,
) -> f64 {
    if enabled {
        (s.servo_gain_per_rad * (target_rad - swing_rad) + ff_rad_s)
            .clamp(-s.max_speed_rad_s, s.max_speed_rad_s)
    } else {
        0.0
    }
}

/// Every valve's command for a setpoint, from where the machine is.
pub fn valve_command(params: &Params, state: &State, sp: &Setpoint) -> ValveCommand {
    ValveCommand {
        spools: core::array::from_fn(|k| {
            spool_command(
                &params.axes[k],
                sp.strokes_m[k],
                sp.speeds_m_s[k],
                state.axes[k].stroke_m,
                sp.enabled,
            )
        }),
        swing_rate_rad_s: swing_rate_command(
            &params.swing,
            sp.swing_rad,
            sp.swing_rate_rad_s,
            state.swing_rad,
            sp.enabled,
        ),
    }
}
