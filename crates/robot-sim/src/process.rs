//! The simulated robot as a process (`vcrd robot-sim`): the far end of the link — a simulated machine controller behind a real
//! serial, slcan, CAN or UDP transport, with its own watchdog and latched e-stop, emulating a
//! slow link in both directions, and writing its ground truth to a file.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use kinematics::{MachineJoints, Robot};
use plant::Params;
use rand::{Rng as _, SeedableRng as _};
use serde::{Deserialize, Serialize};
use transport::LinkAddress;
use wire::protocol::{Message, status_flags};
use wire::{Clock as _, Conditioned, Impairment, MonotonicClock, Transport};

use crate::{STEP_US, SimRobot};

/// Why the simulated robot could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{name} {value} is outside [{lo}, {hi}]")]
    OutOfRange {
        name: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("link emulation: {0}")]
    Impairment(String),
    #[error("--brick {0:?} holds a number that is not finite")]
    Brick([f64; 4]),
    #[error(transparent)]
    Link(#[from] wire::LinkError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("the collision scene: {0}")]
    Scene(#[from] collision::MeshError),
    #[error("writing the ground truth: {0}")]
    Truth(#[from] serde_json::Error),
}

/// Everything the simulated robot process needs besides its robot description.
#[derive(Clone, Debug)]
pub struct Options {
    pub link: LinkAddress,
    /// The emulated link, the same in each direction.
    pub impairment: Impairment,
    pub seed: u64,
    /// Telemetry rate, sent whether or not commands arrive.
    pub telemetry_hz: f64,
    /// No valid command for this long: valves close, the machine holds (default: the robot
    /// description's controller watchdog).
    pub watchdog_ms: Option<f64>,
    /// How far the machine's parameters stray from the nominal model (fraction).
    pub mismatch: f64,
    /// Scale of the sensor noise (1 = nominal).
    pub noise: f64,
    /// Mass held in the gripper beyond any brick it grasps.
    pub payload_kg: f64,
    /// Bricks on the work surface: x, y, z of the bottom face's centre and yaw.
    pub bricks: Vec<[f64; 4]>,
    /// Each brick's mass (default: the robot description's).
    pub brick_mass_kg: Option<f64>,
    /// Ground truth (not sent over the link), one JSON [`Truth`] per telemetry tick.
    pub truth: Option<PathBuf>,
    /// Stop after this many seconds (default: run until stopped).
    pub duration_s: Option<f64>,
    /// Stop when standard input closes.
    pub exit_on_stdin_close: bool,
}

/// The simulated machine's ground truth at one telemetry tick, on its own clock: what the
/// `--truth` file holds, one JSON object a line, and what the daemon reads back.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Truth {
    pub t_us: u64,
    pub swing_rad: f64,
    pub strokes_m: [f64; 4],
    pub joints: Option<MachineJoints>,
    pub tip_m: Option<[f64; 3]>,
    pub enabled: bool,
    /// Each brick's x, y, z (bottom face centre) and yaw, and whether one is held.
    pub bricks: Vec<[f64; 4]>,
    pub grasped: bool,
}

fn check_ranges(a: &Options, watchdog_ms: f64, brick_mass_kg: f64) -> Result<(), SimError> {
    for (name, value, lo, hi) in [
        ("--telemetry-hz", a.telemetry_hz, 1.0, 1000.0),
        ("--watchdog-ms", watchdog_ms, 1.0, 60_000.0),
        ("--mismatch", a.mismatch, 0.0, 0.9),
        ("--noise", a.noise, 0.0, 100.0),
        ("--payload-kg", a.payload_kg, 0.0, 100.0),
        ("--brick-mass-kg", brick_mass_kg, 0.0, 100.0),
    ] {
        if !(value.is_finite() && (lo..=hi).contains(&value)) {
            return Err(SimError::OutOfRange {
                name,
                value,
                lo,
                hi,
            });
        }
    }
    Ok(())
}

/// Runs the simulated robot until its duration ends or standard input closes (when asked);
/// returns its summary as JSON.
pub fn run(robot: Robot, a: &Options) -> Result<String, SimError> {
    let impairment = a.impairment;
    impairment.validate().map_err(SimError::Impairment)?;
    let d = robot.description();
    let watchdog_ms = a.watchdog_ms.unwrap_or(d.controller.watchdog_s * 1e3);
    let brick_mass_kg = a.brick_mass_kg.unwrap_or(d.masses.brick_kg);
    check_ranges(a, watchdog_ms, brick_mass_kg)?;
    let clock = MonotonicClock::new();
    let inner = transport::open(&a.link, clock)?;
    let mut transport = Conditioned::new(inner, clock, impairment, impairment, a.seed);
    let mut rng = rand::rngs::StdRng::seed_from_u64(a.seed.wrapping_mul(0x2545_f491_4f6c_dd1d));
    let nominal = Params::nominal(&robot);
    let params = nominal.perturbed(a.mismatch, || rng.random::<f64>());
    let mut truth = match &a.truth {
        Some(p) => Some(std::io::LineWriter::new(std::fs::File::create(p).map_err(
            |source| SimError::Io {
                what: format!("creating {}", p.display()),
                source,
            },
        )?)),
        None => None,
    };
    let mut scene = collision::Scene::generated(&robot)?;
    for b in &a.bricks {
        if b.iter().any(|v| !v.is_finite()) {
            return Err(SimError::Brick(*b));
        }
        scene.add_brick([b[0], b[1], b[2]], b[3]);
    }
    let mut ctl = SimRobot::new(robot.clone(), params, (watchdog_ms * 1000.0) as u64);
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
            })
            .map_err(|source| SimError::Io {
                what: "starting the stdin watcher".into(),
                source,
            })?;
    }
    let period_us = (1.0e6 / a.telemetry_hz) as u64;
    let end_us = a.duration_s.map(|d| (d.max(0.0) * 1.0e6) as u64);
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
                let frames = robot.frames_at(&q);
                grasped = scene.update(&frames, q.opening_rad).grasped.is_some();
            }
            ctl.payload_kg = a.payload_kg + if grasped { brick_mass_kg } else { 0.0 };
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
                w.write_all(b"\n").map_err(|source| SimError::Io {
                    what: "writing the ground truth".into(),
                    source,
                })?;
            }
        }
    }
    ctl.summary.link = transport.stats();
    Ok(serde_json::to_string(&ctl.summary)?)
}
