//! The world model that follows the site: the configured bricks to begin with, then each
//! frame's registration taken in. A brick fitted moves to the mean of its fits since it last
//! moved (so noise averages out over frames); one that moves more than the change threshold
//! in two frames in a row is announced ("brick 2 moved 42 mm"); one the surface shows through is removed; a new one
//! is added, or where a brick went missing in the same frame, that brick moved there. A frame
//! that cannot be registered changes nothing: the model keeps its last good state, and is
//! stale once frames stop coming.

use serde::Serialize;

use crate::BrickPose;
use crate::fit::pose_error;
use crate::register::{Known, Observation, Sighting, Unexplained};

/// One object the model holds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WorldObject {
    /// Its name's number: configured bricks count from 1 in the configuration's order.
    pub id: u32,
    /// Where the configuration put it; None for a brick only the site has.
    pub configured: Option<BrickPose>,
    /// Where the model has it now.
    pub pose: BrickPose,
    pub state: ObjectState,
    /// The last fit's RMS residual (m).
    pub residual_m: Option<f64>,
    pub points: usize,
    /// Capture time of the last frame that fitted it.
    pub seen_us: Option<u64>,
    /// The pose last announced: a change is measured from here.
    #[serde(skip)]
    anchor: BrickPose,
    #[serde(skip)]
    fits: (usize, [f64; 4]),
    /// A fit beyond the change threshold, waiting for the next frame to agree.
    #[serde(skip)]
    pending: Option<BrickPose>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectState {
    /// As configured; no frame has fitted it yet.
    Configured,
    Registered,
    Removed,
}

/// A change the model made, as the operator is told it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "change", rename_all = "snake_case")]
pub enum Change {
    Moved { id: u32, by_m: f64, by_deg: f64 },
    Added { id: u32 },
    Removed { id: u32 },
}

impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Moved { id, by_m, by_deg } => {
                write!(f, "brick {id} moved {:.0} mm", by_m * 1e3)?;
                if *by_deg >= 1.0 {
                    write!(f, ", turned {by_deg:.0}°")?;
                }
                Ok(())
            }
            Self::Added { id } => write!(f, "brick {id} added"),
            Self::Removed { id } => write!(f, "brick {id} removed"),
        }
    }
}

/// The model's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldParams {
    /// A brick that moves farther than this (m) or turns more (rad) has changed.
    pub change_m: f64,
    pub change_rad: f64,
    /// A new brick this near (m) to one that went missing is that one moved.
    pub reappear_m: f64,
}

impl Default for WorldParams {
    fn default() -> Self {
        Self {
            change_m: 0.02,
            change_rad: 5f64.to_radians(),
            reappear_m: 0.3,
        }
    }
}

/// The virtual world's objects.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WorldModel {
    pub objects: Vec<WorldObject>,
    /// The last frame's points that fit no brick.
    pub unexplained: Vec<Unexplained>,
    /// Capture time of the last frame taken in.
    pub frame_us: Option<u64>,
    #[serde(skip)]
    params: WorldParams,
}

impl WorldModel {
    /// The configured bricks, named 1, 2, … in order.
    pub fn configured(bricks: &[BrickPose], params: WorldParams) -> Self {
        let objects = bricks
            .iter()
            .zip(1..)
            .map(|(b, id)| WorldObject::new(id, Some(*b), *b, ObjectState::Configured))
            .collect();
        Self {
            objects,
            unexplained: Vec::new(),
            frame_us: None,
            params,
        }
    }

    /// The bricks the site has now, in id order: what the collision scene and the renderer
    /// take.
    pub fn present(&self) -> impl Iterator<Item = &WorldObject> {
        self.objects
            .iter()
            .filter(|o| o.state != ObjectState::Removed)
    }

    /// The present bricks as registration takes them; `held` are the ids in the gripper.
    pub fn known(&self, held: &[u32]) -> Vec<Known> {
        self.present()
            .map(|o| Known {
                id: o.id,
                pose: o.pose,
                held: held.contains(&o.id),
            })
            .collect()
    }

    /// Brick `id` carried by the gripper to `pose`: the model follows it, and fits it again
    /// from there once it is let go.
    pub fn carried(&mut self, id: u32, pose: BrickPose) {
        if let Some(o) = self.objects.iter_mut().find(|o| o.id == id) {
            o.restart(pose);
        }
    }

    /// Takes in one frame's registration; returns the changes it made.
    pub fn apply(&mut self, obs: &Observation) -> Vec<Change> {
        let mut changes = Vec::new();
        let mut missing = Vec::new();
        for (id, seen) in &obs.known {
            let Some(at) = self.objects.iter().position(|o| o.id == *id) else {
                continue;
            };
            let o = &mut self.objects[at];
            match seen {
                Sighting::Fitted { fit } => {
                    if let Some(c) = o.take_fit(fit.pose, &self.params) {
                        changes.push(c);
                    }
                    o.fitted(fit, obs.capture_us);
                }
                Sighting::Absent => {
                    o.state = ObjectState::Removed;
                    missing.push(at);
                }
                Sighting::Hidden => {}
            }
        }
        for fit in &obs.new {
            // A brick gone missing this frame, near enough: it moved.
            let moved = missing.iter().position(|at| {
                pose_error(&self.objects[*at].pose, &fit.pose).0 < self.params.reappear_m
            });
            let change = if let Some(k) = moved {
                let o = &mut self.objects[missing.remove(k)];
                let (by_m, by_rad) = pose_error(&o.pose, &fit.pose);
                o.state = ObjectState::Registered;
                o.restart(fit.pose);
                o.fitted(fit, obs.capture_us);
                Change::Moved {
                    id: o.id,
                    by_m,
                    by_deg: by_rad.to_degrees(),
                }
            } else {
                let id = self.objects.iter().map(|o| o.id).max().unwrap_or(0) + 1;
                let mut o = WorldObject::new(id, None, fit.pose, ObjectState::Registered);
                o.fitted(fit, obs.capture_us);
                self.objects.push(o);
                Change::Added { id }
            };
            changes.push(change);
        }
        changes.extend(missing.into_iter().map(|at| Change::Removed {
            id: self.objects[at].id,
        }));
        self.unexplained = obs.unexplained.clone();
        self.frame_us = Some(obs.capture_us);
        changes
    }
}

impl WorldObject {
    fn new(id: u32, configured: Option<BrickPose>, pose: BrickPose, state: ObjectState) -> Self {
        Self {
            id,
            configured,
            pose,
            state,
            residual_m: None,
            points: 0,
            seen_us: None,
            anchor: pose,
            fits: (0, [0.0; 4]),
            pending: None,
        }
    }

    /// What the fit says besides the pose: its residual, its points, the frame's time.
    fn fitted(&mut self, fit: &crate::fit::BrickFit, capture_us: u64) {
        self.residual_m = Some(fit.residual_m);
        self.points = fit.inliers;
        self.seen_us = Some(capture_us);
    }

    /// Starts the mean over again at `pose`: it moved there.
    fn restart(&mut self, pose: BrickPose) {
        self.pose = pose;
        self.anchor = pose;
        self.fits = (1, pose);
        self.pending = None;
    }

    /// Takes one fit: a move beyond the threshold from the announced pose is a change and
    /// starts the mean again; otherwise the pose is the mean of the fits since.
    fn take_fit(&mut self, fit: BrickPose, p: &WorldParams) -> Option<Change> {
        // Registered once a fit is in its pose: a first fit that would move it waits, as
        // configured, for the next frame to agree.
        let first = self.state == ObjectState::Configured;
        // The same brick turned by a half-turn is the same pose: keep yaw near the anchor's.
        let mut fit = fit;
        let half = core::f64::consts::PI;
        fit[3] -= ((fit[3] - self.anchor[3]) / half).round() * half;
        let beyond = |a: &BrickPose, b: &BrickPose| {
            let (d, turn) = pose_error(a, b);
            d > p.change_m || turn > p.change_rad
        };
        if beyond(&self.anchor, &fit) {
            // Two frames in a row that agree make a move; one alone (noise, a brick half in
            // view) waits for the next.
            let confirmed = self.pending.filter(|prev| !beyond(prev, &fit));
            let Some(prev) = confirmed else {
                self.pending = Some(fit);
                return None;
            };
            let both: BrickPose = core::array::from_fn(|k| 0.5 * (prev[k] + fit[k]));
            let (by_m, by_rad) = pose_error(&self.anchor, &both);
            self.state = ObjectState::Registered;
            self.restart(both);
            self.fits = (2, both.map(|v| 2.0 * v));
            return Some(Change::Moved {
                id: self.id,
                by_m,
                by_deg: by_rad.to_degrees(),
            });
        }
        self.pending = None;
        self.state = ObjectState::Registered;
        if first {
            self.fits = (0, [0.0; 4]);
        }
        let (n, sum) = &mut self.fits;
        *n += 1;
        for (s, v) in sum.iter_mut().zip(fit) {
            *s += v;
        }
        self.pose = sum.map(|s| s / *n as f64);
        None
    }
}
