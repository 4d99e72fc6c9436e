//! The machine's hydraulics: servo valves, cylinders and the swing drive, stepped at a fixed
//! rate. The simulated robot runs it as the "real" machine (with perturbed parameters); the
//! daemon's predictor runs the nominal one.
//!
//! Per cylinder: the local servo loop sets a spool command from the stroke error and the
//! speed feed-forward; the spool follows with a first-order lag and a dead band; flow through
//! the metering edge (orifice law, √ΔP) against the load gives the piston speed, with the
//! retract side faster by the area ratio; end-stop cushions slow the last millimetres. The
//! chamber pressures follow from the load the piston holds (gravity, payload).

pub mod convert;
pub mod detailed;
pub mod servo;
pub mod simulated;

pub use detailed::DetailedMachine;
pub use servo::ValveCommand;
pub use simulated::{PlantKind, SimulatedMachine};

use kinematics::{MachineJoints, Robot};
use serde::{Deserialize, Serialize};

const GRAVITY_M_S2: f64 = 9.81;

/// Parameters of one servo cylinder axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisParams {
    /// Extension speed at full spool with no load.
    pub max_speed_m_s: f64,
    pub area_a_m2: f64,
    pub area_b_m2: f64,
    pub stroke_m: f64,
    /// Spool time constant.
    pub valve_lag_s: f64,
    /// Speed per unit of open spool, over `max_speed_m_s` (1 in the description; what the
    /// predictor's identification finds the machine to give).
    pub flow_gain: f64,
    /// Spool dead band as a fraction of full travel.
    pub dead_band: f64,
    /// Local servo gain: spool fraction per metre of stroke error.
    pub servo_gain_per_m: f64,
    /// Length of each end cushion.
    pub cushion_m: f64,
    /// Supply and return pressures of the power unit.
    pub supply_pa: f64,
    pub return_pa: f64,
}

/// Parameters of the swing drive (hydraulic motor with its own servo).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SwingParams {
    pub max_speed_rad_s: f64,
    pub lag_s: f64,
    /// Rate per unit of rate command (1 in the description; as [`AxisParams::flow_gain`]).
    pub flow_gain: f64,
    pub servo_gain_per_rad: f64,
    pub lower_rad: f64,
    pub upper_rad: f64,
}

/// The whole machine's parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub axes: [AxisParams; 4],
    pub swing: SwingParams,
    /// Lumped masses at the link centres (boom, arm, gripper) for the gravity loads.
    pub masses_kg: [f64; 3],
}

impl Params {
    /// The nominal machine from the robot description.
    pub fn nominal(robot: &Robot) -> Self {
        let area = |d: f64| core::f64::consts::PI * 0.25 * d * d;
        let d = robot.description();
        let c = &d.cylinders;
        let cylinders = [&c.boom, &c.arm, &c.wrist, &c.gripper];
        let axes = core::array::from_fn(|k| {
            let b = cylinders[k];
            AxisParams {
                max_speed_m_s: b.max_speed_m_s,
                area_a_m2: area(b.bore_m),
                area_b_m2: area(b.bore_m) - area(b.rod_diameter_m),
                stroke_m: b.stroke_m,
                valve_lag_s: b.valve_lag_s,
                flow_gain: 1.0,
                dead_band: b.dead_band,
                servo_gain_per_m: b.servo_gain_per_m,
                cushion_m: b.cushion_m,
                supply_pa: d.hydraulics.supply_pa,
                return_pa: d.hydraulics.return_pa,
            }
        });
        let swing = d.joints.swing;
        Self {
            axes,
            swing: SwingParams {
                max_speed_rad_s: d.swing_max_speed_rad_s(),
                lag_s: d.hydraulics.swing_lag_s,
                flow_gain: 1.0,
                servo_gain_per_rad: d.hydraulics.swing_servo_gain_per_rad,
                lower_rad: swing.lower_rad,
                upper_rad: swing.upper_rad,
            },
            masses_kg: [d.masses.boom_kg, d.masses.arm_kg, d.masses.gripper_kg],
        }
    }

    /// The same machine with every time constant, gain and speed scaled by a factor drawn
    /// uniformly from [1 − fraction, 1 + fraction]: a machine the model does not know exactly.
    pub fn perturbed(&self, fraction: f64, mut draw: impl FnMut() -> f64) -> Self {
        let mut f = || 1.0 + fraction * (2.0 * draw() - 1.0);
        let mut p = *self;
        for a in &mut p.axes {
            a.max_speed_m_s *= f();
            a.valve_lag_s *= f();
            a.dead_band *= f();
            a.servo_gain_per_m *= f();
        }
        p.swing.max_speed_rad_s *= f();
        p.swing.lag_s *= f();
        for m in &mut p.masses_kg {
            *m *= f();
        }
        p
    }
}

/// One axis's state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AxisState {
    pub stroke_m: f64,
    pub speed_m_s: f64,
    /// Spool position, −1..1.
    pub spool: f64,
    pub pressure_a_pa: f64,
    pub pressure_b_pa: f64,
}

/// The machine's hydraulic state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub axes: [AxisState; 4],
    pub swing_rad: f64,
    pub swing_rate_rad_s: f64,
}

/// What the valves are told to do.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Setpoint {
    pub strokes_m: [f64; 4],
    pub speeds_m_s: [f64; 4],
    pub swing_rad: f64,
    pub swing_rate_rad_s: f64,
    /// False: valves closed, the machine holds.
    pub enabled: bool,
}

/// Steps one axis by `dt` against a load force (N, positive resisting extension), its local
/// servo closing on `target_m` with the feed-forward `ff_m_s`.
pub fn step_axis(
    p: &AxisParams,
    s: &mut AxisState,
    target_m: f64,
    ff_m_s: f64,
    enabled: bool,
    load_n: f64,
    dt: f64,
) {
    let command = servo::spool_command(p, target_m, ff_m_s, s.stroke_m, enabled);
    step_valve(p, s, command, load_n, dt);
}

/// Steps one axis by `dt` with its spool commanded to `command` (−1..1) against a load force.
pub fn step_valve(p: &AxisParams, s: &mut AxisState, command: f64, load_n: f64, dt: f64) {
    // First-order spool lag, exact for a constant command over the step.
    let alpha = 1.0 - (-dt / p.valve_lag_s.max(1e-4)).exp();
    s.spool += (command - s.spool) * alpha;
    let effective = if s.spool.abs() <= p.dead_band {
        0.0
    } else {
        (s.spool - p.dead_band * s.spool.signum()) / (1.0 - p.dead_band)
    };
    let (p_a, p_b, speed) = if effective > 0.0 {
        let p_a = (load_n + p.return_pa * p.area_b_m2) / p.area_a_m2;
        let dp = (p.supply_pa - p_a).max(0.0);
        (
            p_a.min(p.supply_pa),
            p.return_pa,
            effective * p.max_speed_m_s * (dp / p.supply_pa).sqrt(),
        )
    } else if effective < 0.0 {
        let p_b = (-load_n + p.return_pa * p.area_a_m2) / p.area_b_m2;
        let dp = (p.supply_pa - p_b).max(0.0);
        let v_max = p.max_speed_m_s * p.area_a_m2 / p.area_b_m2;
        (
            p.return_pa,
            p_b.min(p.supply_pa),
            effective * v_max * (dp / p.supply_pa).sqrt(),
        )
    } else {
        // Holding: the trapped oil carries the load on one side.
        let p_a = (load_n.max(0.0) + p.return_pa * p.area_b_m2) / p.area_a_m2;
        let p_b = ((-load_n).max(0.0) + p.return_pa * p.area_a_m2) / p.area_b_m2;
        (p_a.min(p.supply_pa), p_b.min(p.supply_pa), 0.0)
    };
    // End cushions: speed into an end falls with the distance left.
    let room = if speed > 0.0 {
        p.stroke_m - s.stroke_m
    } else {
        s.stroke_m
    };
    let cushion = (room / p.cushion_m).clamp(0.05, 1.0);
    let speed = speed * cushion * p.flow_gain;
    s.stroke_m = (s.stroke_m + speed * dt).clamp(0.0, p.stroke_m);
    s.speed_m_s = if s.stroke_m <= 0.0 || s.stroke_m >= p.stroke_m {
        0.0
    } else {
        speed
    };
    s.pressure_a_pa = p_a.max(0.0);
    s.pressure_b_pa = p_b.max(0.0);
}

/// Gravity (and payload) forces on the boom, arm and wrist cylinders at a pose: the torque
/// about each joint, through the cylinder's lever arm (virtual work: F·dL = τ·dθ).
pub fn gravity_loads_n(
    robot: &Robot,
    params: &Params,
    m: &MachineJoints,
    payload_kg: f64,
) -> [f64; 4] {
    let frames = robot.frames_at(m);
    let Ok(levers) = robot.cylinder_lever_arms(m) else {
        return [0.0; 4];
    };
    let origin = |k: usize| frames.chain[k].translation.vector;
    let boom_mid = 0.5 * (origin(1) + origin(2));
    let arm_mid = 0.5 * (origin(2) + origin(3));
    let gripper = frames.base_from_fixed_plate.translation.vector;
    let tip = 0.5 * (origin(4) + frames.base_from_lower_tip.translation.vector);
    let [m_boom, m_arm, m_grip] = params.masses_kg;
    let masses = [
        (boom_mid, m_boom),
        (arm_mid, m_arm),
        (gripper, m_grip),
        (tip, payload_kg),
    ];
    // Horizontal distance in the swing plane, positive outwards: moment that lowers the link.
    let swing = frames.chain[0];
    let reach = |p: nalgebra::Vector3<f64>, about: nalgebra::Vector3<f64>| {
        (swing.inverse_transform_vector(&(p - about))).x
    };
    let torque = |joint: usize, from_mass: usize| {
        masses[from_mass..]
            .iter()
            .map(|(p, mass)| mass * GRAVITY_M_S2 * reach(*p, origin(joint)))
            .sum::<f64>()
    };
    // Joint k's positive rotation raises the outboard links, so gravity torque opposes it.
    let t = [torque(1, 0), torque(2, 1), torque(3, 2)];
    let mut out = [0.0; 4];
    for k in 0..3 {
        if levers[k].abs() > 1e-6 {
            out[k] = t[k] / levers[k];
        }
    }
    out
}

/// Steps the machine by `dt`, its local servos closing on the setpoint.
pub fn step(params: &Params, state: &mut State, sp: &Setpoint, loads_n: &[f64; 4], dt: f64) {
    let valves = servo::valve_command(params, state, sp);
    step_valves(params, state, &valves, loads_n, dt);
}

/// Steps the machine by `dt` with its valves commanded to `valves` (from a controller of its
/// own, as the onboard one is).
pub fn step_valves(
    params: &Params,
    state: &mut State,
    valves: &ValveCommand,
    loads_n: &[f64; 4],
    dt: f64,
) {
    for (k, (axis, load)) in state.axes.iter_mut().zip(loads_n).enumerate() {
        step_valve(&params.axes[k], axis, valves.spools[k], *load, dt);
    }
    step_swing_drive(&params.swing, state, valves.swing_rate_rad_s, dt);
}

/// Steps the swing drive by `dt`: its servo's rate command through a first-order lag.
pub fn step_swing(s: &SwingParams, state: &mut State, sp: &Setpoint, dt: f64) {
    let rate_cmd = servo::swing_rate_command(
        s,
        sp.swing_rad,
        sp.swing_rate_rad_s,
        state.swing_rad,
        sp.enabled,
    );
    step_swing_drive(s, state, rate_cmd, dt);
}

/// Steps the swing drive by `dt` towards the rate its valve is commanded to, within its stops.
pub fn step_swing_drive(s: &SwingParams, state: &mut State, rate_cmd_rad_s: f64, dt: f64) {
    let rate_cmd = rate_cmd_rad_s * s.flow_gain;
    let alpha = 1.0 - (-dt / s.lag_s.max(1e-4)).exp();
    state.swing_rate_rad_s += (rate_cmd - state.swing_rate_rad_s) * alpha;
    state.swing_rad += state.swing_rate_rad_s * dt;
    if state.swing_rad <= s.lower_rad || state.swing_rad >= s.upper_rad {
        state.swing_rad = state.swing_rad.clamp(s.lower_rad, s.upper_rad);
        state.swing_rate_rad_s = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (Robot, Params, State) {
        let robot = Robot::builtin().unwrap();
        let params = Params::nominal(&robot);
        let mut state = State::default();
        for (a, p) in state.axes.iter_mut().zip(&params.axes) {
            a.stroke_m = 0.5 * p.stroke_m;
        }
        (robot, params, state)
    }

    #[test]
    fn a_step_command_is_tracked_and_the_speed_saturates() {
        let (_, params, mut state) = setup();
        let mut sp = Setpoint {
            enabled: true,
            ..Setpoint::default()
        };
        for (k, a) in state.axes.iter().enumerate() {
            sp.strokes_m[k] = a.stroke_m;
        }
        sp.strokes_m[0] += 0.1;
        let mut peak: f64 = 0.0;
        for _ in 0..3000 {
            step(&params, &mut state, &sp, &[0.0; 4], 0.001);
            peak = peak.max(state.axes[0].speed_m_s);
        }
        assert!(
            (state.axes[0].stroke_m - sp.strokes_m[0]).abs() < 0.002,
            "{}",
            state.axes[0].stroke_m
        );
        assert!(
            peak <= params.axes[0].max_speed_m_s + 1e-9
                && peak > 0.5 * params.axes[0].max_speed_m_s
        );
    }

    #[test]
    fn the_servo_settles_on_its_target_not_a_dead_band_short_of_it() {
        // Without compensation the stroke stops dead band / gain = 0.5 mm short.
        let (_, params, start) = setup();
        for step_m in [0.01, -0.01] {
            let mut state = start;
            let mut sp = Setpoint {
                enabled: true,
                ..Setpoint::default()
            };
            for (k, a) in state.axes.iter().enumerate() {
                sp.strokes_m[k] = a.stroke_m;
            }
            sp.strokes_m[3] += step_m;
            for _ in 0..5000 {
                step(&params, &mut state, &sp, &[0.0; 4], 0.001);
            }
            let short_m = (sp.strokes_m[3] - state.axes[3].stroke_m).abs();
            assert!(
                short_m < servo::COMPENSATION_RAMP_M,
                "{short_m} m short after {step_m} m"
            );
        }
    }

    #[test]
    fn retracting_is_faster_by_the_area_ratio_and_load_shows_in_pressure() {
        let (_, params, mut state) = setup();
        let mut sp = Setpoint {
            enabled: true,
            ..Setpoint::default()
        };
        sp.speeds_m_s[1] = -10.0; // saturate the spool
        sp.strokes_m[1] = state.axes[1].stroke_m;
        for _ in 0..200 {
            step(&params, &mut state, &sp, &[0.0; 4], 0.001);
            sp.strokes_m[1] = state.axes[1].stroke_m;
        }
        let ratio = params.axes[1].area_a_m2 / params.axes[1].area_b_m2;
        assert!(
            (-state.axes[1].speed_m_s / params.axes[1].max_speed_m_s - ratio).abs() < 0.05 * ratio
        );
        // Holding 5 kN on the boom cylinder: cap-end pressure carries it.
        let hold = Setpoint {
            enabled: false,
            ..Setpoint::default()
        };
        for _ in 0..500 {
            step(&params, &mut state, &hold, &[5000.0, 0.0, 0.0, 0.0], 0.001);
        }
        let expected = (5000.0 + params.axes[0].return_pa * params.axes[0].area_b_m2)
            / params.axes[0].area_a_m2;
        assert!((state.axes[0].pressure_a_pa - expected).abs() < 1.0);
    }

    #[test]
    fn disabled_valves_hold_and_gravity_loads_the_boom() {
        let (robot, params, mut state) = setup();
        let before = state;
        let hold = Setpoint {
            enabled: false,
            strokes_m: [0.3; 4],
            ..Setpoint::default()
        };
        for _ in 0..500 {
            step(&params, &mut state, &hold, &[3000.0; 4], 0.001);
        }
        for (a, b) in state.axes.iter().zip(before.axes) {
            assert!((a.stroke_m - b.stroke_m).abs() < 1e-12);
        }
        let m = robot
            .joints_from_actuators(&kinematics::ActuatorPositions {
                swing_rad: 0.0,
                strokes_m: core::array::from_fn(|k| state.axes[k].stroke_m),
            })
            .unwrap();
        let empty = gravity_loads_n(&robot, &params, &m, 0.0);
        let loaded = gravity_loads_n(&robot, &params, &m, 2.9);
        assert!(empty[0].abs() > 100.0, "boom carries the arm: {empty:?}");
        assert!((loaded[0] - empty[0]).abs() > 1.0, "payload shows");
    }
}
