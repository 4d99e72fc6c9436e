//! The overlay error, measured on the operator side: a named thread takes each camera's
//! newest decoded picture (skipping those that come while it is busy) and the telemetry as it
//! arrives, at most every [`MEASURE_PERIOD_US`] per camera (it watches the calibration, which
//! is knocked or drifts, not the frame), finds the delayed machine's pose at the picture's capture time, and compares the
//! model's silhouette from the camera's calibration with the picture's edges
//! (`optics::overlay`). The figure goes on the board (the HUD), into the recording and, split by
//! whether the machine was moving, into the run summary.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::SiteViewError;
use control::history::PoseHistory;
use control::records::{OverlayMeasure, Record, RecordSender};
use kinematics::Robot;
use optics::overlay::{overlay_error, robot_triangles, silhouette};
use serde::Serialize;
use video::board::{Board, Picture};
use wire::protocol::Telemetry;
use wire::{Clock as _, MonotonicClock};

/// Faster than this (the fastest joint, rad/s) the machine counts as moving.
const MOVING_RAD_S: f64 = 0.02;
/// A camera's pictures are measured this far apart at least (µs, capture time): every two
/// seconds answers whether the camera has moved as well as every picture did (a knocked
/// camera stays knocked), for a fortieth of the work: the silhouette's rasterisation and the
/// chamfer match of one picture cost several times its decoding.
pub const MEASURE_PERIOD_US: u64 = 2_000_000;
/// Telemetry samples kept: a few seconds at 100 Hz, longer than any picture takes.
const HISTORY: usize = 1024;

/// One camera's overlay errors over a run (px): p50, p95, max, still and moving.
#[derive(Clone, Debug, Default, Serialize)]
pub struct OverlaySummary {
    pub pictures: u64,
    pub still_px: Option<[f64; 3]>,
    pub moving_px: Option<[f64; 3]>,
    /// The outline's mean share with no picture edge near it.
    pub unmatched: f64,
}

/// The running measurement: where pictures and telemetry go, and its thread.
#[derive(Debug)]
pub struct Overlay {
    pub pictures: SyncSender<(usize, Arc<Picture>)>,
    pub telemetry: SyncSender<Telemetry>,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Vec<OverlaySummary>>,
}

struct Measuring {
    robot: Robot,
    meshes: assets::Meshes,
    board: Board,
    record: RecordSender,
    clock: MonotonicClock,
    history: PoseHistory,
    /// Per camera: (error px, moving, unmatched share).
    measured: Vec<Vec<(f64, bool, f64)>>,
    /// Per camera: the capture time of the picture last measured.
    last_us: Vec<Option<u64>>,
}

impl Overlay {
    pub fn start(
        robot: Robot,
        board: Board,
        record: RecordSender,
        clock: MonotonicClock,
    ) -> Result<Self, SiteViewError> {
        let meshes = assets::Meshes::load(None)
            .map_err(|e| SiteViewError::Refused(format!("the meshes: {e}")))?;
        let (pictures, picture_rx) = sync_channel(2);
        let (telemetry, telemetry_rx) = sync_channel(512);
        let stop = Arc::new(AtomicBool::new(false));
        let m = Measuring {
            measured: vec![Vec::new(); board.len()],
            last_us: vec![None; board.len()],
            robot,
            meshes,
            board,
            record,
            clock,
            history: PoseHistory::new(HISTORY),
        };
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("vcr-video-overlay".into())
                .spawn(move || m.run(&picture_rx, &telemetry_rx, &stop))
                .map_err(SiteViewError::io("starting the overlay measurement"))?
        };
        Ok(Self {
            pictures,
            telemetry,
            stop,
            thread,
        })
    }

    /// Stops it; each camera's figures.
    pub fn stop(self) -> Vec<OverlaySummary> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.join().unwrap_or_default()
    }
}

impl Measuring {
    fn run(
        mut self,
        pictures: &Receiver<(usize, Arc<Picture>)>,
        telemetry: &Receiver<Telemetry>,
        stop: &AtomicBool,
    ) -> Vec<OverlaySummary> {
        while !stop.load(Ordering::SeqCst) {
            for t in telemetry.try_iter() {
                if let Some(q) = plant::convert::telemetry_joints(&self.robot, &t) {
                    self.history.push(t.robot_time_us, q);
                }
            }
            if let Ok((k, picture)) = pictures.recv_timeout(Duration::from_millis(50)) {
                self.measure(k, &picture);
            }
        }
        self.measured.iter().map(|m| summary(m)).collect()
    }

    fn measure(&mut self, k: usize, picture: &Picture) {
        let Some(feed) = self.board.feed(k) else {
            return;
        };
        let Some(capture) = picture.capture_us else {
            return;
        };
        if self.last_us[k].is_some_and(|t| capture < t + MEASURE_PERIOD_US) {
            return;
        }
        // Telemetry may arrive after the picture: wait for the samples around its instant.
        let Some(q) = self.history.at(capture) else {
            return;
        };
        let moving = self
            .history
            .speed_at(capture)
            .is_some_and(|v| v > MOVING_RAD_S);
        let c = &feed.camera;
        let camera_from_base = c.base_from_camera(q.swing_rad).inverse();
        let triangles = robot_triangles(&self.robot, |n| self.meshes.get(n), &q, &camera_from_base);
        let s = silhouette(&c.intrinsics, &triangles);
        self.last_us[k] = Some(capture);
        let Some(e) = overlay_error(&s, &picture.rgb, picture.width, picture.height) else {
            return;
        };
        self.board
            .update(k, |f| f.stats.overlay_px = Some(e.error_px));
        self.record.send(Record::Overlay {
            t_us: self.clock.now_us(),
            camera: Arc::from(c.name.as_str()),
            measure: OverlayMeasure {
                error_px: e.error_px,
                residual_px: e.residual_px,
                unmatched: e.unmatched,
                moving,
            },
        });
        self.measured[k].push((e.error_px, moving, e.unmatched));
    }
}

fn summary(m: &[(f64, bool, f64)]) -> OverlaySummary {
    let sorted = |moving: bool| {
        let mut v: Vec<f64> = m.iter().filter(|x| x.1 == moving).map(|x| x.0).collect();
        v.sort_by(f64::total_cmp);
        control::stats::p50_p95_max(&v)
    };
    OverlaySummary {
        pictures: m.len() as u64,
        still_px: sorted(false),
        moving_px: sorted(true),
        unmatched: if m.is_empty() {
            0.0
        } else {
            m.iter().map(|x| x.2).sum::<f64>() / m.len() as f64
        },
    }
}
