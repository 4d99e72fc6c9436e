//! A site camera in the window: its latest picture behind the scene, the camera's pose and
//! intrinsics as the view (with the swing the machine had when the picture was taken, for a
//! camera on the cab), the delayed robot at that instant from the telemetry the window has
//! seen, and the stream's line in the HUD: age from capture to display, bitrate, loss, and
//! "stale" where no picture has come for a while.

use control::history::PoseHistory;
use control::records::TickRecord;
use kinematics::MachineJoints;
use render::camera::CameraView;
use video::board::Board;

use crate::hud::{Line, LineLevel};

/// The delayed robot's poses the window has seen, by the robot's sample time: about as long
/// as the link's slowest picture takes.
const HISTORY: usize = 512;

/// What a frame shows from a site camera.
#[derive(Clone, Debug)]
pub struct SiteShot {
    pub view: CameraView,
    /// The delayed robot when the picture was taken, where the history reaches it.
    pub real_at_capture: Option<MachineJoints>,
}

/// The site cameras the window can show, and which it shows.
#[derive(Debug)]
pub struct SiteView {
    board: Board,
    /// Each camera's name, in the board's order (the cameras do not change during a run).
    names: Vec<String>,
    pub selected: Option<usize>,
    history: PoseHistory,
    /// The camera and picture now uploaded as the backdrop.
    uploaded: Option<(usize, u64)>,
    /// A new picture's capture time, until the frame that shows it is presented.
    pending_capture_us: Option<u64>,
    /// Capture to present of each picture shown (ms).
    ages_ms: Vec<f64>,
}

impl SiteView {
    /// The board's cameras, showing the one named `open_on` where there is one.
    pub fn new(board: Board, open_on: Option<&str>) -> Self {
        let names: Vec<String> = (0..board.len())
            .filter_map(|k| board.feed(k).map(|f| f.camera.name))
            .collect();
        let selected = open_on.and_then(|n| names.iter().position(|c| c == n));
        Self {
            board,
            names,
            selected,
            history: PoseHistory::new(HISTORY),
            uploaded: None,
            pending_capture_us: None,
            ages_ms: Vec::new(),
        }
    }

    /// Each camera's name, in order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Notes the delayed robot a tick shows, at its sample time.
    pub fn observe(&mut self, tick: &TickRecord) {
        if let (Some(t), Some(q)) = (tick.real_sampled_us, tick.real_q) {
            self.history.push(t, q);
        }
    }

    /// The shot of the selected camera, its picture uploaded as `renderer`'s backdrop where it
    /// is new; None (and no backdrop) where no camera is selected or it has no picture yet.
    pub fn shot(&mut self, renderer: &mut render::Renderer) -> Option<SiteShot> {
        let Some(feed) = self.selected.and_then(|k| self.board.feed(k)) else {
            renderer.clear_backdrop();
            self.uploaded = None;
            return None;
        };
        let k = self.selected?;
        let Some(picture) = feed.latest else {
            renderer.clear_backdrop();
            self.uploaded = None;
            return None;
        };
        if self.uploaded != Some((k, picture.serial))
            && renderer
                .set_backdrop(&picture.rgb, picture.width, picture.height)
                .is_ok()
        {
            self.uploaded = Some((k, picture.serial));
            self.pending_capture_us = picture.capture_us;
        }
        let real_at_capture = picture.capture_us.and_then(|c| self.history.at(c));
        let swing = real_at_capture
            .or_else(|| self.history.newest())
            .map_or(0.0, |q| q.swing_rad);
        let c = &feed.camera;
        let mut view =
            CameraView::from_optical(&c.base_from_camera(swing), c.intrinsics.vertical_fov_rad());
        view.aspect = Some(f64::from(c.intrinsics.width_px) / f64::from(c.intrinsics.height_px));
        view.backdrop = true;
        Some(SiteShot {
            view,
            real_at_capture,
        })
    }

    /// The frame that shows the newest picture was presented at `present_us`.
    pub fn presented(&mut self, present_us: u64) {
        if let Some(age) = self
            .pending_capture_us
            .take()
            .and_then(|c| self.board.age_us(c, present_us))
            && self.ages_ms.len() < 1 << 16
        {
            self.ages_ms.push(age * 1e-3);
        }
    }

    /// Capture to present (ms): p50, p95, max, where a picture was shown.
    pub fn age_ms(&self) -> Option<[f64; 3]> {
        let mut v = self.ages_ms.clone();
        v.sort_by(f64::total_cmp);
        control::stats::p50_p95_max(&v)
    }

    /// The HUD's line for each camera: age capture to display, bitrate, loss; stale or failing
    /// ones marked.
    pub fn lines(&self, now_us: u64) -> Vec<Line> {
        (0..self.board.len())
            .filter_map(|k| {
                let f = self.board.feed(k)?;
                let s = &f.stats;
                let sent = s.receiver.packets + s.receiver.lost;
                let loss = if sent == 0 {
                    0.0
                } else {
                    100.0 * s.receiver.lost as f64 / sent as f64
                };
                let stale_us = video::board::stale_after_us(f.camera.rate_hz);
                let (age, stale) = match &f.latest {
                    Some(p) => (
                        p.capture_us
                            .and_then(|c| self.board.age_us(c, now_us))
                            .map_or_else(|| "age ?".to_owned(), |a| format!("{:.0} ms", a * 1e-3)),
                        now_us.saturating_sub(p.decoded_us) > stale_us,
                    ),
                    None => ("no picture yet".to_owned(), true),
                };
                let mut value = format!(
                    "{}{} {age}, {:.0} kbit/s, loss {loss:.1} %",
                    f.camera.name,
                    if self.selected == Some(k) {
                        " (shown)"
                    } else {
                        ""
                    },
                    s.kbit_s
                );
                if stale {
                    value.push_str(", STALE");
                    if let Some(e) = &s.last_error {
                        value.push_str(&format!(": {e}"));
                    }
                }
                Some(Line {
                    label: "camera",
                    value,
                    level: if stale {
                        LineLevel::Notice
                    } else {
                        LineLevel::Ok
                    },
                })
            })
            .collect()
    }
}
