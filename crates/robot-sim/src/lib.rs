//! The simulated machine controller: servo hydraulics behind the robot's own rules — command
//! validation, a watchdog, a latched e-stop — producing noisy, quantised telemetry. The
//! `robot-sim` process runs it behind a real transport; `eval-predictor` runs it in-process.

pub mod process;

use kinematics::{ActuatorPositions, MachineJoints, Robot};
use serde::Serialize;
use wire::protocol::{
    self, Command, CylinderState, Message, Telemetry, command_flags, status_flags,
};

use plant::{DetailedMachine, Params, PlantKind, Setpoint, State};

/// Physics step.
pub const STEP_US: u64 = 1000;

/// What the simulator did, printed as JSON when the process stops.
#[derive(Debug, Default, Serialize)]
pub struct SimSummary {
    pub commands: u64,
    pub rejected_commands: u64,
    pub telemetry: u64,
    pub watchdog_trips: u64,
    pub estops: u64,
    /// Telemetry frames the link refused (a stalled device, a vanished peer): dropped.
    pub send_errors: u64,
    /// Reads that failed (an unplugged device): retried.
    pub receive_errors: u64,
    /// Ground-truth samples that could not be written or queued.
    pub truth_write_errors: u64,
    pub link: wire::LinkStats,
}

/// The machine and its controller.
#[derive(Debug)]
pub struct SimRobot {
    pub robot: Robot,
    pub params: Params,
    pub state: State,
    /// The detailed machine's own state, when it is the detailed one.
    detailed: Option<DetailedMachine>,
    setpoint: Setpoint,
    last_command: Option<(Command, u64)>,
    last_valid_us: Option<u64>,
    estop_latched: bool,
    watchdog_tripped: bool,
    faults: u16,
    watchdog_us: u64,
    pub payload_kg: f64,
    pub noise: f64,
    seq: u32,
    pub summary: SimSummary,
}

impl SimRobot {
    /// The machine of `kind` at its home pose, valves closed: the detailed one adds the robot
    /// description's `[detailed_plant]` to `params`.
    pub fn with_plant(robot: Robot, params: Params, kind: PlantKind, watchdog_us: u64) -> Self {
        let mut sim = Self::new(robot, params, watchdog_us);
        if kind == PlantKind::Detailed {
            let extra = sim.robot.description().detailed_plant;
            sim.detailed = Some(DetailedMachine::new(params, extra));
        }
        sim
    }

    /// A machine of the nominal model's structure at its home pose, valves closed.
    pub fn new(robot: Robot, params: Params, watchdog_us: u64) -> Self {
        let start = robot.actuators(&robot.home()).unwrap_or_default();
        let mut state = State {
            swing_rad: start.swing_rad,
            ..State::default()
        };
        for (axis, s) in state.axes.iter_mut().zip(start.strokes_m) {
            axis.stroke_m = s;
        }
        Self {
            setpoint: Setpoint {
                strokes_m: start.strokes_m,
                swing_rad: start.swing_rad,
                ..Setpoint::default()
            },
            robot,
            params,
            state,
            detailed: None,
            last_command: None,
            last_valid_us: None,
            estop_latched: false,
            watchdog_tripped: true,
            faults: 0,
            watchdog_us,
            payload_kg: 0.0,
            noise: 1.0,
            seq: 0,
            summary: SimSummary::default(),
        }
    }

    pub fn joints(&self) -> Option<MachineJoints> {
        self.robot
            .joints_from_actuators(&ActuatorPositions {
                swing_rad: self.state.swing_rad,
                strokes_m: core::array::from_fn(|k| self.state.axes[k].stroke_m),
            })
            .ok()
    }

    fn valid(&self, c: &Command) -> bool {
        let swing = self.robot.limits()[0];
        let strokes_ok = c
            .cylinders
            .iter()
            .zip(self.robot.cylinder_bodies())
            .all(|(t, b)| {
                (0.0..=b.stroke_m as f32).contains(&t.stroke_m)
                    && t.speed_m_s.abs() <= 10.0 * b.max_speed_m_s as f32
            });
        strokes_ok
            && swing.contains(f64::from(c.swing_target_rad))
            && c.swing_rate_rad_s.abs() < 10.0
    }

    pub fn on_message(&mut self, m: Message, now: u64) {
        match m {
            Message::Command(c) => {
                if c.flags & command_flags::ESTOP != 0 && !self.estop_latched {
                    self.estop_latched = true;
                    self.summary.estops += 1;
                }
                if !self.valid(&c) {
                    self.summary.rejected_commands += 1;
                    self.faults |= protocol::fault_flags::BAD_COMMAND;
                    return;
                }
                self.summary.commands += 1;
                self.faults &= !protocol::fault_flags::BAD_COMMAND;
                if c.flags & command_flags::ESTOP_RESET != 0
                    && c.flags & (command_flags::ESTOP | command_flags::ENABLE) == 0
                {
                    self.estop_latched = false;
                }
                self.last_command = Some((c, now));
                self.last_valid_us = Some(now);
                self.watchdog_tripped = false;
                self.setpoint = plant::convert::setpoint_from_command(&c);
            }
            Message::EStop(_) => {
                if !self.estop_latched {
                    self.summary.estops += 1;
                }
                self.estop_latched = true;
            }
            Message::Heartbeat(_) | Message::Telemetry(_) => {}
        }
    }

    /// One physics step ending at `now`.
    pub fn step(&mut self, now: u64) {
        if !self.watchdog_tripped
            && self
                .last_valid_us
                .is_none_or(|t| now.saturating_sub(t) > self.watchdog_us)
        {
            self.watchdog_tripped = true;
            if self.last_valid_us.is_some() {
                self.summary.watchdog_trips += 1;
            }
        }
        let mut sp = self.setpoint;
        sp.enabled = sp.enabled && !self.estop_latched && !self.watchdog_tripped;
        let joints = self.joints();
        let loads = joints
            .map(|m| plant::gravity_loads_n(&self.robot, &self.params, &m, self.payload_kg))
            .unwrap_or([0.0; 4]);
        let dt = STEP_US as f64 * 1e-6;
        match &mut self.detailed {
            None => plant::step(&self.params, &mut self.state, &sp, &loads, dt),
            Some(d) => {
                // The payload's reach from the swing axis sets what it adds to the inertia.
                let reach_m = joints.map_or(0.0, |m| {
                    let tip = self.robot.base_from_upper_tip(&m).translation.vector;
                    tip.x.hypot(tip.y)
                });
                d.step(&mut self.state, &sp, &loads, self.payload_kg, reach_m, dt);
            }
        }
    }

    /// Which machine this is.
    pub fn plant(&self) -> PlantKind {
        if self.detailed.is_some() {
            PlantKind::Detailed
        } else {
            PlantKind::Nominal
        }
    }

    pub fn status(&self) -> u16 {
        let mut s = 0;
        if self.setpoint.enabled && !self.estop_latched && !self.watchdog_tripped {
            s |= status_flags::ENABLED;
        }
        if self.estop_latched {
            s |= status_flags::ESTOP_LATCHED;
        }
        if self.watchdog_tripped {
            s |= status_flags::WATCHDOG_TRIPPED;
        }
        let at_end = self
            .state
            .axes
            .iter()
            .zip(&self.params.axes)
            .any(|(a, p)| a.stroke_m < p.cushion_m || a.stroke_m > p.stroke_m - p.cushion_m);
        if at_end {
            s |= status_flags::END_STOP;
        }
        s
    }

    /// A telemetry sample at `now`, with sensor noise and quantisation.
    pub fn telemetry(&mut self, now: u64, rng: &mut impl rand::Rng) -> Telemetry {
        let noise = self.noise;
        let c = self.robot.description().controller;
        let mut sample = |sigma: f64, quantum: f64, v: f64| {
            let n = sigma * noise * (2.0 * rng.random::<f64>() - 1.0) * 3f64.sqrt();
            (((v + n) / quantum).round() * quantum) as f32
        };
        let cylinders: [CylinderState; 4] = core::array::from_fn(|k| {
            let s = self.state.axes[k];
            let (pn, pr) = (c.pressure_noise_pa, c.pressure_resolution_pa);
            CylinderState {
                stroke_m: sample(c.stroke_noise_m, c.stroke_resolution_m, s.stroke_m),
                speed_m_s: sample(c.speed_noise_m_s, c.speed_resolution_m_s, s.speed_m_s),
                pressure_a_pa: sample(pn, pr, s.pressure_a_pa),
                pressure_b_pa: sample(pn, pr, s.pressure_b_pa),
            }
        });
        let (last_seq, last_send, last_recv) = self
            .last_command
            .map(|(c, t)| (c.seq, c.send_time_us, t))
            .unwrap_or((0, 0, 0));
        let tel = Telemetry {
            seq: self.seq,
            robot_time_us: now,
            last_command_seq: last_seq,
            last_command_send_time_us: last_send,
            last_command_receive_time_us: last_recv,
            status: self.status(),
            faults: self.faults,
            swing_rad: sample(
                c.swing_noise_rad,
                c.swing_resolution_rad,
                self.state.swing_rad,
            ),
            swing_rate_rad_s: sample(
                c.swing_rate_noise_rad_s,
                c.swing_rate_resolution_rad_s,
                self.state.swing_rate_rad_s,
            ),
            cylinders,
        };
        self.seq = self.seq.wrapping_add(1);
        self.summary.telemetry += 1;
        tel
    }

    /// The true upper fingertip position, when the strokes map to a pose.
    pub fn tip_m(&self) -> Option<nalgebra::Vector3<f64>> {
        self.joints()
            .map(|m| self.robot.base_from_upper_tip(&m).translation.vector)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng as _;

    #[test]
    fn watchdog_trips_without_commands_and_estop_latches_until_reset() {
        let robot = Robot::builtin().unwrap();
        let params = Params::nominal(&robot);
        let mut sim = SimRobot::new(robot, params, 200_000);
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut cmd = Command {
            seq: 1,
            flags: command_flags::ENABLE,
            ..Command::default()
        };
        for (t, s) in cmd.cylinders.iter_mut().zip(sim.setpoint.strokes_m) {
            t.stroke_m = s as f32;
        }
        cmd.swing_target_rad = sim.state.swing_rad as f32;
        sim.on_message(Message::Command(cmd), 0);
        sim.step(1000);
        assert!(sim.telemetry(1000, &mut rng).status & status_flags::ENABLED != 0);
        sim.step(201_001);
        assert!(sim.telemetry(201_001, &mut rng).status & status_flags::WATCHDOG_TRIPPED != 0);
        // E-stop latches; a plain command does not clear it; a reset without enable does.
        sim.on_message(Message::EStop(protocol::EStop::default()), 202_000);
        sim.on_message(Message::Command(cmd), 203_000);
        sim.step(204_000);
        assert!(
            sim.status() & status_flags::ESTOP_LATCHED != 0
                && sim.status() & status_flags::ENABLED == 0
        );
        let reset = Command {
            flags: command_flags::ESTOP_RESET,
            ..cmd
        };
        sim.on_message(Message::Command(reset), 205_000);
        assert!(sim.status() & status_flags::ESTOP_LATCHED == 0);
    }
}
