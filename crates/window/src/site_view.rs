//! A site camera in the window: its latest picture behind the scene, the camera's pose and
//! intrinsics as the view (with the swing the machine had when the picture was taken, for a
//! camera on the cab), the delayed robot at that instant from the telemetry the window has
//! seen, and the stream's line in the HUD: age from capture to display, bitrate, loss, and
//! "stale" where no picture has come for a while.

use std::collections::VecDeque;

use control::records::TickRecord;
use kinematics::MachineJoints;
use render::camera::CameraView;
use video::board::Board;

use crate::hud::{Line, LineLevel};

/// The delayed robot's poses the window has seen, by the robot's sample time: about as long
/// as the link's slowest picture takes.
const HISTORY: usize = 512;

/// A picture older than this (or than three of its frame periods) is marked stale.
const STALE_US: u64 = 1_000_000;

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
    pub selected: Option<usize>,
    history: VecDeque<(u64, MachineJoints)>,
    /// The camera and picture now uploaded as the backdrop.
    uploaded: Option<(usize, u64)>,
    /// A new picture's capture time, until the frame that shows it is presented.
    pending_capture_us: Option<u64>,
    /// Capture to present of each picture shown (ms).
    ages_ms: Vec<f64>,
}

/// Linear between two poses, `s` in [0, 1].
fn blend(a: &MachineJoints, b: &MachineJoints, s: f64) -> MachineJoints {
    let (a, b) = (a.to_array(), b.to_array());
    MachineJoints::from_array(core::array::from_fn(|k| a[k] + (b[k] - a[k]) * s))
}

impl SiteView {
    pub fn new(board: Board, selected: Option<usize>) -> Self {
        Self {
            board,
            selected,
            history: VecDeque::with_capacity(HISTORY),
            uploaded: None,
            pending_capture_us: None,
            ages_ms: Vec::new(),
        }
    }

    /// Each camera's name, in order.
    pub fn names(&self) -> Vec<String> {
        (0..self.board.len())
            .filter_map(|k| self.board.feed(k).map(|f| f.camera.name))
            .collect()
    }

    /// Notes the delayed robot a tick shows, at its sample time.
    pub fn observe(&mut self, tick: &TickRecord) {
        let (Some(t), Some(q)) = (tick.real_sampled_us, tick.real_q) else {
            return;
        };
        if self.history.back().is_some_and(|(last, _)| *last >= t) {
            return;
        }
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((t, q));
    }

    /// The delayed robot at robot time `t_us`: between the two samples around it, or the
    /// nearest within 50 ms beyond the ends.
    pub fn real_at(&self, t_us: u64) -> Option<MachineJoints> {
        let k = self.history.partition_point(|(t, _)| *t <= t_us);
        match (
            k.checked_sub(1).map(|i| self.history[i]),
            self.history.get(k),
        ) {
            (Some((t0, a)), Some((t1, b))) => {
                Some(blend(&a, b, (t_us - t0) as f64 / (t1 - t0).max(1) as f64))
            }
            (Some((t0, a)), None) if t_us - t0 <= 50_000 => Some(a),
            (None, Some((t1, b))) if t1 - t_us <= 50_000 => Some(*b),
            _ => None,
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
        let real_at_capture = picture.capture_us.and_then(|c| self.real_at(c));
        let swing = real_at_capture
            .or_else(|| self.history.back().map(|(_, q)| *q))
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
                let stale_us = STALE_US.max((3e6 / f.camera.rate_hz) as u64);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(t: u64, swing: f64) -> TickRecord {
        TickRecord {
            real_sampled_us: Some(t),
            real_q: Some(MachineJoints {
                swing_rad: swing,
                ..MachineJoints::default()
            }),
            ..TickRecord::default()
        }
    }

    #[test]
    fn the_delayed_robot_is_found_at_a_pictures_capture_time() {
        let mut v = SiteView::new(Board::default(), None);
        for (t, s) in [
            (1_000_000, 0.0),
            (1_020_000, 0.2),
            (1_020_000, 9.0),
            (1_040_000, 0.4),
        ] {
            v.observe(&tick(t, s));
        }
        let at = |t| v.real_at(t).map(|q| q.swing_rad);
        assert!((at(1_010_000).unwrap() - 0.1).abs() < 1e-12);
        assert!((at(1_030_000).unwrap() - 0.3).abs() < 1e-12);
        // A repeated sample time keeps the first.
        assert!((at(1_020_000).unwrap() - 0.2).abs() < 1e-12);
        assert_eq!(at(1_060_000), Some(0.4));
        assert_eq!(at(2_000_000), None);
        assert_eq!(at(900_000), None);
    }
}
