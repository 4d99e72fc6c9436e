//! What every mode of the simulated robot shares: its options and the errors of its start,
//! the site around the machine (the collision scene with its bricks, what a grasped brick adds
//! to the payload) and where its ground truth goes, and the machine as it builds it.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};

use collision::Scene;
use collision::scene::brick_pose;
use collision::site::{SiteChange, SiteDifference, validate_changes};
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
    #[error("{0}")]
    Site(String),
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
    /// How the site differs from `bricks`.
    pub site: SiteDifference,
    pub truth: TruthSink,
    /// Where the latest ground truth is shown to the site's cameras, if it has any.
    pub watch: Option<SiteWatch>,
    /// Stop after this many seconds (default: run until stopped).
    pub duration_s: Option<f64>,
    /// The radio this machine's flows share and their clock (in `vcrd run --sim`, the
    /// station's, with the cameras and the depth sensor through the same radio). `None`: the
    /// machine's own, from `machine.radio`.
    pub radio: Option<wire::radio::RadioLink>,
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

impl SimOptions {
    /// The site these options describe: the configured bricks as the site differs from them.
    pub fn site_options(&self, brick_mass_kg: f64) -> SiteOptions {
        SiteOptions {
            payload_kg: self.payload_kg,
            bricks: self.site.bricks(&self.bricks),
            brick_mass_kg,
            changes: self.site.changes.clone(),
            truth: self.truth.clone(),
            watch: self.watch.clone(),
        }
    }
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
    /// Changes still to come, soonest last.
    changes: Vec<SiteChange>,
    /// The robot time of the first tick, when the changes' clock starts.
    start_us: Option<u64>,
    /// Each brick's number (from 1, the index here plus one) to its index in the scene, while
    /// it is there.
    numbered: Vec<Option<usize>>,
    truth: TruthOut,
    watch: Option<SiteWatch>,
    payload_kg: f64,
    brick_mass_kg: f64,
    /// The gripper held a brick at the last tick.
    grasped: bool,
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
        validate_changes(&a.changes).map_err(SimError::Site)?;
        let mut changes = a.changes.clone();
        changes.sort_by(|x, y| y.at_s.total_cmp(&x.at_s));
        Ok(Self {
            numbered: (0..scene.bricks().len()).map(Some).collect(),
            scene,
            changes,
            start_us: None,
            truth: TruthOut::open(&a.truth)?,
            watch: a.watch.clone(),
            payload_kg: a.payload_kg,
            brick_mass_kg: a.brick_mass_kg,
            grasped: false,
            truth_write_errors: 0,
        })
    }

    /// Checks the grasp at the machine's true pose, sets the payload it holds, and writes
    /// the ground truth at `now`.
    pub(crate) fn observe(&mut self, machine: &mut InProcessMachine, now: u64, enabled: bool) {
        self.change(now);
        let joints = machine.joints();
        let grasped = joints.is_some_and(|q| {
            let frames = machine.robot.frames_at(&q);
            self.scene.update(&frames, q.opening_rad).grasped.is_some()
        });
        machine.payload_kg = self.payload_kg + if grasped { self.brick_mass_kg } else { 0.0 };
        self.grasped = grasped;
        if self.truth.is_some() || self.watch.is_some() {
            let tip = joints.map(|m| machine.robot.base_from_upper_tip(&m).translation.vector);
            let sample = Truth {
                t_us: now,
                swing_rad: machine.state.swing_rad,
                strokes_m: core::array::from_fn(|k| machine.state.axes[k].stroke_m),
                joints,
                tip_m: tip.map(|t| [t.x, t.y, t.z]),
                enabled,
                bricks: self
                    .scene
                    .bricks()
                    .iter()
                    .map(|b| brick_pose(&b.base_from_brick))
                    .collect(),
                grasped,
            };
            if let Some(w) = &self.watch {
                w.set(&sample);
            }
            self.truth.write(sample, &mut self.truth_write_errors);
        }
    }
}

impl Site {
    /// Makes the changes that are due at `now`. A brick in the gripper is not moved or
    /// removed, and a change naming a brick the site no longer has is skipped.
    fn change(&mut self, now: u64) {
        let start = *self.start_us.get_or_insert(now);
        let elapsed_s = now.saturating_sub(start) as f64 * 1e-6;
        while self.changes.last().is_some_and(|c| c.at_s <= elapsed_s) {
            let Some(c) = self.changes.pop() else { break };
            let index = c
                .brick
                .and_then(|n| self.numbered.get(n - 1).copied().flatten());
            match (index, c.to) {
                (Some(k), Some(to)) => {
                    self.scene.move_brick(k, [to[0], to[1], to[2]], to[3]);
                }
                (Some(k), None) if self.scene.remove_brick(k) => {
                    for slot in &mut self.numbered {
                        *slot = match *slot {
                            Some(j) if j == k => None,
                            Some(j) if j > k => Some(j - 1),
                            other => other,
                        };
                    }
                }
                (None, Some(to)) if c.brick.is_none() => {
                    let k = self.scene.add_brick([to[0], to[1], to[2]], to[3]);
                    self.numbered.push(Some(k));
                }
                _ => {}
            }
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
    /// Changes during the run.
    pub changes: Vec<SiteChange>,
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
        let site = a.site_options(brick_mass_kg);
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
        self.site
            .scene
            .bricks()
            .iter()
            .map(|b| brick_pose(&b.base_from_brick))
            .collect()
    }

    /// The gripper held a brick at the last telemetry tick.
    pub fn grasped(&self) -> bool {
        self.site.grasped
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_site_lies_off_the_configuration_and_changes_on_schedule() {
        let difference = SiteDifference {
            brick_offsets: vec![[0.04, 0.0, -0.01, 0.05]],
            unknown_bricks: vec![[0.8, 0.0, -0.8, 0.0]],
            changes: vec![
                SiteChange {
                    at_s: 2.0,
                    brick: Some(2),
                    to: None,
                },
                SiteChange {
                    at_s: 1.0,
                    brick: Some(1),
                    to: Some([1.1, 0.0, 0.1, 0.0]),
                },
                SiteChange {
                    at_s: 3.0,
                    brick: None,
                    to: Some([0.5, 0.0, 0.9, 0.0]),
                },
            ],
        };
        difference.validate().unwrap();
        let site = SiteOptions {
            bricks: difference.bricks(&[[1.2, 0.0, 0.0, 1.0]]),
            changes: difference.changes.clone(),
            brick_mass_kg: 2.0,
            ..SiteOptions::default()
        };
        let robot = Robot::builtin().unwrap();
        let mut m =
            SiteMachine::new(robot, &SimulatedMachine::default(), &site, 500.0, 1.0).unwrap();
        let at = |m: &mut SiteMachine, s: f64| {
            m.telemetry((s * 1e6) as u64);
            m.bricks()
        };
        let start = at(&mut m, 0.0);
        assert_eq!(start.len(), 2);
        assert!((start[0][0] - 1.24).abs() < 1e-9 && (start[0][3] - 1.05).abs() < 1e-9);
        assert_eq!(at(&mut m, 0.9).len(), 2);
        assert!((at(&mut m, 1.0)[0][2] - 0.1).abs() < 1e-9, "brick 1 moved");
        assert_eq!(at(&mut m, 2.0).len(), 1, "brick 2 removed");
        let end = at(&mut m, 3.0);
        assert_eq!(end.len(), 2, "one added");
        assert!((end[1][2] - 0.9).abs() < 1e-9);
    }

    #[test]
    fn a_change_without_a_brick_or_a_place_is_refused() {
        let d = SiteDifference {
            changes: vec![SiteChange {
                at_s: 1.0,
                brick: None,
                to: None,
            }],
            ..SiteDifference::default()
        };
        assert!(d.validate().unwrap_err().contains("change 1"));
    }
}
