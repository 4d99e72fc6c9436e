//! What the operator side holds of each camera: its model, the latest decoded picture with
//! the robot time it was captured and the local time it was shown, and the stream's figures;
//! shared between the receiving threads that write it and the window, the recorder and the
//! summary that read it. No IO: a lock around the latest state.

use std::sync::{Arc, Mutex};

use crate::stream::ReceiverStats;
use optics::camera::Camera;

/// One decoded picture.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Picture {
    pub width: u32,
    pub height: u32,
    /// RGB, row-major, top row first.
    pub rgb: Vec<u8>,
    /// When the camera took it, on the robot's clock (µs), where the stream says.
    pub capture_us: Option<u64>,
    /// When it was decoded, on the operator side's clock (µs).
    pub decoded_us: u64,
    /// Counts up with every new picture of this camera.
    pub serial: u64,
}

/// How long without a picture a stream counts as stopped and its last picture as stale: a
/// second, or three frame periods of a slow camera.
pub fn stale_after_us(rate_hz: f64) -> u64 {
    1_000_000u64.max((3e6 / rate_hz) as u64)
}

/// One camera's stream as received.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct FeedStats {
    pub receiver: ReceiverStats,
    pub pictures: u64,
    /// The stream's bitrate over the last second (kbit/s).
    pub kbit_s: f64,
    /// Why the last packet or picture was refused, where one was.
    pub last_error: Option<String>,
    /// Pictures of a size other than the camera's: refused, the last good one kept.
    pub wrong_size: u64,
    /// Datagrams that failed the link key's check.
    pub unauthenticated: u64,
    /// Key frames asked of the sender after a loss (picture loss indications sent).
    pub key_requests: u64,
    /// The latest picture's overlay error (px), where measured.
    pub overlay_px: Option<f64>,
    /// Times the stream stopped (no picture for a second or three frame periods).
    pub stalls: u64,
    /// What the frames' repairs did, where the sender sends them.
    pub repair: Option<crate::fec::FecStats>,
    /// What the requests for lost packets did, where the sender retransmits.
    pub nack: Option<crate::rtx::NackStats>,
    /// Padding-only packets (the sender's probes for room): counted for the feedback, not
    /// played.
    pub probes: u64,
}

/// One camera: its model, its latest picture and its stream's figures.
#[derive(Clone, Debug)]
pub struct Feed {
    pub camera: Camera,
    pub latest: Option<Arc<Picture>>,
    pub stats: FeedStats,
}

/// Every camera's feed, shared, and the robot's clock offset that dates their pictures.
#[derive(Clone, Debug, Default)]
pub struct Board {
    feeds: Arc<Mutex<Vec<Feed>>>,
    /// Robot clock minus the operator side's (µs), as the link's exchanges estimate it.
    offset_us: Arc<Mutex<Option<f64>>>,
}

impl Board {
    pub fn new(cameras: &[Camera]) -> Self {
        let feeds = Arc::new(Mutex::new(
            cameras
                .iter()
                .map(|c| Feed {
                    camera: c.clone(),
                    latest: None,
                    stats: FeedStats::default(),
                })
                .collect(),
        ));
        Self {
            feeds,
            offset_us: Arc::default(),
        }
    }

    /// Robot clock minus the operator side's (µs), where known.
    pub fn offset_us(&self) -> Option<f64> {
        self.offset_us.lock().ok().and_then(|o| *o)
    }

    pub fn set_offset_us(&self, offset_us: Option<f64>) {
        if let (Some(o), Ok(mut slot)) = (offset_us, self.offset_us.lock()) {
            *slot = Some(o);
        }
    }

    /// How old a picture captured at `capture_us` (robot clock) is at `now_us` (the operator
    /// side's), µs, where the offset is known.
    pub fn age_us(&self, capture_us: u64, now_us: u64) -> Option<f64> {
        Some(now_us as f64 + self.offset_us()? - capture_us as f64)
    }

    /// How many cameras it holds.
    pub fn len(&self) -> usize {
        self.feeds.lock().map_or(0, |f| f.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A copy of camera `k`'s feed (its picture shared, not copied).
    pub fn feed(&self, k: usize) -> Option<Feed> {
        self.feeds.lock().ok().and_then(|f| f.get(k).cloned())
    }

    /// Every camera's figures, by name.
    pub fn stats(&self) -> Vec<(String, FeedStats)> {
        self.feeds.lock().map_or_else(
            |_| Vec::new(),
            |f| {
                f.iter()
                    .map(|x| (x.camera.name.clone(), x.stats.clone()))
                    .collect()
            },
        )
    }

    /// Each camera's name and how old its latest picture is at `now_us` (the operator side's
    /// clock), seconds; None before its first dated picture or while the clocks' offset is
    /// unknown.
    pub fn picture_ages_s(&self, now_us: u64) -> Vec<(String, Option<f64>)> {
        self.feeds.lock().map_or_else(
            |_| Vec::new(),
            |f| {
                f.iter()
                    .map(|x| {
                        let capture_us = x.latest.as_ref().and_then(|p| p.capture_us);
                        let age_us = capture_us.and_then(|c| self.age_us(c, now_us));
                        (x.camera.name.clone(), age_us.map(|a| a * 1e-6))
                    })
                    .collect()
            },
        )
    }

    /// Changes camera `k`'s feed under the lock.
    pub fn update(&self, k: usize, f: impl FnOnce(&mut Feed)) {
        if let Ok(mut feeds) = self.feeds.lock()
            && let Some(feed) = feeds.get_mut(k)
        {
            f(feed);
        }
    }
}

/// The stream's freezes by the W3C's rule (webrtc-stats' `freezeCount`): a gap between two
/// shown pictures of at least max(3 × the mean of the last 30 gaps, that mean + 150 ms).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Freezes {
    pub count: u64,
    /// Their time together, and the longest (s).
    pub total_s: f64,
    pub longest_s: f64,
}

/// The freezes among pictures shown at `shown_us` (in order).
pub fn freezes(shown_us: &[u64]) -> Freezes {
    const MEAN_OF: usize = 30;
    let mut out = Freezes::default();
    let gaps: Vec<f64> = shown_us
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]) as f64 * 1e-6)
        .collect();
    for (k, &gap) in gaps.iter().enumerate() {
        let recent = &gaps[k.saturating_sub(MEAN_OF)..k];
        if recent.is_empty() {
            continue;
        }
        let mean = recent.iter().sum::<f64>() / recent.len() as f64;
        if gap >= (3.0 * mean).max(mean + 0.150) {
            out.count += 1;
            out.total_s += gap;
            out.longest_s = out.longest_s.max(gap);
        }
    }
    out
}

#[cfg(test)]
mod freeze_tests {
    use super::*;

    #[test]
    fn a_gap_past_the_w3c_rule_is_a_freeze_and_a_short_one_is_not() {
        // 30 fps: 33 ms gaps. 160 ms is over 3 × 33 = 100 but under 33 + 150 = 183: not a
        // freeze; 200 ms is over both.
        let mut t = 0;
        let mut shown = Vec::new();
        let mut at = |gap_ms: u64, shown: &mut Vec<u64>| {
            t += gap_ms * 1000;
            shown.push(t);
        };
        for _ in 0..40 {
            at(33, &mut shown);
        }
        at(160, &mut shown);
        for _ in 0..40 {
            at(33, &mut shown);
        }
        assert_eq!(freezes(&shown).count, 0);
        at(200, &mut shown);
        let f = freezes(&shown);
        assert_eq!(f.count, 1);
        assert!((f.longest_s - 0.2).abs() < 1e-9 && (f.total_s - 0.2).abs() < 1e-9);
        assert_eq!(freezes(&[]), Freezes::default());
    }
}
