//! The capture thread: each camera at its rate renders the site's latest ground truth from
//! its pose, encodes the frame and hands its RTP packets, stamped with the truth's robot time,
//! to the send thread.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kinematics::Robot;
use nalgebra::Isometry3;
use optics::camera::Camera;
use render::Renderer;
use render::camera::CameraView;
use render::content::{robot_items, world_items};
use video::codec::{EncoderSettings, H264Encoder};
use video::fec::FecSender;
use video::stream::RtpSender;

use crate::{CameraError, CameraOptions, CameraStats, Rendered, SiteSample};

/// A datagram for the send thread: which camera's stream, and its bytes.
pub(crate) type Datagram = (usize, Vec<u8>);

/// One camera's encoder, packetizer and schedule.
struct Stream {
    camera: Camera,
    encoder: H264Encoder,
    sender: RtpSender,
    /// The frames' repairs, where they are sent.
    repair: Option<FecSender>,
    period: Duration,
    next: Instant,
    /// The encoder's aim now (bit/s), and which frames go under rate control's share of them.
    bitrate_bps: u32,
    frames: crate::rate::FrameShare,
    /// What its frames came to on the air (repairs, headers and the seal with them) against
    /// the encoder's bytes, lately: its share of the rate is in bits on the air.
    air_ratio: f64,
}

impl Stream {
    /// A frame of `encoded` bytes went as `packets` (repairs among them), each with
    /// `protection` bytes of seal to come.
    fn note_air(&mut self, encoded: usize, packets: &[Vec<u8>], protection: usize) {
        let on_air: usize = packets
            .iter()
            .map(|p| crate::on_air(p.len(), protection))
            .sum();
        let ratio = on_air as f64 / encoded.max(1) as f64;
        self.air_ratio += AIR_RATIO_GAIN * (ratio.clamp(1.0, MAX_AIR_RATIO) - self.air_ratio);
    }
}

/// The air ratio follows each frame by this much (about the last ten frames').
const AIR_RATIO_GAIN: f64 = 0.1;
/// A frame's repairs and headers cost at most this many times its bytes (a small frame's one
/// repair doubles it).
const MAX_AIR_RATIO: f64 = 4.0;

pub(crate) struct Capture {
    robot: Robot,
    renderer: Renderer,
    streams: Vec<Stream>,
    msaa_samples: u32,
    out: SyncSender<Datagram>,
    tap: Option<SyncSender<Rendered>>,
    /// Set by the feedback thread: the camera's next frame is a key frame.
    force_key: Arc<Vec<AtomicBool>>,
    /// Rate control, where it runs: each camera's bitrate and share of frames.
    rate: Option<crate::rate::SharedRate>,
    /// The seal each packet will carry (bytes), where there is a key.
    protection: usize,
}

/// The site's bricks as the renderer places them.
pub fn brick_poses(bricks: &[[f64; 4]]) -> Vec<Isometry3<f64>> {
    bricks
        .iter()
        .map(collision::scene::base_from_brick)
        .collect()
}

/// The renderer's view of a camera with the swing at `swing_rad`.
pub fn camera_view(camera: &Camera, swing_rad: f64) -> CameraView {
    CameraView::from_optical(
        &camera.base_from_camera(swing_rad),
        camera.intrinsics.vertical_fov_rad(),
    )
}

/// Renders what `camera` sees of `sample`: RGB, row-major.
pub fn render_view(
    renderer: &mut Renderer,
    robot: &Robot,
    camera: &Camera,
    sample: &SiteSample,
    msaa_samples: u32,
) -> Result<Vec<u8>, CameraError> {
    let mut items = Vec::with_capacity(64);
    world_items(&brick_poses(&sample.bricks), &mut items);
    let q = &sample.joints;
    robot_items(
        robot,
        &robot.chain_angles(q),
        q.opening_rad,
        false,
        &mut items,
    );
    let view = camera_view(camera, q.swing_rad);
    let i = &camera.intrinsics;
    let image = renderer.render(&items, &view, i.width_px, i.height_px, msaa_samples)?;
    Ok(image.rgb())
}

impl Capture {
    pub(crate) fn new(
        robot: Robot,
        o: &CameraOptions,
        out: SyncSender<Datagram>,
        (ssrcs, repair_ssrcs): (&[u32], &[u32]),
        (force_key, rate): (Arc<Vec<AtomicBool>>, Option<crate::rate::SharedRate>),
    ) -> Result<Self, CameraError> {
        let meshes = assets::Meshes::load(None).map_err(|e| CameraError::Meshes(e.to_string()))?;
        let renderer = Renderer::new(|n| meshes.get(n).cloned())?;
        let now = Instant::now();
        let streams = o
            .cameras
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let settings = EncoderSettings {
                    bitrate_bps: o.bitrate_bps,
                    temporal_layers: o.temporal_layers,
                    ..EncoderSettings::for_rate(c.rate_hz)
                };
                Ok(Stream {
                    encoder: H264Encoder::new(
                        c.intrinsics.width_px,
                        c.intrinsics.height_px,
                        &settings,
                    )?,
                    sender: RtpSender::new(ssrcs[k]),
                    repair: o.fec.map(|c| FecSender::new(c, repair_ssrcs[k])),
                    period: Duration::from_secs_f64(1.0 / c.rate_hz),
                    next: now,
                    camera: c.clone(),
                    bitrate_bps: o.bitrate_bps,
                    frames: crate::rate::FrameShare::default(),
                    air_ratio: 1.0 + o.fec.map_or(0.0, |f| f.overhead),
                })
            })
            .collect::<Result<_, CameraError>>()?;
        Ok(Self {
            robot,
            renderer,
            streams,
            msaa_samples: o.msaa_samples,
            out,
            tap: o.tap.clone(),
            force_key,
            rate,
            // The send thread protects each packet with SRTP where there is a key.
            protection: crate::srtp_protection(o.key.is_some()),
        })
    }

    /// Runs until `stop`: each camera when due, the one most overdue first.
    pub(crate) fn run(
        mut self,
        stop: &AtomicBool,
        stats: &Mutex<Vec<CameraStats>>,
        sample: impl Fn() -> Option<SiteSample>,
    ) {
        while !stop.load(Ordering::SeqCst) {
            let Some((k, due)) = self
                .streams
                .iter()
                .enumerate()
                .map(|(k, s)| (k, s.next))
                .min_by_key(|(_, t)| *t)
            else {
                return;
            };
            let now = Instant::now();
            if due > now {
                std::thread::sleep((due - now).min(Duration::from_millis(20)));
                continue;
            }
            let s = &mut self.streams[k];
            s.next += s.period;
            let mut late = 0;
            while s.next <= now {
                s.next += s.period;
                late += 1;
            }
            let counts = match sample() {
                Some(site) => self.frame(k, &site),
                None => Ok(CameraStats::default()),
            };
            if let Ok(mut all) = stats.lock() {
                let c = &mut all[k];
                c.frames_late += late;
                match counts {
                    Ok(d) => {
                        c.frames_rendered += d.frames_rendered;
                        c.frames_sent += d.frames_sent;
                        c.frames_skipped += d.frames_skipped;
                        c.key_frames += d.key_frames;
                        c.repairs += d.repairs;
                        c.repair_bytes += d.repair_bytes;
                        c.render_s += d.render_s;
                        c.encode_s += d.encode_s;
                    }
                    Err(_) => c.send_errors += 1,
                }
            }
        }
    }

    /// Whether camera `k` takes this frame under rate control's share, its encoder aimed at
    /// its share of the rate.
    fn rate_controlled(&mut self, k: usize) -> Result<bool, CameraError> {
        let Some(share) = self.rate.as_ref().and_then(|r| r.share(k)) else {
            return Ok(true);
        };
        let s = &mut self.streams[k];
        // The share carries the frame's repairs, headers and seal too.
        let bps = (share.bps / s.air_ratio).round() as u32;
        // A change of less than 5 % is not worth the encoder's new aim.
        if bps.abs_diff(s.bitrate_bps) > s.bitrate_bps / 20 {
            s.encoder.set_bitrate(bps)?;
            s.bitrate_bps = bps;
        }
        Ok(s.frames.admit(share.frame_share))
    }

    /// Renders, encodes and hands on one frame of camera `k`; what it counted.
    fn frame(&mut self, k: usize, site: &SiteSample) -> Result<CameraStats, CameraError> {
        let mut d = CameraStats::default();
        if !self.rate_controlled(k)? {
            d.frames_skipped = 1;
            return Ok(d);
        }
        let t0 = Instant::now();
        let s = &mut self.streams[k];
        let rgb = render_view(
            &mut self.renderer,
            &self.robot,
            &s.camera,
            site,
            self.msaa_samples,
        )?;
        let t1 = Instant::now();
        d.frames_rendered = 1;
        d.render_s = (t1 - t0).as_secs_f64();
        let key = self.force_key[k].swap(false, Ordering::SeqCst);
        let encoded = s.encoder.encode(&rgb, key)?;
        d.encode_s = t1.elapsed().as_secs_f64();
        if let Some(tap) = &self.tap {
            let _ = tap.try_send(Rendered {
                camera: k,
                capture_us: site.t_us,
                rgb: Arc::new(rgb),
                sent: encoded.is_some(),
            });
        }
        let Some(au) = encoded else {
            d.frames_skipped = 1;
            return Ok(d);
        };
        d.key_frames = u64::from(au.key);
        d.frames_sent = 1;
        let mut packets = s.sender.packetize(&au.annexb, site.t_us)?;
        if let Some(fec) = &mut s.repair {
            let repairs = fec.protect(&packets)?;
            d.repairs = repairs.len() as u64;
            d.repair_bytes = repairs.iter().map(|r| r.len() as u64).sum();
            packets.extend(repairs);
        }
        s.note_air(au.annexb.len(), &packets, self.protection);
        for p in packets {
            match self.out.try_send((k, p)) {
                // The send thread is far behind: this packet is lost, as on a full link.
                Ok(()) | Err(TrySendError::Full(_)) => {}
                Err(TrySendError::Disconnected(_)) => return Ok(d),
            }
        }
        Ok(d)
    }
}
