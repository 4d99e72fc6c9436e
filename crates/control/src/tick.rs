//! One control tick, with no IO: telemetry and operator input in, the predictor and safety
//! run, the collision guard checks the predicted state and where the commands take it, and
//! the command for the robot comes
//! out. The daemon's control thread calls it at a fixed rate; benchmarks and tests call it
//! directly with an injected time.

use collision::Scene;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Matrix5, Vector5};
use wire::protocol::{Command, Telemetry, command_flags};

use crate::operator::{Mode, OperatorInput};
use crate::predictor::Predictor;
use crate::safety::{Clearance, Decision, Safety, SafetyConfig};
use crate::telemetry_check::{TelemetryCheck, TelemetryFault, Verdict};
use plant::convert::{command_for, setpoint_for, telemetry_joints};
use plant::{Params, Setpoint, State};

/// The gripper's cylinder in the telemetry (boom, arm, wrist, gripper).
const GRIPPER_CYLINDER: usize = 3;

/// The virtual robot this far from the predicted machine (any joint) has its own clearance
/// check: the commands in flight will take the machine there.
const COMMAND_APART_RAD: f64 = 1e-3;
/// Look-ahead of the collision guard along the requested motion.
const GUARD_LOOKAHEAD_S: f64 = 0.25;

/// What a tick produced.
#[derive(Clone, Copy, Debug, Default)]
pub struct TickOutput {
    pub command: Option<Command>,
    pub decision: Decision,
    pub clearance_m: f64,
    pub grasped: bool,
    /// Finger–brick contacts this tick, and the first grasp or release it brought.
    pub contacts: u32,
    pub grasp_event: Option<collision::GraspEvent>,
    /// What the operator asked for (joint rates), before safety.
    pub requested: [f64; 5],
    /// Each part's clearance at the predicted machine, for the display's cues.
    pub clearances: collision::Clearances,
    /// The mode of the operator input this tick acted on.
    pub mode: Mode,
}

/// The robot a display draws solid and how late it is (s).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Displayed {
    pub robot: Option<MachineJoints>,
    pub lag_s: f64,
}

/// The control loop's state.
#[derive(Debug)]
pub struct ControlCore {
    robot: Robot,
    pub predictor: Predictor,
    pub safety: Safety,
    /// Judges each telemetry sample before it is taken as the machine's state.
    pub telemetry_check: TelemetryCheck,
    scene: Scene,
    /// The virtual robot: the commanded joints, answering the operator at once.
    pub virtual_q: Option<MachineJoints>,
    /// The machine as its latest telemetry shows it, solved once when it arrives.
    delayed_q: Option<MachineJoints>,
    /// When the machine sampled `delayed_q`, on its clock.
    delayed_sampled_us: Option<u64>,
    /// The gripper cylinder's force in the latest telemetry (N), for the joystick's feedback.
    pub grip_force_n: Option<f64>,
    seq: u32,
    /// The last command sent not enabled: a machine's `REARM_NEEDED` in telemetry that had not
    /// seen it yet is news from before the re-arm it asked for.
    last_disabled_seq: u32,
    last_tick_us: Option<u64>,
    pending_input: Option<OperatorInput>,
}

/// Joint rates for a Cartesian request: fingertip velocity (3), pitch rate, opening rate.
fn cartesian_rates(robot: &Robot, q: &MachineJoints, v: &[f64; 5]) -> Option<[f64; 5]> {
    let frames = robot.frames_at(q);
    let j = kinematics::jacobian::upper_tip_machine(&frames.chain, robot.gear_ratio());
    let mut a = Matrix5::zeros();
    for c in 0..5 {
        for r in 0..3 {
            a[(r, c)] = j[(r, c)];
        }
    }
    // Pitch = boom + arm + wrist; opening is its own joint.
    a[(3, 1)] = 1.0;
    a[(3, 2)] = 1.0;
    a[(3, 3)] = 1.0;
    a[(4, 4)] = 1.0;
    // Damped least squares: well-behaved near singular poses.
    let lambda2 = 1e-4;
    let at = a.transpose();
    let x = (at * a + Matrix5::identity() * lambda2)
        .lu()
        .solve(&(at * Vector5::from(*v)))?;
    Some([x[0], x[1], x[2], x[3], x[4]])
}

impl ControlCore {
    pub fn new(
        robot: Robot,
        scene: Scene,
        safety: SafetyConfig,
        nominal_uplink_us: u64,
        start: State,
    ) -> Self {
        let params = Params::nominal(&robot);
        Self {
            predictor: Predictor::new(robot.clone(), params, start, nominal_uplink_us),
            robot,
            telemetry_check: TelemetryCheck::new(safety.telemetry_freeze_s, safety.max_rate_rad_s),
            safety: Safety::new(safety),
            scene,
            virtual_q: None,
            delayed_q: None,
            delayed_sampled_us: None,
            grip_force_n: None,
            seq: 0,
            last_disabled_seq: 0,
            last_tick_us: None,
            pending_input: None,
        }
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The world as the site has it now (registered from depth): the bricks the guard, the
    /// grasp, the display and the recording take from the next tick on. False where a held
    /// brick keeps the count as it is (tried again with the next).
    pub fn set_bricks(&mut self, poses: &[[f64; 4]]) -> bool {
        self.scene.set_bricks(poses)
    }

    /// Takes a telemetry sample that arrived at `now`, if it passes the plausibility check;
    /// returns the fault it showed, if any (a rejected sample feeds neither the predictor nor
    /// the link watchdog).
    pub fn on_telemetry(&mut self, now: u64, t: &Telemetry) -> Option<TelemetryFault> {
        let joints = telemetry_joints(&self.robot, t);
        let verdict = self.telemetry_check.judge(now, t, joints);
        let take = match verdict {
            Verdict::Stale => return None,
            Verdict::Restarted | Verdict::Fault(TelemetryFault::ClockStep) => {
                self.predictor.restart_delays();
                verdict == Verdict::Restarted
            }
            Verdict::Take => true,
            Verdict::Fault(_) => false,
        };
        self.safety
            .set_telemetry_fault(self.telemetry_check.fault().is_some());
        if take {
            let seen_release = t.last_command_seq.wrapping_sub(self.last_disabled_seq) < 1 << 31;
            self.safety.set_machine_rearm(
                t.status & wire::protocol::status_flags::REARM_NEEDED != 0 && seen_release,
            );
            self.predictor.on_telemetry(now, t);
            self.safety.on_telemetry(now);
            self.delayed_q = joints;
            self.delayed_sampled_us = Some(t.robot_time_us);
            let g = &self.robot.description().cylinders.gripper;
            self.grip_force_n = Some(crate::feedback::cylinder_force_n(
                &t.cylinders[GRIPPER_CYLINDER],
                g.bore_m,
                g.rod_diameter_m,
            ));
        }
        match verdict {
            Verdict::Fault(f) => Some(f),
            _ => None,
        }
    }

    pub fn on_input(&mut self, now: u64, i: OperatorInput) {
        if self.safety.on_input(now, i) {
            self.pending_input = Some(i);
        }
    }

    /// The delayed real robot, as its latest telemetry shows it.
    pub fn delayed_q(&self) -> Option<MachineJoints> {
        self.delayed_q
    }

    /// When the machine sampled [`Self::delayed_q`], on its clock.
    pub fn delayed_sampled_us(&self) -> Option<u64> {
        self.delayed_sampled_us
    }

    /// What the operator's display shows: the virtual robot, which answers at once, or the
    /// delayed machine, with the link's round trip as the HUD gives it.
    pub fn displayed(&self, virtual_robot: bool) -> Displayed {
        if virtual_robot {
            Displayed {
                robot: self.virtual_q,
                lag_s: 0.0,
            }
        } else {
            Displayed {
                robot: self.delayed_q,
                lag_s: self.predictor.round_trip_s(),
            }
        }
    }

    fn frames_at(&self, q: &MachineJoints) -> kinematics::RobotFrames {
        self.robot.frames_at(q)
    }

    /// One tick at daemon time `now`.
    pub fn tick(&mut self, now: u64) -> TickOutput {
        let dt = self
            .last_tick_us
            .map_or(0.002, |t| (now.saturating_sub(t)) as f64 * 1e-6)
            .clamp(1e-4, 0.05);
        self.last_tick_us = Some(now);
        self.predictor.advance(now);
        let (_, recovered) = self.safety.link_ok(now);
        let predicted = self.predictor.predicted_joints();
        // Start from, and after a link outage return to, where the machine is predicted to be.
        if (self.virtual_q.is_none() || recovered) && self.predictor.is_anchored() {
            self.virtual_q = predicted;
        }
        let anchored = self.virtual_q.is_some();
        let q = self.virtual_q.unwrap_or_default();
        let input = self.pending_input.unwrap_or_default();
        let requested = match input.mode {
            Mode::Joint => input.rates,
            Mode::Cartesian => cartesian_rates(&self.robot, &q, &input.rates).unwrap_or([0.0; 5]),
        };
        // Before the first telemetry there is no pose to look at; safety holds anyway.
        let seen = if anchored {
            self.look(&q, predicted.unwrap_or(q), &requested)
        } else {
            Seen::default()
        };
        let limits = *self.robot.limits();
        let decision = self.safety.filter(
            now,
            dt,
            &q.to_array(),
            requested,
            &limits,
            &seen.clearance,
            anchored,
        );
        let mut out = TickOutput {
            decision,
            clearance_m: seen
                .clearance
                .surface_now_m
                .min(seen.clearance.machine_now_m),
            grasped: seen.grasped,
            contacts: seen.contacts,
            grasp_event: seen.grasp_event,
            requested,
            clearances: seen.clearances,
            mode: input.mode,
            ..TickOutput::default()
        };
        if anchored {
            out.command = self.command(now, dt, &q, &decision, &limits);
        }
        out
    }

    /// The collision guard looks at the predicted machine (the scene's one real update this
    /// tick: contacts and grasps), at the virtual robot, where the commands already in flight
    /// take the machine whatever is asked now, and on from there along the request
    /// (clearances only). Looking at the predicted machine alone, the guard was blind to the
    /// last uplink delay of motion: at a second's delay the commands drove the fingers onto
    /// the surface before it saw them near it.
    fn look(&mut self, q: &MachineJoints, base: MachineJoints, requested: &[f64; 5]) -> Seen {
        let ahead = MachineJoints::from_array(core::array::from_fn(|k| {
            q.to_array()[k] + requested[k] * GUARD_LOOKAHEAD_S
        }));
        // Standing still, ahead is here: half the tick's collision work saved.
        let moving = requested.iter().any(|r| *r != 0.0);
        let ahead_c = moving.then(|| self.scene.clearances_at(&self.frames_at(&ahead)));
        // Where the commands in flight take the machine, when that is not where it is.
        let apart = q
            .to_array()
            .iter()
            .zip(base.to_array())
            .any(|(a, b)| (a - b).abs() > COMMAND_APART_RAD);
        let command_c = (moving && apart).then(|| self.scene.clearances_at(&self.frames_at(q)));
        let report = self.scene.update(&self.frames_at(&base), base.opening_rad);
        let now_c = report.clearances;
        let ahead_c = ahead_c.unwrap_or(now_c);
        let commanded = command_c.unwrap_or(now_c);
        Seen {
            clearance: Clearance {
                surface_now_m: now_c.surface_m().min(commanded.surface_m()),
                surface_ahead_m: ahead_c.surface_m(),
                machine_now_m: now_c.machine_m().min(commanded.machine_m()),
                machine_ahead_m: ahead_c.machine_m(),
            },
            clearances: now_c,
            grasped: report.grasped.is_some(),
            contacts: report.contacts.len() as u32,
            grasp_event: report.events.first().copied(),
        }
    }

    /// The virtual robot moved at the decided rates within its limits, and the command that
    /// takes the machine there; a setpoint outside the strokes is never sent: the last good
    /// one is held instead.
    fn command(
        &mut self,
        now: u64,
        dt: f64,
        q: &MachineJoints,
        decision: &Decision,
        limits: &[kinematics::robot::Range; 5],
    ) -> Option<Command> {
        let mut next = q.to_array();
        for k in 0..5 {
            next[k] = (next[k] + decision.rates[k] * dt).clamp(limits[k].lower, limits[k].upper);
        }
        let nq = MachineJoints::from_array(next);
        let rates = MachineJoints::from_array(decision.rates);
        let sp = match setpoint_for(&self.robot, &nq, &rates) {
            Some(sp) => {
                self.virtual_q = Some(nq);
                sp
            }
            None => setpoint_for(&self.robot, q, &MachineJoints::default())?,
        };
        let sp = Setpoint {
            enabled: decision.enable,
            ..sp
        };
        self.seq = self.seq.wrapping_add(1);
        if !sp.enabled {
            self.last_disabled_seq = self.seq;
        }
        let mut c = command_for(self.seq, now, &sp);
        if decision.estop {
            c.flags = command_flags::ESTOP;
        } else if decision.reset {
            c.flags = command_flags::ESTOP_RESET;
        }
        self.predictor.on_command_sent(self.seq, now, sp);
        Some(c)
    }
}

/// What the collision guard saw this tick.
struct Seen {
    clearance: Clearance,
    clearances: collision::Clearances,
    grasped: bool,
    contacts: u32,
    grasp_event: Option<collision::GraspEvent>,
}

impl Default for Seen {
    /// Nothing seen (no pose yet): nothing near.
    fn default() -> Self {
        Self {
            clearance: Clearance::default(),
            clearances: collision::Clearances::FAR,
            grasped: false,
            contacts: 0,
            grasp_event: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng as _;
    use robot_sim::SimRobot;
    use wire::protocol::status_flags;

    /// A control core against an in-process simulated robot with no delay.
    fn rig() -> (ControlCore, SimRobot) {
        let robot = Robot::builtin().unwrap();
        let sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
        let scene = Scene::generated(&robot).unwrap();
        let core = ControlCore::new(robot, scene, SafetyConfig::default(), 0, *sim.state());
        (core, sim)
    }

    fn run(
        core: &mut ControlCore,
        sim: &mut SimRobot,
        from_us: u64,
        to_us: u64,
        input: impl Fn(u64) -> Option<OperatorInput>,
    ) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut t = from_us;
        while t < to_us {
            t += 1000;
            sim.step(t);
            if t.is_multiple_of(10_000) {
                let tel = sim.telemetry(t, &mut rng);
                core.on_telemetry(t, &tel);
            }
            if t.is_multiple_of(2000) {
                if let Some(i) = input(t) {
                    core.on_input(t, i);
                }
                if let Some(c) = core.tick(t).command {
                    sim.on_message(wire::Message::Command(c), t);
                }
            }
        }
    }

    /// `input`, but with the deadman released for the first 100 ms: a held deadman moves
    /// nothing until it has been pressed after a release.
    fn armed(input: OperatorInput) -> impl Fn(u64) -> Option<OperatorInput> {
        move |t| {
            Some(OperatorInput {
                deadman: input.deadman && t >= 100_000,
                ..input
            })
        }
    }

    /// Moving the fingertip straight down towards the work surface through a link of a second
    /// each way: the guard stops the command before it reaches the surface, though the
    /// predicted machine, a second behind it, is still far above.
    #[test]
    fn the_guard_stops_the_command_at_the_surface_through_a_second_of_delay() {
        let robot = Robot::builtin().unwrap();
        let mut sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 2_000_000);
        let scene = Scene::generated(&robot).unwrap();
        let delay_us = 1_000_000;
        let mut core = ControlCore::new(
            robot.clone(),
            scene,
            SafetyConfig::default(),
            delay_us,
            *sim.state(),
        );
        let imp = wire::conditioner::Impairment {
            delay_ms: 1000.0,
            ..wire::conditioner::Impairment::default()
        };
        let mut up = wire::conditioner::DelayLine::new(imp, 1, 1 << 16);
        let mut down = wire::conditioner::DelayLine::new(imp, 2, 1 << 16);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        // Pressed once the link is up (the first telemetry takes the round trip).
        let descend = |t: u64| {
            Some(OperatorInput {
                mode: Mode::Cartesian,
                rates: [0.0, -0.08, 0.0, 0.0, 0.0],
                deadman: t >= 3_000_000,
                ..OperatorInput::default()
            })
        };
        // The same scene, to measure where the command is.
        let mut probe = Scene::generated(&robot).unwrap();
        let mut lowest_m = f64::INFINITY;
        let mut t = 0;
        while t < 14_000_000 {
            t += 1000;
            while let Some(m) = up.pop_due(t) {
                sim.on_message(m, t);
            }
            sim.step(t);
            if t.is_multiple_of(10_000) {
                down.push(t, wire::Message::Telemetry(sim.telemetry(t, &mut rng)));
            }
            while let Some(wire::Message::Telemetry(tel)) = down.pop_due(t) {
                core.on_telemetry(t, &tel);
            }
            if t.is_multiple_of(2000) {
                if let Some(i) = descend(t) {
                    core.on_input(t, i);
                }
                if let Some(c) = core.tick(t).command {
                    up.push(t, wire::Message::Command(c));
                }
                if let Some(q) = core.virtual_q {
                    let c = probe.clearances_at(&robot.frames_at(&q));
                    lowest_m = lowest_m.min(c.surface_m());
                }
            }
        }
        let final_m = probe
            .clearances_at(&robot.frames_at(&core.virtual_q.unwrap()))
            .surface_m();
        assert!(
            final_m < 0.1,
            "it did descend: {final_m} m above the surface"
        );
        assert!(
            lowest_m > 0.0,
            "the command reached the surface: {lowest_m} m"
        );
    }

    /// The machine holds after a device fault until it sees a command that is not enabled
    /// (as the onboard controller does); its telemetry says so a round trip of 200 ms late.
    /// The operator re-presses when the display asks (as the scripted operator's `Rearm`
    /// does): the core asks, sends the release, and the machine moves again.
    #[test]
    fn a_machine_holding_for_a_rearm_is_asked_for_one_and_moves_after_it() {
        let (mut core, mut sim) = rig();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let (mut holding, mut was_asking, mut asks) = (false, false, 0);
        let mut rearm = crate::operator::Rearm::default();
        let mut in_flight: std::collections::VecDeque<(u64, Telemetry)> = Default::default();
        let swing = |sim: &SimRobot| sim.state().swing_rad;
        let mut at_hold = 0.0;
        let mut t = 0;
        while t < 4_000_000 {
            t += 1000;
            sim.step(t);
            if t == 1_000_000 {
                (holding, at_hold) = (true, swing(&sim));
            }
            if t.is_multiple_of(10_000) {
                let mut tel = sim.telemetry(t, &mut rng);
                if holding {
                    tel.status |= status_flags::REARM_NEEDED;
                }
                in_flight.push_back((t + 200_000, tel));
            }
            while in_flight.front().is_some_and(|(due, _)| *due <= t) {
                let (_, tel) = in_flight.pop_front().unwrap();
                core.on_telemetry(t, &tel);
            }
            if t.is_multiple_of(2000) {
                let held = OperatorInput {
                    rates: [0.2, 0.0, 0.0, 0.0, 0.0],
                    deadman: t >= 100_000,
                    ..OperatorInput::default()
                };
                core.on_input(t, rearm.filter(t, held));
                let out = core.tick(t);
                let asking = out.decision.reasons.contains(crate::safety::Reasons::REARM);
                if asking && !was_asking && t > 1_000_000 {
                    asks += 1;
                }
                was_asking = asking;
                rearm.note(t, asking && t > 200_000);
                if let Some(c) = out.command {
                    holding &= c.flags & command_flags::ENABLE != 0;
                    // Held, the machine takes nothing but the release it waits for.
                    if !holding {
                        sim.on_message(wire::Message::Command(c), t);
                    }
                }
            }
        }
        assert!(!holding, "the release reached the machine");
        assert_eq!(
            asks, 1,
            "the display asked for one re-press, not again on older news"
        );
        assert!(
            swing(&sim) - at_hold > 0.2,
            "it moved again: {} rad after the hold",
            swing(&sim) - at_hold
        );
    }

    #[test]
    fn a_deadman_held_from_the_start_moves_nothing() {
        let (mut core, mut sim) = rig();
        let swing0 = sim.state().swing_rad;
        let held = |_| {
            Some(OperatorInput {
                rates: [0.2, 0.0, 0.0, 0.0, 0.0],
                deadman: true,
                ..OperatorInput::default()
            })
        };
        run(&mut core, &mut sim, 0, 1_000_000, held);
        assert!((sim.state().swing_rad - swing0).abs() < 1e-3);
        let repressed = |t| {
            held(t).map(|i| OperatorInput {
                deadman: t >= 1_100_000,
                ..i
            })
        };
        run(&mut core, &mut sim, 1_000_000, 3_000_000, repressed);
        assert!(sim.state().swing_rad - swing0 > 0.2);
    }

    #[test]
    fn operator_motion_reaches_the_machine_and_a_deadman_release_stops_it() {
        let (mut core, mut sim) = rig();
        let swing0 = sim.state().swing_rad;
        let go = armed(OperatorInput {
            rates: [0.2, 0.0, 0.0, 0.0, 0.0],
            deadman: true,
            ..OperatorInput::default()
        });
        run(&mut core, &mut sim, 0, 2_000_000, go);
        assert!(
            sim.state().swing_rad - swing0 > 0.2,
            "swung: {}",
            sim.state().swing_rad - swing0
        );
        assert!(sim.status() & status_flags::ENABLED != 0);
        let stop = |_| {
            Some(OperatorInput {
                rates: [0.2, 0.0, 0.0, 0.0, 0.0],
                deadman: false,
                ..OperatorInput::default()
            })
        };
        run(&mut core, &mut sim, 2_000_000, 2_004_000, stop);
        // The command stops at once; the machine settles onto it under its own servo.
        let held = core.virtual_q.unwrap().swing_rad;
        run(&mut core, &mut sim, 2_004_000, 3_500_000, stop);
        assert!(
            (core.virtual_q.unwrap().swing_rad - held).abs() < 1e-12,
            "command kept moving"
        );
        assert!(
            sim.state().swing_rate_rad_s.abs() < 0.01,
            "still swinging: {}",
            sim.state().swing_rate_rad_s
        );
        assert!((sim.state().swing_rad - held).abs() < 0.01);
    }

    #[test]
    fn cartesian_mode_moves_the_fingertip_in_a_straight_line() {
        let (mut core, mut sim) = rig();
        let warm = armed(OperatorInput {
            deadman: true,
            ..OperatorInput::default()
        });
        run(&mut core, &mut sim, 0, 500_000, warm);
        let tip = |core: &ControlCore| {
            core.robot()
                .base_from_upper_tip(&core.virtual_q.unwrap())
                .translation
                .vector
        };
        let start = tip(&core);
        let line = |_| {
            Some(OperatorInput {
                mode: Mode::Cartesian,
                rates: [0.05, 0.0, 0.0, 0.0, 0.0],
                deadman: true,
                ..OperatorInput::default()
            })
        };
        run(&mut core, &mut sim, 500_000, 2_500_000, line);
        let end = tip(&core);
        let d = end - start;
        assert!(d.x > 0.05, "moved out: {d}");
        assert!(
            d.y.abs() < 0.003 && d.z.abs() < 0.003,
            "straight along x: {d}"
        );
    }

    #[test]
    fn an_estop_latches_the_robot_and_only_a_reset_clears_it() {
        let (mut core, mut sim) = rig();
        let go = armed(OperatorInput {
            rates: [0.1, 0.0, 0.0, 0.0, 0.0],
            deadman: true,
            ..OperatorInput::default()
        });
        run(&mut core, &mut sim, 0, 500_000, &go);
        let press = |_| {
            Some(OperatorInput {
                estop: true,
                deadman: true,
                ..OperatorInput::default()
            })
        };
        run(&mut core, &mut sim, 500_000, 600_000, press);
        run(&mut core, &mut sim, 600_000, 800_000, &go);
        assert!(sim.status() & status_flags::ESTOP_LATCHED != 0);
        let reset = |_| {
            Some(OperatorInput {
                reset: true,
                deadman: false,
                ..OperatorInput::default()
            })
        };
        run(&mut core, &mut sim, 800_000, 900_000, reset);
        assert!(sim.status() & status_flags::ESTOP_LATCHED == 0);
    }

    #[test]
    fn the_clock_offset_recovers_within_seconds_of_a_step_of_the_robots_clock() {
        let (mut core, mut sim) = rig();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        // The robot's clock runs 100 s ahead of ours, then steps back to 40 s ahead at 3 s.
        let robot_ahead_us = |t: u64| {
            if t < 3_000_000 {
                100_000_000
            } else {
                40_000_000
            }
        };
        let mut offset_at = Vec::new();
        let mut t = 0;
        while t < 6_000_000 {
            t += 1000;
            sim.step(t);
            if t.is_multiple_of(10_000) {
                let mut tel = sim.telemetry(t, &mut rng);
                tel.robot_time_us += robot_ahead_us(t);
                if tel.last_command_receive_time_us > 0 {
                    tel.last_command_receive_time_us += robot_ahead_us(t);
                }
                core.on_telemetry(t, &tel);
                offset_at.push((t, core.predictor.delays.offset_us));
            }
            if t.is_multiple_of(2000)
                && let Some(c) = core.tick(t).command
            {
                sim.on_message(wire::Message::Command(c), t);
            }
        }
        let near = |o: Option<f64>, want: u64| o.is_some_and(|o| (o - want as f64).abs() < 5_000.0);
        assert!(
            offset_at
                .iter()
                .any(|(t, o)| *t < 3_000_000 && near(*o, 100_000_000))
        );
        // Within 0.2 s of the step (a filter that averaged across it would hold the old offset
        // for its whole window), and from then on, the new offset.
        let after: Vec<_> = offset_at.iter().filter(|(t, _)| *t >= 3_200_000).collect();
        assert!(
            after.iter().all(|(_, o)| near(*o, 40_000_000)),
            "{:?}",
            after.first()
        );
        assert_eq!(core.telemetry_check.stats.clock_steps, 1);
    }
}
