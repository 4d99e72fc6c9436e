//! `vcrd robot-sim`: the far end of the link — a simulated machine controller behind a real
//! serial, slcan, CAN or UDP transport, with its own watchdog and latched e-stop, emulating a
//! slow link in both directions, and writing its ground truth to a file.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;
use clap::Args;
use kinematics::{ActuatorPositions, MachineJoints, Robot};
use link::protocol::{
    self, Command, CylinderState, Message, Telemetry, command_flags, status_flags,
};
use link::transport::{SerialTransport, SlcanRole, SlcanTransport, UdpTransport};
use link::{Clock as _, Conditioned, Impairment, MonotonicClock, Transport};
use rand::{Rng as _, SeedableRng as _};
use serde::Serialize;

use crate::args::RobotArg;
use crate::hydraulics::{self, Params, Setpoint, State};

/// Physics step.
const STEP_US: u64 = 1000;

#[derive(Debug, Args)]
#[command(group = clap::ArgGroup::new("transport").required(true))]
pub struct RobotSimArgs {
    /// Serial port (COBS frames).
    #[arg(long, group = "transport", value_name = "PATH")]
    pub serial: Option<String>,
    /// Serial port speaking slcan, as a USB–CAN adapter with the robot behind it.
    #[arg(long, group = "transport", value_name = "PATH")]
    pub slcan: Option<String>,
    /// SocketCAN interface.
    #[arg(long, group = "transport", value_name = "IFACE")]
    pub can: Option<String>,
    /// UDP address to bind (answers whoever sends to it).
    #[arg(long, group = "transport", value_name = "ADDR")]
    pub udp: Option<String>,
    #[arg(long, default_value_t = 921_600)]
    pub baud: u32,
    /// CANopen-style node id of the robot.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=127))]
    pub node: u8,
    /// One-way delay added in each direction.
    #[arg(long, default_value_t = 0.0)]
    pub delay_ms: f64,
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Loss probability in each direction.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Telemetry rate, sent whether or not commands arrive.
    #[arg(long, default_value_t = 100.0)]
    pub telemetry_hz: f64,
    /// No valid command for this long: valves close, the machine holds.
    #[arg(long, default_value_t = 200.0)]
    pub watchdog_ms: f64,
    /// How far the simulated machine's parameters stray from the nominal model (fraction).
    #[arg(long, default_value_t = 0.0)]
    pub mismatch: f64,
    /// Scale of the sensor noise (1 = nominal: 0.05 mm strokes, 0.1 mrad swing, 0.05 bar).
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    /// Mass held in the gripper (a brick weighs 2.9 kg).
    #[arg(long, default_value_t = 0.0)]
    pub payload_kg: f64,
    /// Ground truth (not sent over the link), one JSON object per telemetry tick.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Stop after this many seconds and print a summary (default: run until killed).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub robot: RobotArg,
}

/// What the simulator did, printed as JSON when it stops.
#[derive(Debug, Default, Serialize)]
pub struct Summary {
    pub commands: u64,
    pub rejected_commands: u64,
    pub telemetry: u64,
    pub watchdog_trips: u64,
    pub estops: u64,
    pub link: link::LinkStats,
}

#[derive(Serialize)]
struct Truth {
    t_us: u64,
    swing_rad: f64,
    strokes_m: [f64; 4],
    joints: Option<MachineJoints>,
    tip_m: Option<[f64; 3]>,
    enabled: bool,
}

fn open_transport(a: &RobotSimArgs, clock: MonotonicClock) -> anyhow::Result<Box<dyn Transport>> {
    if let Some(path) = &a.serial {
        return Ok(Box::new(SerialTransport::open(path, a.baud)?));
    }
    if let Some(path) = &a.slcan {
        let port = link::transport::open_serial(path, a.baud)?;
        return Ok(Box::new(SlcanTransport::new(
            path,
            port,
            SlcanRole::Adapter,
            a.node,
            clock,
        )?));
    }
    if let Some(addr) = &a.udp {
        return Ok(Box::new(UdpTransport::bind(addr, None)?));
    }
    if let Some(iface) = &a.can {
        #[cfg(target_os = "linux")]
        return Ok(Box::new(link::transport::SocketCanTransport::open(
            iface, a.node, clock,
        )?));
        #[cfg(not(target_os = "linux"))]
        anyhow::bail!("SocketCAN ({iface}) is only available on Linux");
    }
    anyhow::bail!("no transport given")
}

/// The robot controller's own logic around the hydraulics.
struct Controller {
    robot: Robot,
    params: Params,
    state: State,
    setpoint: Setpoint,
    last_command: Option<(Command, u64)>,
    last_valid_us: Option<u64>,
    estop_latched: bool,
    watchdog_tripped: bool,
    faults: u16,
    watchdog_us: u64,
    payload_kg: f64,
    summary: Summary,
}

impl Controller {
    fn joints(&self) -> Option<MachineJoints> {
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

    fn on_message(&mut self, m: Message, now: u64) {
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
                self.setpoint = Setpoint {
                    strokes_m: c.cylinders.map(|t| f64::from(t.stroke_m)),
                    speeds_m_s: c.cylinders.map(|t| f64::from(t.speed_m_s)),
                    swing_rad: f64::from(c.swing_target_rad),
                    swing_rate_rad_s: f64::from(c.swing_rate_rad_s),
                    enabled: c.flags & command_flags::ENABLE != 0,
                };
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

    fn step(&mut self, now: u64) {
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
        let loads = self
            .joints()
            .map(|m| hydraulics::gravity_loads_n(&self.robot, &self.params, &m, self.payload_kg))
            .unwrap_or([0.0; 4]);
        hydraulics::step(
            &self.params,
            &mut self.state,
            &sp,
            &loads,
            STEP_US as f64 * 1e-6,
        );
    }

    fn status(&self) -> u16 {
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
}

pub fn run(a: &RobotSimArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    let impairment = Impairment {
        delay_ms: a.delay_ms,
        jitter_ms: a.jitter_ms,
        loss: a.loss,
        duplicate: a.duplicate,
        reorder: a.reorder,
    };
    impairment
        .validate()
        .map_err(|e| anyhow::anyhow!("link emulation: {e}"))?;
    for (name, v, lo, hi) in [
        ("--telemetry-hz", a.telemetry_hz, 1.0, 1000.0),
        ("--watchdog-ms", a.watchdog_ms, 1.0, 60_000.0),
        ("--mismatch", a.mismatch, 0.0, 0.9),
        ("--noise", a.noise, 0.0, 100.0),
        ("--payload-kg", a.payload_kg, 0.0, 100.0),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            anyhow::bail!("{name} {v} is outside [{lo}, {hi}]");
        }
    }
    let clock = MonotonicClock::new();
    let inner = open_transport(a, clock)?;
    let mut transport = Conditioned::new(inner, clock, impairment, impairment, a.seed);
    let mut rng = rand::rngs::StdRng::seed_from_u64(a.seed.wrapping_mul(0x2545_f491_4f6c_dd1d));
    let nominal = Params::nominal(&robot);
    let params = nominal.perturbed(a.mismatch, || rng.random::<f64>());

    // Start at the middle of every working range.
    let lim = robot.limits();
    let home = MachineJoints::from_array(core::array::from_fn(|k| {
        0.5 * (lim[k].lower + lim[k].upper)
    }));
    let start = robot
        .actuators(&home)
        .context("the home pose is outside the strokes")?;
    let mut state = State {
        swing_rad: start.swing_rad,
        ..State::default()
    };
    for (axis, s) in state.axes.iter_mut().zip(start.strokes_m) {
        axis.stroke_m = s;
    }
    let mut truth = match &a.truth {
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let mut ctl = Controller {
        setpoint: Setpoint {
            strokes_m: start.strokes_m,
            swing_rad: start.swing_rad,
            ..Setpoint::default()
        },
        robot,
        params,
        state,
        last_command: None,
        last_valid_us: None,
        estop_latched: false,
        watchdog_tripped: true,
        faults: 0,
        watchdog_us: (a.watchdog_ms * 1000.0) as u64,
        payload_kg: a.payload_kg,
        summary: Summary::default(),
    };

    let period_us = (1.0e6 / a.telemetry_hz) as u64;
    let end_us = a.duration.map(|d| (d.max(0.0) * 1.0e6) as u64);
    let mut next_step = clock.now_us();
    let mut next_telemetry = next_step;
    let mut seq = 0u32;
    let noise = a.noise;
    loop {
        let now = clock.now_us();
        if end_us.is_some_and(|e| now >= e) {
            break;
        }
        let wake = next_step.min(next_telemetry);
        let wait = Duration::from_micros(wake.saturating_sub(now));
        if let Some(m) = transport.recv(wait)? {
            ctl.on_message(m, clock.now_us());
            continue;
        }
        let now = clock.now_us();
        // Catch up on physics in fixed steps (bounded, so a stall does not spin forever).
        let mut steps = 0;
        while next_step <= now && steps < 100 {
            ctl.step(next_step);
            next_step += STEP_US;
            steps += 1;
        }
        if next_step <= now {
            next_step = now + STEP_US;
        }
        if now >= next_telemetry {
            next_telemetry += period_us;
            if next_telemetry <= now {
                next_telemetry = now + period_us;
            }
            let mut sample = |sigma: f64, quantum: f64, v: f64| {
                let n = sigma * noise * (2.0 * rng.random::<f64>() - 1.0) * 3f64.sqrt();
                (((v + n) / quantum).round() * quantum) as f32
            };
            let cylinders: [CylinderState; 4] = core::array::from_fn(|k| {
                let s = ctl.state.axes[k];
                CylinderState {
                    stroke_m: sample(5.0e-5, 1.0e-5, s.stroke_m),
                    speed_m_s: sample(1.0e-4, 1.0e-4, s.speed_m_s),
                    pressure_a_pa: sample(5.0e3, 1.0e3, s.pressure_a_pa),
                    pressure_b_pa: sample(5.0e3, 1.0e3, s.pressure_b_pa),
                }
            });
            let (last_seq, last_send, last_recv) = ctl
                .last_command
                .map(|(c, t)| (c.seq, c.send_time_us, t))
                .unwrap_or((0, 0, 0));
            let tel = Telemetry {
                seq,
                robot_time_us: now,
                last_command_seq: last_seq,
                last_command_send_time_us: last_send,
                last_command_receive_time_us: last_recv,
                status: ctl.status(),
                faults: ctl.faults,
                swing_rad: sample(1.0e-4, 1.0e-5, ctl.state.swing_rad),
                swing_rate_rad_s: sample(1.0e-3, 1.0e-3, ctl.state.swing_rate_rad_s),
                cylinders,
            };
            seq = seq.wrapping_add(1);
            transport.send(&Message::Telemetry(tel))?;
            ctl.summary.telemetry += 1;
            if let Some(w) = truth.as_mut() {
                let joints = ctl.joints();
                let tip = joints.map(|m| {
                    let f = ctl.robot.frames(&ctl.robot.chain_angles(&m), m.opening_rad);
                    let t = f.chain[4].translation.vector;
                    [t.x, t.y, t.z]
                });
                let line = Truth {
                    t_us: now,
                    swing_rad: ctl.state.swing_rad,
                    strokes_m: core::array::from_fn(|k| ctl.state.axes[k].stroke_m),
                    joints,
                    tip_m: tip,
                    enabled: tel.status & status_flags::ENABLED != 0,
                };
                serde_json::to_writer(&mut *w, &line)?;
                w.write_all(b"\n")?;
            }
        }
    }
    ctl.summary.link = transport.stats();
    Ok(serde_json::to_string(&ctl.summary)?)
}
