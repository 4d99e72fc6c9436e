//! The robot's side of the vcr protocol, as `docs/protocol.md` states it: commands checked
//! against the machine's ranges, a watchdog that holds the machine when no valid command came
//! for its time, an e-stop that latches until a reset without enable, and telemetry at a rate
//! of the process's choosing. Each control tick turns what the sensors read into the drives'
//! state and the servo's valve commands.

use kinematics::Robot;
use plant::{Params, Setpoint, ValveCommand};
use wire::protocol::{
    Command, CylinderState, Message, Telemetry, command_flags, fault_flags, status_flags,
};

use crate::devices::{Devices, DriveMode, Sensed};

/// What the controller has counted since it started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ControllerCounts {
    pub commands: u64,
    pub rejected_commands: u64,
    pub telemetry: u64,
    pub watchdog_trips: u64,
    pub estops: u64,
}

/// One control tick's result: the drives' state and their valves.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriveOutputs {
    pub mode: DriveMode,
    pub valves: ValveCommand,
}

/// The ranges a command must keep to.
#[derive(Clone, Copy, Debug)]
struct CommandRanges {
    swing_rad: kinematics::robot::Range,
    strokes_m: [f64; 4],
    speeds_m_s: [f64; 4],
}

impl CommandRanges {
    fn of(robot: &Robot) -> Self {
        let swing = robot.limits()[0];
        let bodies = robot.cylinder_bodies();
        Self {
            swing_rad: swing,
            strokes_m: core::array::from_fn(|k| bodies[k].stroke_m),
            // A feed-forward ten times the cylinder's speed is a broken sender, not a fast one.
            speeds_m_s: core::array::from_fn(|k| 10.0 * bodies[k].max_speed_m_s),
        }
    }

    fn admit(&self, c: &Command) -> bool {
        let strokes_ok = c.cylinders.iter().enumerate().all(|(k, t)| {
            (0.0..=self.strokes_m[k] as f32).contains(&t.stroke_m)
                && t.speed_m_s.abs() <= self.speeds_m_s[k] as f32
        });
        strokes_ok
            && self.swing_rad.contains(f64::from(c.swing_target_rad))
            && c.swing_rate_rad_s.abs() < 10.0
    }
}

/// A device fault that holds a moving machine this long (a node lost or rebooted, a drive
/// in fault, not a sensor's value late by a few SYNC periods on a busy bus) leaves it held,
/// once gone, until the operator re-arms.
pub const REARM_AFTER_US: u64 = 200_000;

/// The onboard controller.
#[derive(Clone, Debug)]
pub struct Controller {
    ranges: CommandRanges,
    /// The servo's gains and the machine's strokes and cushions.
    params: Params,
    watchdog_us: u64,
    setpoint: Setpoint,
    last_command: Option<(Command, u64)>,
    last_valid_us: Option<u64>,
    estop_latched: bool,
    watchdog_tripped: bool,
    /// A device fault stopped the machine while it moved: it stays held, the fault gone,
    /// until the operator re-arms (a command without enable, the deadman released).
    rearm_needed: bool,
    /// The operator asked for a reset: the drives' faults are reset at the next tick.
    fault_reset: bool,
    /// The last tick drove the machine.
    moving: bool,
    /// Since when a device fault has held the machine, and whether it was moving then.
    node_fault_since: Option<(u64, bool)>,
    faults: u16,
    seq: u32,
    pub counts: ControllerCounts,
}

impl Controller {
    /// A controller for `robot` whose servo runs with `params`' gains, holding the machine where
    /// `start` says until the first valid command; the watchdog trips after `watchdog_us`
    /// without one.
    pub fn new(robot: &Robot, params: Params, watchdog_us: u64, start: &plant::State) -> Self {
        Self {
            ranges: CommandRanges::of(robot),
            params,
            watchdog_us,
            setpoint: Setpoint {
                strokes_m: core::array::from_fn(|k| start.axes[k].stroke_m),
                swing_rad: start.swing_rad,
                ..Setpoint::default()
            },
            last_command: None,
            last_valid_us: None,
            estop_latched: false,
            watchdog_tripped: true,
            rearm_needed: false,
            fault_reset: false,
            moving: false,
            node_fault_since: None,
            faults: 0,
            seq: 0,
            counts: ControllerCounts::default(),
        }
    }

    /// Takes one message received at `now`.
    pub fn on_message(&mut self, m: Message, now: u64) {
        match m {
            Message::Command(c) => self.on_command(c, now),
            Message::EStop(_) => self.latch_estop(),
            Message::Heartbeat(_) | Message::Telemetry(_) | Message::MachineFault(_) => {}
        }
    }

    fn on_command(&mut self, c: Command, now: u64) {
        // An e-stop is honoured even in a command that fails its checks.
        if c.flags & command_flags::ESTOP != 0 {
            self.latch_estop();
        }
        if !self.ranges.admit(&c) {
            self.counts.rejected_commands += 1;
            self.faults |= fault_flags::BAD_COMMAND;
            return;
        }
        self.counts.commands += 1;
        self.faults &= !fault_flags::BAD_COMMAND;
        if c.flags & command_flags::ESTOP_RESET != 0
            && c.flags & (command_flags::ESTOP | command_flags::ENABLE) == 0
        {
            self.estop_latched = false;
            self.fault_reset = true;
        }
        self.last_command = Some((c, now));
        self.last_valid_us = Some(now);
        self.watchdog_tripped = false;
        self.setpoint = plant::convert::setpoint_from_command(&c);
    }

    fn latch_estop(&mut self) {
        if !self.estop_latched {
            self.counts.estops += 1;
        }
        self.estop_latched = true;
    }

    /// Trips the watchdog when no valid command came within its time before `now`.
    fn watch(&mut self, now: u64) {
        if !self.watchdog_tripped
            && self
                .last_valid_us
                .is_none_or(|t| now.saturating_sub(t) > self.watchdog_us)
        {
            self.watchdog_tripped = true;
            if self.last_valid_us.is_some() {
                self.counts.watchdog_trips += 1;
            }
        }
    }

    /// The drives' state now: DISABLED under a latched e-stop, HOLD without a valid command
    /// or without enable, ACTIVE otherwise.
    pub fn mode(&self) -> DriveMode {
        if self.estop_latched {
            DriveMode::Disabled
        } else if self.watchdog_tripped || !self.setpoint.enabled {
            DriveMode::Hold
        } else {
            DriveMode::Active
        }
    }

    /// One control tick at `now`: the watchdog, then the servo against what the sensors read.
    /// A device that is silent or faulted (the `NODE` fault) holds the machine too.
    pub fn tick(&mut self, now: u64, sensed: &Sensed) -> DriveOutputs {
        self.watch(now);
        let node_fault = sensed.faults & fault_flags::NODE != 0;
        let (since, was_moving) = match (node_fault, self.node_fault_since) {
            (false, _) => (now, false),
            (true, Some(held)) => held,
            (true, None) => (now, self.moving),
        };
        self.node_fault_since = node_fault.then_some((since, was_moving));
        if was_moving && now.saturating_sub(since) >= REARM_AFTER_US {
            self.rearm_needed = true;
        }
        if !node_fault && !self.setpoint.enabled {
            self.rearm_needed = false;
        }
        let mode = match self.mode() {
            DriveMode::Active if node_fault || self.rearm_needed => DriveMode::Hold,
            mode => mode,
        };
        self.moving = mode == DriveMode::Active;
        let sp = Setpoint {
            enabled: mode == DriveMode::Active,
            ..self.setpoint
        };
        DriveOutputs {
            mode,
            valves: plant::servo::valve_command(&self.params, &sensed.state, &sp),
        }
    }

    /// One control tick of `devices` at `now`: sense, decide, drive.
    pub fn run(&mut self, devices: &mut impl Devices, now: u64) -> DriveOutputs {
        let sensed = devices.sense(now);
        if std::mem::take(&mut self.fault_reset) {
            devices.reset_faults(now);
        }
        let out = self.tick(now, &sensed);
        devices.drive(out.mode, &out.valves, now);
        out
    }

    /// The status word for what the sensors read.
    pub fn status(&self, sensed: &Sensed) -> u16 {
        let mut s = 0;
        if self.mode() == DriveMode::Active
            && sensed.faults & fault_flags::NODE == 0
            && !self.rearm_needed
        {
            s |= status_flags::ENABLED;
        }
        if self.rearm_needed {
            s |= status_flags::REARM_NEEDED;
        }
        if self.estop_latched {
            s |= status_flags::ESTOP_LATCHED;
        }
        if self.watchdog_tripped {
            s |= status_flags::WATCHDOG_TRIPPED;
        }
        let at_end = sensed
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

    /// A telemetry sample at `now` of what the sensors read.
    pub fn telemetry(&mut self, now: u64, sensed: &Sensed) -> Telemetry {
        let st = &sensed.state;
        let cylinders: [CylinderState; 4] = core::array::from_fn(|k| {
            let a = st.axes[k];
            CylinderState {
                stroke_m: a.stroke_m as f32,
                speed_m_s: a.speed_m_s as f32,
                pressure_a_pa: a.pressure_a_pa as f32,
                pressure_b_pa: a.pressure_b_pa as f32,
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
            status: self.status(sensed),
            faults: self.faults | sensed.faults,
            swing_rad: st.swing_rad as f32,
            swing_rate_rad_s: st.swing_rate_rad_s as f32,
            cylinders,
        };
        self.seq = self.seq.wrapping_add(1);
        self.counts.telemetry += 1;
        tel
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::protocol::EStop;

    fn rig() -> (Controller, Sensed, Command) {
        let robot = Robot::builtin().unwrap();
        let params = Params::nominal(&robot);
        let start = robot.actuators(&robot.home()).unwrap();
        let mut sensed = Sensed::default();
        sensed.state.swing_rad = start.swing_rad;
        for (a, s) in sensed.state.axes.iter_mut().zip(start.strokes_m) {
            a.stroke_m = s;
        }
        let ctl = Controller::new(&robot, params, 200_000, &sensed.state);
        let mut cmd = Command {
            seq: 1,
            flags: command_flags::ENABLE,
            swing_target_rad: start.swing_rad as f32,
            ..Command::default()
        };
        for (t, s) in cmd.cylinders.iter_mut().zip(start.strokes_m) {
            t.stroke_m = s as f32;
        }
        (ctl, sensed, cmd)
    }

    #[test]
    fn holds_until_a_valid_enabling_command_and_again_after_the_watchdog_time() {
        let (mut ctl, sensed, mut cmd) = rig();
        assert_eq!(ctl.tick(0, &sensed).mode, DriveMode::Hold);
        cmd.cylinders[0].stroke_m -= 0.05;
        ctl.on_message(Message::Command(cmd), 1_000);
        assert_eq!(
            ctl.counts,
            ControllerCounts {
                commands: 1,
                ..Default::default()
            }
        );
        let active = ctl.tick(2_000, &sensed);
        assert_eq!(active.mode, DriveMode::Active);
        assert!(active.valves.spools[0] < 0.0, "{active:?}");
        // Exactly at the watchdog time it still runs; past it, it holds with spools at zero.
        assert_eq!(ctl.tick(201_000, &sensed).mode, DriveMode::Active);
        let held = ctl.tick(201_001, &sensed);
        assert_eq!(held.mode, DriveMode::Hold);
        assert_eq!(held.valves, ValveCommand::default());
        assert_eq!(ctl.counts.watchdog_trips, 1);
        assert!(ctl.status(&sensed) & status_flags::WATCHDOG_TRIPPED != 0);
    }

    #[test]
    fn a_long_device_fault_while_moving_holds_until_the_deadman_is_pressed_again() {
        let (mut ctl, sensed, cmd) = rig();
        let faulted = Sensed {
            faults: fault_flags::NODE,
            ..sensed
        };
        let mut t = 0;
        let mut tick = |ctl: &mut Controller, c: Command, s: &Sensed| {
            t += 10_000;
            ctl.on_message(Message::Command(c), t);
            ctl.tick(t, s).mode
        };
        assert_eq!(tick(&mut ctl, cmd, &sensed), DriveMode::Active);
        // A value late for a few SYNC periods: held while it lasts, then on again.
        for _ in 0..5 {
            assert_eq!(tick(&mut ctl, cmd, &faulted), DriveMode::Hold);
        }
        assert_eq!(tick(&mut ctl, cmd, &sensed), DriveMode::Active);
        // A node lost for longer than REARM_AFTER_US: held after it is back, deadman held.
        for _ in 0..(REARM_AFTER_US / 10_000 + 1) {
            assert_eq!(tick(&mut ctl, cmd, &faulted), DriveMode::Hold);
        }
        for _ in 0..5 {
            assert_eq!(tick(&mut ctl, cmd, &sensed), DriveMode::Hold);
        }
        assert!(ctl.status(&sensed) & status_flags::REARM_NEEDED != 0);
        assert_eq!(ctl.status(&sensed) & status_flags::ENABLED, 0);
        let released = Command { flags: 0, ..cmd };
        assert_eq!(tick(&mut ctl, released, &sensed), DriveMode::Hold);
        assert_eq!(tick(&mut ctl, cmd, &sensed), DriveMode::Active);
        assert_eq!(ctl.status(&sensed) & status_flags::REARM_NEEDED, 0);
        // A fault that began at rest asks for no re-arm: nothing was moving to be surprised.
        let (mut ctl, sensed, cmd) = rig();
        for _ in 0..30 {
            assert_eq!(tick(&mut ctl, cmd, &faulted), DriveMode::Hold);
        }
        assert_eq!(tick(&mut ctl, cmd, &sensed), DriveMode::Active);
    }

    #[test]
    fn an_estop_disables_latched_until_a_reset_without_enable() {
        let (mut ctl, sensed, cmd) = rig();
        ctl.on_message(Message::Command(cmd), 0);
        ctl.on_message(Message::EStop(EStop::default()), 1_000);
        ctl.on_message(Message::Command(cmd), 2_000);
        let out = ctl.tick(3_000, &sensed);
        assert_eq!(
            (out.mode, out.valves),
            (DriveMode::Disabled, ValveCommand::default())
        );
        // A reset that also enables is not a reset.
        let both = Command {
            flags: command_flags::ESTOP_RESET | command_flags::ENABLE,
            ..cmd
        };
        ctl.on_message(Message::Command(both), 4_000);
        assert_eq!(ctl.mode(), DriveMode::Disabled);
        let reset = Command {
            flags: command_flags::ESTOP_RESET,
            ..cmd
        };
        ctl.on_message(Message::Command(reset), 5_000);
        assert_eq!(ctl.mode(), DriveMode::Hold);
        ctl.on_message(Message::Command(cmd), 6_000);
        assert_eq!(ctl.tick(7_000, &sensed).mode, DriveMode::Active);
        assert_eq!(ctl.counts.estops, 1);
    }

    #[test]
    fn a_bad_command_is_refused_and_flagged_but_its_estop_is_taken() {
        let (mut ctl, sensed, cmd) = rig();
        ctl.on_message(Message::Command(cmd), 0);
        for bad in [f32::NAN, -0.1, 100.0] {
            let mut c = cmd;
            c.cylinders[2].stroke_m = bad;
            ctl.on_message(Message::Command(c), 1_000);
        }
        let mut wild = cmd;
        wild.swing_target_rad = f32::INFINITY;
        wild.flags |= command_flags::ESTOP;
        ctl.on_message(Message::Command(wild), 2_000);
        assert_eq!(ctl.counts.rejected_commands, 4);
        assert_eq!(ctl.counts.commands, 1);
        assert_eq!(ctl.mode(), DriveMode::Disabled);
        assert!(ctl.telemetry(3_000, &sensed).faults & fault_flags::BAD_COMMAND != 0);
    }
}
