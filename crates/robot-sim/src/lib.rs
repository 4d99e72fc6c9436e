//! The simulated robot: the onboard controller (`onboard`, the same one a real machine runs)
//! with the machine simulated in process — servo hydraulics behind its drives, sensors with
//! noise and quantisation. The `robot-sim` process runs it behind a real transport;
//! `eval-predictor` runs it in-process.

pub mod bus_machine;
pub mod chain_process;
pub mod devices_process;
mod machine_link;
pub mod memory_bus;
pub mod nodes;
pub mod process;
pub mod site;

use kinematics::{ActuatorPositions, MachineJoints, Robot};
use onboard::{Controller, ControllerCounts, Devices, DriveMode, Sensed};
use serde::Serialize;
use wire::protocol::{Message, Telemetry};

use plant::{DetailedMachine, Params, PlantKind, State, ValveCommand};

/// Physics step, and the controller's tick in process.
pub const STEP_US: u64 = 1000;

/// What the simulator did, printed as JSON when the process stops.
#[derive(Debug, Default, Serialize)]
pub struct SimSummary {
    #[serde(flatten)]
    pub controller: ControllerCounts,
    /// Telemetry frames the link refused (a stalled device, a vanished peer): dropped.
    pub send_errors: u64,
    /// Reads that failed (an unplugged device): retried.
    pub receive_errors: u64,
    /// Ground-truth samples that could not be written or queued.
    pub truth_write_errors: u64,
    pub link: wire::LinkStats,
}

/// The simulated machine's hydraulics behind its drives: what the controller drives in process.
#[derive(Debug)]
pub struct InProcessMachine {
    pub robot: Robot,
    pub params: Params,
    pub state: State,
    /// The detailed machine's own state, when it is the detailed one.
    detailed: Option<DetailedMachine>,
    /// The valves as the controller last set them (closed unless ACTIVE).
    valves: ValveCommand,
    pub payload_kg: f64,
}

impl Devices for InProcessMachine {
    /// The sensors in process read the state exactly; telemetry adds their noise.
    fn sense(&mut self, _now_us: u64) -> Sensed {
        Sensed {
            state: self.state,
            faults: 0,
        }
    }

    fn drive(&mut self, mode: DriveMode, valves: &ValveCommand, _now_us: u64) {
        self.valves = if mode == DriveMode::Active {
            *valves
        } else {
            ValveCommand::default()
        };
    }
}

impl InProcessMachine {
    fn joints(&self) -> Option<MachineJoints> {
        self.robot
            .joints_from_actuators(&ActuatorPositions {
                swing_rad: self.state.swing_rad,
                strokes_m: core::array::from_fn(|k| self.state.axes[k].stroke_m),
            })
            .ok()
    }

    /// One physics step of `dt` with the valves where the controller set them.
    fn step(&mut self, dt: f64) {
        let joints = self.joints();
        let loads = joints
            .map(|m| plant::gravity_loads_n(&self.robot, &self.params, &m, self.payload_kg))
            .unwrap_or([0.0; 4]);
        match &mut self.detailed {
            None => plant::step_valves(&self.params, &mut self.state, &self.valves, &loads, dt),
            Some(d) => {
                // The payload's reach from the swing axis sets what it adds to the inertia.
                let reach_m = joints.map_or(0.0, |m| {
                    let tip = self.robot.base_from_upper_tip(&m).translation.vector;
                    tip.x.hypot(tip.y)
                });
                let valves = self.valves;
                d.step_valves(
                    &mut self.state,
                    &valves,
                    &loads,
                    self.payload_kg,
                    reach_m,
                    dt,
                );
            }
        }
    }
}

/// What the machine's sensors read of `state`: the description's noise (scaled by `noise`)
/// and each sensor's resolution.
pub fn sensor_reading(
    state: &State,
    c: &kinematics::description::ControllerDescription,
    noise: f64,
    rng: &mut impl rand::Rng,
) -> State {
    let mut sample = |sigma: f64, quantum: f64, v: f64| {
        let n = sigma * noise * (2.0 * rng.random::<f64>() - 1.0) * 3f64.sqrt();
        ((v + n) / quantum).round() * quantum
    };
    let mut out = *state;
    for a in &mut out.axes {
        let (pn, pr) = (c.pressure_noise_pa, c.pressure_resolution_pa);
        a.stroke_m = sample(c.stroke_noise_m, c.stroke_resolution_m, a.stroke_m);
        a.speed_m_s = sample(c.speed_noise_m_s, c.speed_resolution_m_s, a.speed_m_s);
        a.pressure_a_pa = sample(pn, pr, a.pressure_a_pa);
        a.pressure_b_pa = sample(pn, pr, a.pressure_b_pa);
    }
    out.swing_rad = sample(c.swing_noise_rad, c.swing_resolution_rad, out.swing_rad);
    out.swing_rate_rad_s = sample(
        c.swing_rate_noise_rad_s,
        c.swing_rate_resolution_rad_s,
        out.swing_rate_rad_s,
    );
    out
}

/// The onboard controller and the machine it drives, in one process.
#[derive(Debug)]
pub struct SimRobot {
    pub machine: InProcessMachine,
    pub controller: Controller,
    /// Scale of the sensor noise in telemetry (1: the description's).
    pub noise: f64,
    /// The process's own counters; the controller's join them when the summary is written.
    pub summary: SimSummary,
}

impl SimRobot {
    /// The machine of `kind` at its home pose, valves closed: the detailed one adds the robot
    /// description's `[detailed_plant]` to `params`.
    pub fn with_plant(robot: Robot, params: Params, kind: PlantKind, watchdog_us: u64) -> Self {
        let mut sim = Self::new(robot, params, watchdog_us);
        if kind == PlantKind::Detailed {
            let extra = sim.machine.robot.description().detailed_plant;
            sim.machine.detailed = Some(DetailedMachine::new(params, extra));
        }
        sim
    }

    /// A machine of the nominal model's structure at its home pose, valves closed; its
    /// controller's servo runs with `params`' gains.
    pub fn new(robot: Robot, params: Params, watchdog_us: u64) -> Self {
        let start = robot.actuators(&robot.home()).unwrap_or_default();
        let mut state = State {
            swing_rad: start.swing_rad,
            ..State::default()
        };
        for (axis, s) in state.axes.iter_mut().zip(start.strokes_m) {
            axis.stroke_m = s;
        }
        let controller = Controller::new(&robot, params, watchdog_us, &state);
        Self {
            machine: InProcessMachine {
                robot,
                params,
                state,
                detailed: None,
                valves: ValveCommand::default(),
                payload_kg: 0.0,
            },
            controller,
            noise: 1.0,
            summary: SimSummary::default(),
        }
    }

    /// The machine's true state.
    pub fn state(&self) -> &State {
        &self.machine.state
    }

    pub fn robot(&self) -> &Robot {
        &self.machine.robot
    }

    pub fn joints(&self) -> Option<MachineJoints> {
        self.machine.joints()
    }

    pub fn on_message(&mut self, m: Message, now: u64) {
        self.controller.on_message(m, now);
    }

    /// One physics step ending at `now`, the controller's tick at its start.
    pub fn step(&mut self, now: u64) {
        self.controller.run(&mut self.machine, now);
        self.machine.step(STEP_US as f64 * 1e-6);
    }

    /// Which machine this is.
    pub fn plant(&self) -> PlantKind {
        if self.machine.detailed.is_some() {
            PlantKind::Detailed
        } else {
            PlantKind::Nominal
        }
    }

    pub fn status(&self) -> u16 {
        self.controller.status(&Sensed {
            state: self.machine.state,
            faults: 0,
        })
    }

    /// A telemetry sample at `now`, with sensor noise and quantisation.
    pub fn telemetry(&mut self, now: u64, rng: &mut impl rand::Rng) -> Telemetry {
        let sensed = self.noisy_sensors(rng);
        self.controller.telemetry(now, &sensed)
    }

    /// What the machine's sensors would report: the true state with the description's noise
    /// (scaled by [`SimRobot::noise`]) and each sensor's resolution.
    fn noisy_sensors(&self, rng: &mut impl rand::Rng) -> Sensed {
        let c = self.machine.robot.description().controller;
        Sensed {
            state: sensor_reading(&self.machine.state, &c, self.noise, rng),
            faults: 0,
        }
    }

    /// The true upper fingertip position, when the strokes map to a pose.
    pub fn tip_m(&self) -> Option<nalgebra::Vector3<f64>> {
        self.joints().map(|m| {
            self.machine
                .robot
                .base_from_upper_tip(&m)
                .translation
                .vector
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng as _;
    use wire::protocol::{self, Command, command_flags, status_flags};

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
        for (t, a) in cmd.cylinders.iter_mut().zip(sim.state().axes) {
            t.stroke_m = a.stroke_m as f32;
        }
        cmd.swing_target_rad = sim.state().swing_rad as f32;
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
