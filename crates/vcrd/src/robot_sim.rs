//! `vcrd robot-sim`: the far end of the link — a simulated machine controller behind a real
//! serial, slcan, CAN or UDP transport, with its own watchdog and latched e-stop, emulating a
//! slow link in both directions, and writing its ground truth to a file.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;
use clap::Args;
use kinematics::MachineJoints;
use link::protocol::{Message, status_flags};
use link::transport::{SerialTransport, SlcanRole, SlcanTransport, UdpTransport};
use link::{Clock as _, Conditioned, Impairment, MonotonicClock, Transport};
use rand::{Rng as _, SeedableRng as _};
use serde::Serialize;

use crate::args::RobotArg;
use crate::hydraulics::Params;
use crate::sim::{STEP_US, SimRobot};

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
    /// UDP address to bind (answers whoever sends to it, unless --udp-peer is given).
    #[arg(long, group = "transport", value_name = "ADDR")]
    pub udp: Option<String>,
    /// With --udp: the daemon's address, sent to from the start.
    #[arg(long, requires = "udp", value_name = "ADDR")]
    pub udp_peer: Option<std::net::SocketAddr>,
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
    /// Mass held in the gripper beyond any brick it grasps.
    #[arg(long, default_value_t = 0.0)]
    pub payload_kg: f64,
    /// A brick on the work surface: x,y,z of its bottom face's centre (m, base frame) and yaw
    /// (rad); repeat for more. The simulated machine grasps it for real: its weight loads the
    /// cylinders while it is held, and where it ends up is in the ground truth.
    #[arg(long = "brick", value_name = "X,Y,Z,YAW", value_parser = crate::args::parse_brick, allow_hyphen_values = true)]
    pub bricks: Vec<[f64; 4]>,
    /// Mass of each brick.
    #[arg(long, default_value_t = 2.9)]
    pub brick_mass_kg: f64,
    /// Ground truth (not sent over the link), one JSON object per telemetry tick.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Stop after this many seconds and print a summary (default: run until killed).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Stop when standard input closes (so that it ends with the process that started it,
    /// however that ends).
    #[arg(long)]
    pub exit_on_stdin_close: bool,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Serialize)]
struct Truth {
    t_us: u64,
    swing_rad: f64,
    strokes_m: [f64; 4],
    joints: Option<MachineJoints>,
    tip_m: Option<[f64; 3]>,
    enabled: bool,
    /// Each brick's x, y, z (bottom face centre) and yaw, and whether one is held.
    bricks: Vec<[f64; 4]>,
    grasped: bool,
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
        return Ok(Box::new(UdpTransport::bind(addr, a.udp_peer)?));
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
        ("--brick-mass-kg", a.brick_mass_kg, 0.0, 100.0),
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
    let mut truth = match &a.truth {
        Some(p) => Some(std::io::LineWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let mut scene = collision::Scene::generated(&robot)?;
    for b in &a.bricks {
        if b.iter().any(|v| !v.is_finite()) {
            anyhow::bail!("--brick {b:?} holds a number that is not finite");
        }
        scene.add_brick([b[0], b[1], b[2]], b[3]);
    }
    let mut ctl = SimRobot::new(robot.clone(), params, (a.watchdog_ms * 1000.0) as u64);
    ctl.payload_kg = a.payload_kg;
    ctl.noise = a.noise;

    let stdin_closed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    if a.exit_on_stdin_close {
        let closed = stdin_closed.clone();
        std::thread::Builder::new()
            .name("sim-stdin".into())
            .spawn(move || {
                let _ = std::io::copy(&mut std::io::stdin().lock(), &mut std::io::sink());
                closed.store(true, std::sync::atomic::Ordering::SeqCst);
            })?;
    }
    let period_us = (1.0e6 / a.telemetry_hz) as u64;
    let end_us = a.duration.map(|d| (d.max(0.0) * 1.0e6) as u64);
    let mut next_step = clock.now_us();
    let mut next_telemetry = next_step;
    loop {
        let now = clock.now_us();
        if end_us.is_some_and(|e| now >= e)
            || stdin_closed.load(std::sync::atomic::Ordering::SeqCst)
        {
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
            // The machine's own contact with the bricks, at its true pose.
            let joints = ctl.joints();
            let mut grasped = false;
            if let Some(q) = joints {
                let frames = robot.frames(&robot.chain_angles(&q), q.opening_rad);
                grasped = scene.update(&frames, q.opening_rad).grasped.is_some();
            }
            ctl.payload_kg = a.payload_kg + if grasped { a.brick_mass_kg } else { 0.0 };
            let tel = ctl.telemetry(now, &mut rng);
            transport.send(&Message::Telemetry(tel))?;
            if let Some(w) = truth.as_mut() {
                let line = Truth {
                    t_us: now,
                    swing_rad: ctl.state.swing_rad,
                    strokes_m: core::array::from_fn(|k| ctl.state.axes[k].stroke_m),
                    joints,
                    tip_m: ctl.tip_m().map(|t| [t.x, t.y, t.z]),
                    enabled: tel.status & status_flags::ENABLED != 0,
                    bricks: scene
                        .bricks()
                        .iter()
                        .map(|b| {
                            let p = b.base_from_brick;
                            let t = p.translation.vector;
                            // Yaw about +y, from where the brick's x axis points.
                            let x = p.rotation * nalgebra::Vector3::x();
                            [t.x, t.y, t.z, (-x.z).atan2(x.x)]
                        })
                        .collect(),
                    grasped,
                };
                serde_json::to_writer(&mut *w, &line)?;
                w.write_all(b"\n")?;
            }
        }
    }
    ctl.summary.link = transport.stats();
    Ok(serde_json::to_string(&ctl.summary)?)
}
