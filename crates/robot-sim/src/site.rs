//! What every mode of the simulated robot shares: its options and the errors of its start,
//! the site around the machine (the collision scene with its bricks, what a grasped brick adds
//! to the payload) and where its ground truth goes, and the machine as it builds it.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};

use collision::Scene;
use kinematics::{MachineJoints, Robot};
use plant::{Params, SimulatedMachine};
use rand::rngs::StdRng;
use rand::{Rng as _, SeedableRng as _};
use serde::{Deserialize, Serialize};
use transport::LinkAddress;

use crate::{InProcessMachine, SimRobot};

/// Why the simulated robot could not start.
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
    RunningMachine(String),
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
    #[error("the summary: {0}")]
    Json(#[from] serde_json::Error),
}

/// Where the ground truth goes, one [`Truth`] per telemetry tick.
#[derive(Clone, Debug, Default)]
pub enum TruthSink {
    #[default]
    None,
    /// One JSON object a line.
    File(PathBuf),
    /// A bounded queue; a full queue drops the sample.
    Channel(SyncSender<Truth>),
}

/// The site's latest ground truth, for threads that sample it at their own rate (the simulated
/// cameras render it): clones share it; the machine replaces it at each telemetry tick.
#[derive(Clone, Debug, Default)]
pub struct SiteWatch(Arc<Mutex<Option<Truth>>>);

impl SiteWatch {
    /// The latest sample, if the machine has taken one.
    pub fn latest(&self) -> Option<Truth> {
        self.0.lock().ok().and_then(|t| t.clone())
    }

    fn set(&self, t: &Truth) {
        if let Ok(mut slot) = self.0.lock() {
            *slot = Some(t.clone());
        }
    }
}

/// Everything the simulated robot needs besides its robot description.
#[derive(Clone, Debug)]
pub struct SimOptions {
    pub link: LinkAddress,
    /// The link key: with one, only authenticated frames are taken (protocol version 2).
    pub key: Option<wire::auth::Key>,
    /// The machine's mismatch and its link's impairment (the same in each direction).
    pub machine: SimulatedMachine,
    /// Telemetry rate, sent whether or not commands arrive.
    pub telemetry_hz: f64,
    /// No valid command for this long: valves close, the machine holds (default: the robot
    /// description's controller watchdog).
    pub watchdog_ms: Option<f64>,
    /// Scale of the sensor noise (1 = the description's).
    pub noise: f64,
    /// Mass held in the gripper beyond any brick it grasps.
    pub payload_kg: f64,
    /// Bricks on the work surface: x, y, z of the bottom face's centre and yaw.
    pub bricks: Vec<[f64; 4]>,
    /// Each brick's mass (default: the robot description's).
    pub brick_mass_kg: Option<f64>,
    pub truth: TruthSink,
    /// Where the latest ground truth is shown to the site's cameras, if it has any.
    pub watch: Option<SiteWatch>,
    /// Stop after this many seconds (default: run until stopped).
    pub duration_s: Option<f64>,
}

/// The simulated machine's ground truth at one telemetry tick, on its own clock: what the
/// truth file holds, one JSON object a line, and what `vcrd run --sim` scores against.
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

pub(crate) fn check_ranges(
    a: &SimOptions,
    watchdog_ms: f64,
    brick_mass_kg: f64,
) -> Result<(), SimError> {
    for (name, value, lo, hi) in [
        ("--telemetry-hz", a.telemetry_hz, 1.0, 1000.0),
        ("--watchdog-ms", watchdog_ms, 1.0, 60_000.0),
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

/// Where the ground truth is written, opened.
enum TruthOut {
    None,
    File(std::io::LineWriter<std::fs::File>),
    Channel(SyncSender<Truth>),
}

impl TruthOut {
    fn open(sink: &TruthSink) -> Result<Self, SimError> {
        Ok(match sink {
            TruthSink::None => Self::None,
            TruthSink::File(p) => Self::File(std::io::LineWriter::new(
                std::fs::File::create(p).map_err(|source| SimError::Io {
                    what: format!("creating {}", p.display()),
                    source,
                })?,
            )),
            TruthSink::Channel(tx) => Self::Channel(tx.clone()),
        })
    }

    fn is_some(&self) -> bool {
        !matches!(self, Self::None)
    }

    /// Writes a sample; a failed write is counted, never fatal.
    fn write(&mut self, t: Truth, failures: &mut u64) {
        let ok = match self {
            Self::None => true,
            Self::File(w) => {
                serde_json::to_writer(&mut *w, &t).is_ok() && w.write_all(b"\n").is_ok()
            }
            Self::Channel(tx) => tx.try_send(t).is_ok(),
        };
        if !ok {
            *failures += 1;
        }
    }
}

/// The site around the simulated machine: its collision scene with the bricks, what a grasped
/// brick adds to the payload, and where the ground truth goes.
pub(crate) struct Site {
    scene: Scene,
    truth: TruthOut,
    watch: Option<SiteWatch>,
    payload_kg: f64,
    brick_mass_kg: f64,
    pub(crate) truth_write_errors: u64,
}

impl Site {
    pub(crate) fn open(robot: &Robot, a: &SiteOptions) -> Result<Self, SimError> {
        let mut scene = Scene::generated(robot)?;
        for b in &a.bricks {
            if b.iter().any(|v| !v.is_finite()) {
                return Err(SimError::Brick(*b));
            }
            scene.add_brick([b[0], b[1], b[2]], b[3]);
        }
        Ok(Self {
            scene,
            truth: TruthOut::open(&a.truth)?,
            watch: a.watch.clone(),
            payload_kg: a.payload_kg,
            brick_mass_kg: a.brick_mass_kg,
            truth_write_errors: 0,
        })
    }

    /// Checks the grasp at the machine's true pose, sets the payload it holds, and writes
    /// the ground truth at `now`.
    pub(crate) fn observe(&mut self, machine: &mut InProcessMachine, now: u64, enabled: bool) {
        let joints = machine.joints();
        let grasped = joints.is_some_and(|q| {
            let frames = machine.robot.frames_at(&q);
            self.scene.update(&frames, q.opening_rad).grasped.is_some()
        });
        machine.payload_kg = self.payload_kg + if grasped { self.brick_mass_kg } else { 0.0 };
        if self.truth.is_some() || self.watch.is_some() {
            let tip = joints.map(|m| machine.robot.base_from_upper_tip(&m).translation.vector);
            let sample = Truth {
                t_us: now,
                swing_rad: machine.state.swing_rad,
                strokes_m: core::array::from_fn(|k| machine.state.axes[k].stroke_m),
                joints,
                tip_m: tip.map(|t| [t.x, t.y, t.z]),
                enabled,
                bricks: self.scene.bricks().iter().map(brick_pose).collect(),
                grasped,
            };
            if let Some(w) = &self.watch {
                w.set(&sample);
            }
            self.truth.write(sample, &mut self.truth_write_errors);
        }
    }
}

/// What the site holds, as both the linked simulator and its devices' process take it.
#[derive(Clone, Debug, Default)]
pub struct SiteOptions {
    /// Mass held in the gripper beyond any brick it grasps.
    pub payload_kg: f64,
    /// Bricks on the work surface: x, y, z of the bottom face's centre and yaw.
    pub bricks: Vec<[f64; 4]>,
    pub brick_mass_kg: f64,
    pub truth: TruthSink,
    pub watch: Option<SiteWatch>,
}

/// The machine as the simulator builds it: its parameters strayed from the nominal model by
/// the mismatch (drawn from the seed), of the plant's structure.
pub(crate) fn simulated_robot(
    robot: Robot,
    machine: &SimulatedMachine,
    watchdog_us: u64,
) -> (SimRobot, StdRng) {
    let mut rng = StdRng::seed_from_u64(machine.seed.wrapping_mul(0x2545_f491_4f6c_dd1d));
    let params = Params::nominal(&robot).perturbed(machine.mismatch, || rng.random::<f64>());
    let sim = SimRobot::with_plant(robot, params, machine.plant, watchdog_us);
    (sim, rng)
}

/// A brick's bottom-face centre and its yaw about +y, from where its x axis points.
fn brick_pose(b: &collision::scene::Brick) -> [f64; 4] {
    let p = b.base_from_brick;
    let t = p.translation.vector;
    let x = p.rotation * nalgebra::Vector3::x();
    [t.x, t.y, t.z, (-x.z).atan2(x.x)]
}

/// The simulated machine at its site, stepped by whoever owns the clock: the robot-sim
/// process in real time, the experiment's lockstep runs on a virtual one.
pub struct SiteMachine {
    pub ctl: SimRobot,
    pub(crate) site: Site,
    rng: StdRng,
}

impl std::fmt::Debug for SiteMachine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SiteMachine")
            .field("ctl", &self.ctl)
            .finish_non_exhaustive()
    }
}

impl SiteMachine {
    /// The machine the process's options describe, their numbers checked.
    pub fn start(robot: Robot, a: &SimOptions) -> Result<Self, SimError> {
        let d = robot.description();
        let watchdog_ms = a.watchdog_ms.unwrap_or(d.controller.watchdog_s * 1e3);
        let brick_mass_kg = a.brick_mass_kg.unwrap_or(d.masses.brick_kg);
        check_ranges(a, watchdog_ms, brick_mass_kg)?;
        let site = SiteOptions {
            payload_kg: a.payload_kg,
            bricks: a.bricks.clone(),
            brick_mass_kg,
            truth: a.truth.clone(),
            watch: a.watch.clone(),
        };
        Self::new(robot, &a.machine, &site, watchdog_ms, a.noise)
    }

    /// `machine` (its mismatch drawn from its seed) at home with its controller's watchdog,
    /// at `site`, its sensors' noise scaled by `noise`.
    pub fn new(
        robot: Robot,
        machine: &SimulatedMachine,
        site: &SiteOptions,
        watchdog_ms: f64,
        noise: f64,
    ) -> Result<Self, SimError> {
        machine.validate().map_err(SimError::RunningMachine)?;
        let opened = Site::open(&robot, site)?;
        let (mut ctl, rng) = simulated_robot(robot, machine, (watchdog_ms * 1000.0) as u64);
        ctl.machine.payload_kg = site.payload_kg;
        ctl.noise = noise;
        Ok(Self {
            ctl,
            site: opened,
            rng,
        })
    }

    /// One telemetry sample at `now`, after checking the grasp at the true pose (which sets
    /// the payload) and writing the ground truth.
    pub fn telemetry(&mut self, now: u64) -> wire::protocol::Telemetry {
        let enabled = self.ctl.status() & wire::protocol::status_flags::ENABLED != 0;
        self.site.observe(&mut self.ctl.machine, now, enabled);
        self.ctl.telemetry(now, &mut self.rng)
    }

    /// Each brick's x, y, z (bottom face centre) and yaw, as the site has them now.
    pub fn bricks(&self) -> Vec<[f64; 4]> {
        self.site.scene.bricks().iter().map(brick_pose).collect()
    }
}
