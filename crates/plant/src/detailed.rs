//! The detailed machine (`--plant detailed`): a stand-in for a real machine whose structure
//! differs from the nominal model the predictor runs, so that the predictor is judged against
//! what it does not know.
//!
//! What it adds to the nominal model, per the robot description's `[detailed_plant]`:
//! - one pump whose flow every cylinder and the swing motor share: when their demands add up to
//!   more than it gives, every axis slows in proportion (a demanding axis slows the others);
//! - second-order spools with a hysteresis band in place of the first-order lag;
//! - oil and hose compliance: the piston follows the valve's flow through a spring and damper
//!   against its reflected mass, so it lags, and overshoots a little;
//! - seal friction: Coulomb, viscous and stiction (a stopped piston stays put until the oil
//!   pushes harder than the break-away force);
//! - a relief valve below the supply: no chamber rises above it, and the flow sees less pressure;
//! - a swing driven by a torque-limited motor against an inertia that grows with the payload.
//!
//! The machine's local servo laws (spool command from the stroke error and the feed-forward)
//! are the controller's (`servo`), the same as in the nominal model.

use kinematics::DetailedPlantDescription;

use crate::servo::{self, ValveCommand};
use crate::{AxisParams, Params, Setpoint, State};

/// Sub-steps per call: the oil spring rings at several hertz and the spools faster.
const SUBSTEPS: usize = 4;
/// Below this the piston counts as stopped (stiction holds it).
const STICK_SPEED_M_S: f64 = 1e-5;

/// One axis's state beyond what the nominal model has.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct AxisInner {
    /// Spool velocity, travel fractions per second.
    spool_rate: f64,
    /// The command after the hysteresis band.
    held_command: f64,
    /// Oil compressed between the valve's flow and the piston, as piston travel.
    compression_m: f64,
}

/// The detailed machine: the (perturbed) nominal parameters plus what the model leaves out.
#[derive(Clone, Debug)]
pub struct DetailedMachine {
    pub params: Params,
    pub extra: DetailedPlantDescription,
    inner: [AxisInner; 4],
    /// The fraction of its demand the pump gave at the last step (1: all of it).
    pub pump_share: f64,
}

/// What the flow stage of an axis worked out for one sub-step.
struct Flow {
    /// The piston speed the valve's flow would give.
    speed_m_s: f64,
    /// Oil it takes from the pump.
    demand_m3_s: f64,
    pressure_a_pa: f64,
    pressure_b_pa: f64,
}

impl DetailedMachine {
    pub fn new(params: Params, extra: DetailedPlantDescription) -> Self {
        Self {
            params,
            extra,
            inner: [AxisInner::default(); 4],
            pump_share: 1.0,
        }
    }

    /// Steps the machine by `dt` against the gravity loads, with `payload_kg` held
    /// `payload_reach_m` from the swing axis, its local servos closing on the setpoint at
    /// every sub-step.
    pub fn step(
        &mut self,
        state: &mut State,
        sp: &Setpoint,
        loads_n: &[f64; 4],
        payload_kg: f64,
        payload_reach_m: f64,
        dt: f64,
    ) {
        let h = dt / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            let valves = servo::valve_command(&self.params, state, sp);
            self.substep(state, &valves, loads_n, payload_kg, payload_reach_m, h);
        }
    }

    /// Steps the machine by `dt` with its valves held at `valves` (from a controller of its
    /// own, as the onboard one is), as [`DetailedMachine::step`] otherwise.
    pub fn step_valves(
        &mut self,
        state: &mut State,
        valves: &ValveCommand,
        loads_n: &[f64; 4],
        payload_kg: f64,
        payload_reach_m: f64,
        dt: f64,
    ) {
        let h = dt / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            self.substep(state, valves, loads_n, payload_kg, payload_reach_m, h);
        }
    }

    fn substep(
        &mut self,
        state: &mut State,
        valves: &ValveCommand,
        loads_n: &[f64; 4],
        payload_kg: f64,
        payload_reach_m: f64,
        h: f64,
    ) {
        let mut flows: [Flow; 4] = core::array::from_fn(|k| {
            let p = self.params.axes[k];
            self.spool(k, valves.spools[k], &mut state.axes[k].spool, h);
            self.flow(&p, state.axes[k].spool, state.axes[k].speed_m_s, loads_n[k])
        });
        let swing_rate_cmd = valves.swing_rate_rad_s;
        let swing_demand = self.extra.swing_flow_m3_s * swing_rate_cmd.abs()
            / self.params.swing.max_speed_rad_s.max(1e-9);
        let total: f64 = flows.iter().map(|f| f.demand_m3_s).sum::<f64>() + swing_demand;
        self.pump_share = if total > self.extra.pump_flow_m3_s {
            self.extra.pump_flow_m3_s / total
        } else {
            1.0
        };
        for (k, f) in flows.iter_mut().enumerate() {
            f.speed_m_s *= self.pump_share;
            let p = self.params.axes[k];
            self.piston(k, &p, &mut state.axes[k], f, h);
        }
        self.swing(
            state,
            swing_rate_cmd * self.pump_share,
            payload_kg,
            payload_reach_m,
            h,
        );
    }

    /// The spool: hysteresis on the command, then a second-order response, within its travel.
    fn spool(&mut self, k: usize, command: f64, spool: &mut f64, h: f64) {
        let inner = &mut self.inner[k];
        let half_band = 0.5 * self.extra.spool_hysteresis;
        inner.held_command = inner
            .held_command
            .clamp(command - half_band, command + half_band);
        let w = 2.0 * core::f64::consts::PI * self.extra.spool_natural_hz;
        let accel = w * w * (inner.held_command - *spool)
            - 2.0 * self.extra.spool_damping * w * inner.spool_rate;
        inner.spool_rate += accel * h;
        *spool += inner.spool_rate * h;
        if spool.abs() > 1.0 {
            *spool = spool.clamp(-1.0, 1.0);
            inner.spool_rate = 0.0;
        }
    }

    /// The metering edge: the speed its flow would give against the load and the seals'
    /// friction, with the pressure the relief valve leaves.
    fn flow(&self, p: &AxisParams, spool: f64, speed_m_s: f64, load_n: f64) -> Flow {
        let e = &self.extra;
        let effective = if spool.abs() <= p.dead_band {
            0.0
        } else {
            (spool - p.dead_band * spool.signum()) / (1.0 - p.dead_band)
        };
        // The seals resist the motion (or, stopped, the way the spool pushes).
        let way = if speed_m_s.abs() > STICK_SPEED_M_S {
            speed_m_s.signum()
        } else {
            effective.signum()
        };
        let friction_n = way
            * (e.coulomb_friction_pa * p.area_a_m2
                + e.viscous_friction_pa_s_m * p.area_a_m2 * speed_m_s.abs());
        let supply = p.supply_pa.min(e.relief_pa);
        let relief = |pa: f64| pa.clamp(0.0, e.relief_pa);
        if effective > 0.0 {
            let p_a = (load_n + friction_n + p.return_pa * p.area_b_m2) / p.area_a_m2;
            let dp = (supply - p_a).max(0.0);
            let v = effective * p.max_speed_m_s * (dp / p.supply_pa).sqrt();
            Flow {
                speed_m_s: v,
                demand_m3_s: v * p.area_a_m2,
                pressure_a_pa: relief(p_a),
                pressure_b_pa: p.return_pa,
            }
        } else if effective < 0.0 {
            let p_b = (-load_n - friction_n + p.return_pa * p.area_a_m2) / p.area_b_m2;
            let dp = (supply - p_b).max(0.0);
            let v_max = p.max_speed_m_s * p.area_a_m2 / p.area_b_m2;
            let v = effective * v_max * (dp / p.supply_pa).sqrt();
            Flow {
                speed_m_s: v,
                demand_m3_s: -v * p.area_b_m2,
                pressure_a_pa: p.return_pa,
                pressure_b_pa: relief(p_b),
            }
        } else {
            let p_a = (load_n.max(0.0) + p.return_pa * p.area_b_m2) / p.area_a_m2;
            let p_b = ((-load_n).max(0.0) + p.return_pa * p.area_a_m2) / p.area_b_m2;
            Flow {
                speed_m_s: 0.0,
                demand_m3_s: 0.0,
                pressure_a_pa: relief(p_a),
                pressure_b_pa: relief(p_b),
            }
        }
    }

    /// The piston behind the oil spring: compression builds from the flow it does not yet
    /// follow, pushes the reflected mass against the seals, and a stopped piston breaks away
    /// only past the stiction force.
    fn piston(&mut self, k: usize, p: &AxisParams, s: &mut crate::AxisState, f: &Flow, h: f64) {
        let e = &self.extra;
        let inner = &mut self.inner[k];
        let mass = e.reflected_mass_kg[k];
        let w = 2.0 * core::f64::consts::PI * e.hydraulic_natural_hz;
        let stiffness = mass * w * w;
        let damping = 2.0 * e.hydraulic_damping * mass * w;
        inner.compression_m += (f.speed_m_s - s.speed_m_s) * h;
        let drive_n = stiffness * inner.compression_m + damping * (f.speed_m_s - s.speed_m_s);
        let coulomb_n = e.coulomb_friction_pa * p.area_a_m2;
        let stopped = s.speed_m_s.abs() <= STICK_SPEED_M_S;
        let mut v = if stopped && drive_n.abs() <= e.stiction_pa * p.area_a_m2 {
            0.0
        } else {
            let way = if stopped {
                drive_n.signum()
            } else {
                s.speed_m_s.signum()
            };
            let friction_n =
                way * coulomb_n + e.viscous_friction_pa_s_m * p.area_a_m2 * s.speed_m_s;
            let next = s.speed_m_s + (drive_n - friction_n) / mass * h;
            // Friction stops a piston; it never turns it round.
            if !stopped && next * s.speed_m_s < 0.0 {
                0.0
            } else {
                next
            }
        };
        // End cushions, as the nominal machine has them.
        let room = if v > 0.0 {
            p.stroke_m - s.stroke_m
        } else {
            s.stroke_m
        };
        v *= (room / p.cushion_m).clamp(0.05, 1.0);
        s.stroke_m = (s.stroke_m + v * h).clamp(0.0, p.stroke_m);
        if s.stroke_m <= 0.0 || s.stroke_m >= p.stroke_m {
            v = 0.0;
            inner.compression_m = 0.0;
        }
        s.speed_m_s = v;
        s.pressure_a_pa = f.pressure_a_pa;
        s.pressure_b_pa = f.pressure_b_pa;
    }

    /// The swing: the motor's torque, limited, closes on the rate the valve asks for against
    /// the turntable's inertia and the payload's at its reach.
    fn swing(&mut self, state: &mut State, rate_cmd: f64, payload_kg: f64, reach_m: f64, h: f64) {
        let s = &self.params.swing;
        let e = &self.extra;
        // The motor's rate loop, tuned so that without payload it answers with the swing lag.
        let gain_nm_s = e.swing_inertia_kg_m2 / s.lag_s.max(1e-4);
        let inertia = e.swing_inertia_kg_m2 + payload_kg.max(0.0) * reach_m * reach_m;
        let torque = (gain_nm_s * (rate_cmd - state.swing_rate_rad_s))
            .clamp(-e.swing_torque_nm, e.swing_torque_nm);
        state.swing_rate_rad_s += torque / inertia * h;
        state.swing_rad += state.swing_rate_rad_s * h;
        if state.swing_rad <= s.lower_rad || state.swing_rad >= s.upper_rad {
            state.swing_rad = state.swing_rad.clamp(s.lower_rad, s.upper_rad);
            state.swing_rate_rad_s = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kinematics::Robot;

    fn setup() -> (DetailedMachine, State, Setpoint) {
        let robot = Robot::builtin().unwrap();
        let params = Params::nominal(&robot);
        let machine = DetailedMachine::new(params, robot.description().detailed_plant);
        let mut state = State::default();
        for (a, p) in state.axes.iter_mut().zip(&params.axes) {
            a.stroke_m = 0.5 * p.stroke_m;
        }
        let mut sp = Setpoint {
            enabled: true,
            ..Setpoint::default()
        };
        for (k, a) in state.axes.iter().enumerate() {
            sp.strokes_m[k] = a.stroke_m;
        }
        (machine, state, sp)
    }

    fn run(m: &mut DetailedMachine, s: &mut State, sp: &Setpoint, payload: f64, ms: usize) {
        for _ in 0..ms {
            m.step(s, sp, &[0.0; 4], payload, 1.0, 0.001);
        }
    }

    #[test]
    fn a_step_is_tracked_through_the_oil_spring_and_the_seals() {
        let (mut m, mut s, mut sp) = setup();
        sp.strokes_m[0] += 0.05;
        run(&mut m, &mut s, &sp, 0.0, 3000);
        // Stiction and the servo's finite gain leave a small error, never a runaway.
        assert!(
            (s.axes[0].stroke_m - sp.strokes_m[0]).abs() < 0.003,
            "{:?}",
            s.axes[0]
        );
        assert!(s.axes[0].speed_m_s.abs() < 1e-3);
    }

    #[test]
    fn one_demanding_axis_slows_the_others() {
        let (mut alone, mut s1, mut sp1) = setup();
        sp1.speeds_m_s[1] = 0.1;
        sp1.strokes_m[1] += 0.02;
        let (mut shared, mut s2, mut sp2) = (alone.clone(), s1, sp1);
        sp2.speeds_m_s[0] = 0.15;
        sp2.strokes_m[0] += 0.03;
        sp2.speeds_m_s[2] = 0.12;
        sp2.strokes_m[2] += 0.024;
        run(&mut alone, &mut s1, &sp1, 0.0, 150);
        run(&mut shared, &mut s2, &sp2, 0.0, 150);
        assert!(shared.pump_share < 1.0 && alone.pump_share >= 1.0);
        assert!(
            s2.axes[1].speed_m_s < 0.9 * s1.axes[1].speed_m_s,
            "{} vs {}",
            s2.axes[1].speed_m_s,
            s1.axes[1].speed_m_s
        );
    }

    #[test]
    fn a_stopped_piston_holds_until_the_oil_breaks_it_away() {
        let (mut m, mut s, mut sp) = setup();
        // A small error: the spool barely opens, and the seals hold the piston while the oil
        // compresses; then it breaks away and moves.
        sp.strokes_m[0] += 0.001;
        let start = s.axes[0].stroke_m;
        let (mut held_with_pressure, mut moved) = (false, false);
        for _ in 0..500 {
            m.step(&mut s, &sp, &[0.0; 4], 0.0, 1.0, 0.001);
            held_with_pressure |= s.axes[0].speed_m_s == 0.0 && m.inner[0].compression_m > 1e-6;
            moved |= s.axes[0].stroke_m > start + 1e-4;
        }
        assert!(held_with_pressure && moved, "{:?}", s.axes[0]);
    }

    #[test]
    fn a_payload_makes_the_swing_slower_to_answer() {
        let (mut light, mut s1, mut sp) = setup();
        sp.swing_rate_rad_s = 0.3;
        sp.swing_rad = 0.5;
        let (mut heavy, mut s2) = (light.clone(), s1);
        for _ in 0..100 {
            light.step(&mut s1, &sp, &[0.0; 4], 0.0, 1.0, 0.001);
            heavy.step(&mut s2, &sp, &[0.0; 4], 10.0, 1.0, 0.001);
        }
        assert!(s2.swing_rate_rad_s < 0.8 * s1.swing_rate_rad_s);
    }

    #[test]
    fn no_chamber_rises_above_the_relief_valve() {
        let (mut m, mut s, mut sp) = setup();
        sp.strokes_m[0] += 0.05;
        for _ in 0..200 {
            m.step(&mut s, &sp, &[40_000.0, 0.0, 0.0, 0.0], 0.0, 1.0, 0.001);
            assert!(s.axes[0].pressure_a_pa <= m.extra.relief_pa);
        }
    }
}
