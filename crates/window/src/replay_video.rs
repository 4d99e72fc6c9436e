//! A recording's site video in the window: each camera's recorded pictures (H.264 access
//! units by their arrival on the recording's clock) decoded to the timeline's position onto
//! the board the site view shows: frame by frame while it plays, and from the last key frame
//! before the position after a seek.

use std::sync::Arc;

use optics::camera::Camera;
use video::VideoError;
use video::board::{Board, Picture};
use video::codec::H264Decoder;
use video::stream::has_idr;

/// One camera as a recording holds it: its calibration and its pictures, in time order.
#[derive(Clone, Debug)]
pub struct CameraRecording {
    pub camera: Camera,
    /// When each arrived (µs on the recording's clock) and its access unit (Annex B).
    pub frames: Vec<(u64, Vec<u8>)>,
}

struct Decoding {
    frames: Vec<(u64, Vec<u8>)>,
    decoder: H264Decoder,
    /// How many of `frames` the decoder has taken.
    next: usize,
    serial: u64,
}

/// Every recorded camera, and where each is decoded to.
pub struct ReplayVideo {
    board: Board,
    tracks: Vec<Decoding>,
}

impl std::fmt::Debug for ReplayVideo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayVideo")
            .field("cameras", &self.tracks.len())
            .finish_non_exhaustive()
    }
}

/// Further ahead than this many frames, a jump decodes from the key frame before it instead.
const DECODE_AHEAD: usize = 32;

impl ReplayVideo {
    /// None where the recording has no camera.
    pub fn new(mut cameras: Vec<CameraRecording>) -> Result<Option<Self>, VideoError> {
        if cameras.is_empty() {
            return Ok(None);
        }
        let board = Board::new(&cameras.iter().map(|c| c.camera.clone()).collect::<Vec<_>>());
        let tracks = cameras
            .iter_mut()
            .map(|c| {
                c.frames.sort_by_key(|(t, _)| *t);
                Ok(Decoding {
                    frames: std::mem::take(&mut c.frames),
                    decoder: H264Decoder::new()?,
                    next: 0,
                    serial: 0,
                })
            })
            .collect::<Result<_, VideoError>>()?;
        Ok(Some(Self { board, tracks }))
    }

    pub fn board(&self) -> Board {
        self.board.clone()
    }

    /// Puts each camera's picture at `t_us` (the recording's clock) on the board, stamped as
    /// decoded at `now_us`.
    pub fn show(&mut self, t_us: u64, now_us: u64) {
        for (k, track) in self.tracks.iter_mut().enumerate() {
            let target = track.frames.partition_point(|(t, _)| *t <= t_us);
            if target == 0 {
                continue;
            }
            if target < track.next || target - track.next > DECODE_AHEAD {
                // Back, or far ahead: from the last key frame at or before the position.
                let key = track.frames[..target]
                    .iter()
                    .rposition(|(_, au)| has_idr(au))
                    .unwrap_or(0);
                match H264Decoder::new() {
                    Ok(d) => track.decoder = d,
                    Err(_) => continue,
                }
                track.next = key;
            }
            // Every picture the timeline passes is decoded and counted; the window shows the
            // newest, however many a slow frame passed.
            let (mut shown, mut decoded) = (None, 0);
            while track.next < target {
                if let Ok(Some(p)) = track.decoder.decode(&track.frames[track.next].1) {
                    shown = Some(p);
                    decoded += 1;
                }
                track.next += 1;
            }
            if let Some(p) = shown {
                track.serial += 1;
                let picture = Arc::new(Picture {
                    width: p.width,
                    height: p.height,
                    rgb: p.rgb,
                    capture_us: None,
                    decoded_us: now_us,
                    serial: track.serial,
                });
                self.board.update(k, |f| {
                    f.latest = Some(picture);
                    f.stats.pictures += decoded;
                });
            }
        }
    }
}
