//! The site's sensors and what each sends the station, through the link, sealed with its key:
//! the simulated cameras (this file, `capture`, `send`, `keyframe_requests`), the simulated depth
//! sensor with the registration beside it (`depth_sensor`), and the registration beside a real
//! depth camera's ROS 2 driver (`depth_site`). A new sensor's site side goes here; what the
//! station does with what it sends is in `site-view`.
//!
//! The cameras: at each camera's rate the site's latest ground truth (the
//! machine's joints and the bricks, stamped on the robot's clock) is rendered from the
//! camera's pose and intrinsics with the headless renderer, encoded as H.264 and packetized
//! as RTP with the capture time; a second thread holds the packets in the link's delay line
//! (the same delay, jitter and loss model as commands and telemetry) and sends each camera's
//! stream to its own UDP port. Beyond loopback every packet is sealed with the link's key, or
//! the cameras refuse to start.

pub mod capture;
pub mod depth_sensor;
pub mod depth_site;
mod keyframe_requests;
mod rate;
pub use rate::{DepthRate, RatePoint, RateReport, RateSampler};
mod send;
pub use send::camera_keys;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use kinematics::{MachineJoints, Robot};
use optics::camera::Camera;
use serde::Serialize;
use wire::auth::Key;
use wire::conditioner::Impairment;

/// What a datagram of `len` bytes takes on the air, with `protection` bytes added to it
/// (a seal's or SRTP's).
pub(crate) fn on_air(len: usize, protection: usize) -> usize {
    wire::radio::on_air_bytes(len + protection)
}

/// The bytes SRTP adds to each camera packet, where the cameras' packets are `protected`.
pub(crate) fn srtp_protection(protected: bool) -> usize {
    if protected { video::srtp::OVERHEAD } else { 0 }
}

/// What a camera sees at one instant: the site's ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SiteSample {
    /// On the robot's clock.
    pub t_us: u64,
    pub joints: MachineJoints,
    /// Each brick's x, y, z (bottom face centre) and yaw about +y.
    pub bricks: Vec<[f64; 4]>,
    /// The gripper holds a brick.
    pub grasped: bool,
}

/// A frame as rendered, before encoding: what a quality measurement compares the received
/// video against.
#[derive(Clone, Debug)]
pub struct Rendered {
    pub camera: usize,
    pub capture_us: u64,
    pub rgb: Arc<Vec<u8>>,
    /// Encoded and sent (not skipped by the encoder's rate control).
    pub sent: bool,
}

/// The simulated cameras' options.
#[derive(Clone, Debug)]
pub struct CameraOptions {
    pub cameras: Vec<Camera>,
    /// Where each camera's stream goes, in `cameras`' order (one port each, as its SDP says).
    pub peers: Vec<SocketAddr>,
    /// The link's key: with one, each packet is sealed with it; without, the streams go only
    /// to loopback.
    pub key: Option<Key>,
    pub impairment: Impairment,
    /// The radio the machine's flows share, where one is modelled: the streams queue for its
    /// uplink with the telemetry, and the feedback for the way back.
    pub radio: Option<wire::radio::RadioLink>,
    pub seed: u64,
    pub bitrate_bps: u32,
    /// The encoders' temporal layers (`video::codec::EncoderSettings::temporal_layers`).
    pub temporal_layers: u8,
    /// Rate control: each camera's bitrate from the room the operator side's arrival
    /// reports show (None: each at `bitrate_bps`).
    pub rate_control: Option<congestion::RateConfig>,
    /// Each frame's repair packets (`[video.fec]`), where they are sent.
    pub fec: Option<video::fec::FecConfig>,
    /// Retransmissions of what a receiver's NACKs ask for (`[video.nack]`), where they are
    /// sent.
    pub nack: Option<video::rtx::NackConfig>,
    /// 4 for anti-aliased frames (as a real lens blurs edges), 1 for none.
    pub msaa_samples: u32,
    /// Where each rendered frame is also handed (bounded: a full queue drops it).
    pub tap: Option<SyncSender<Rendered>>,
}

/// Why the cameras could not start.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("{0}")]
    Camera(String),
    #[error("{cameras} cameras but {peers} destinations")]
    Peers { cameras: usize, peers: usize },
    #[error(
        "camera {camera}: {peer} is beyond loopback and there is no link key to seal its stream with"
    )]
    Unauthenticated { camera: String, peer: SocketAddr },
    #[error("the meshes: {0}")]
    Meshes(String),
    #[error("the renderer: {0}")]
    Render(#[from] render::RenderError),
    #[error("the encoder: {0}")]
    Video(#[from] video::VideoError),
    #[error("the link key: {0}")]
    Key(#[from] wire::auth::KeyError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
}

/// One camera's counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CameraStats {
    pub frames_rendered: u64,
    /// Frames encoded and handed to the link.
    pub frames_sent: u64,
    /// Frames the encoder's rate control skipped to hold the bitrate.
    pub frames_skipped: u64,
    /// Frames due while the thread was still busy with earlier ones: not rendered.
    pub frames_late: u64,
    pub key_frames: u64,
    /// Repair packets sent after the frames, and their bytes (before protection).
    pub repairs: u64,
    pub repair_bytes: u64,
    /// Key frames the operator side asked for (picture loss indications taken).
    pub key_requests: u64,
    /// What the receiver's NACKs asked for and what was sent again.
    pub retransmissions: video::rtx::RtxStats,
    pub packets: u64,
    pub bytes: u64,
    pub send_errors: u64,
    /// Time spent rendering and reading back, and encoding (s).
    pub render_s: f64,
    pub encode_s: f64,
}

impl CameraOptions {
    /// Checks each camera, its destination, and that a stream beyond loopback can be sealed.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.cameras.len() != self.peers.len() {
            return Err(CameraError::Peers {
                cameras: self.cameras.len(),
                peers: self.peers.len(),
            });
        }
        for (c, peer) in self.cameras.iter().zip(&self.peers) {
            c.validate().map_err(CameraError::Camera)?;
            let centred = (c.intrinsics.cx_px - 0.5 * f64::from(c.intrinsics.width_px)).abs()
                < 1e-6
                && (c.intrinsics.cy_px - 0.5 * f64::from(c.intrinsics.height_px)).abs() < 1e-6
                && (c.intrinsics.fx_px - c.intrinsics.fy_px).abs() < 1e-6;
            if !centred {
                return Err(CameraError::Camera(format!(
                    "camera {}: a simulated camera has square pixels and its principal point at the centre",
                    c.name
                )));
            }
            if self.key.is_none() && !peer.ip().is_loopback() {
                return Err(CameraError::Unauthenticated {
                    camera: c.name.clone(),
                    peer: *peer,
                });
            }
        }
        Ok(())
    }
}

/// The running cameras: a capture thread and a send thread.
#[derive(Debug)]
pub struct SiteCameras {
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<Vec<CameraStats>>>,
    threads: Vec<JoinHandle<()>>,
    rate: Option<rate::SharedRate>,
    /// Each camera's stream as it is sent: where to, its SSRC and its SRTP key.
    descriptions: Vec<video::sdp::StreamDescription>,
    feedback_address: SocketAddr,
}

/// How many datagrams may wait between the capture and the send thread: several key frames.
const PACKET_QUEUE: usize = 4096;
/// NACKs that may wait for the send thread (a full queue drops the newest: the receiver asks
/// again).
const NACK_QUEUE: usize = 256;

/// The cameras' RTP synchronisation sources, drawn at random for each start (RFC 3550 §8.1):
/// SRTP's key stream is the key's and the SSRC's, so a restarted sender under the same key
/// must not take the SSRCs it had (RFC 3711 §9.1).
fn draw_ssrcs(n: usize) -> Vec<u32> {
    let mut ssrcs: Vec<u32> = Vec::with_capacity(n);
    while ssrcs.len() < n {
        let s = rand::random::<u32>();
        if s != 0 && !ssrcs.contains(&s) {
            ssrcs.push(s);
        }
    }
    ssrcs
}

/// Each camera's stream as the options and the drawn SSRCs send it.
fn describe(
    o: &CameraOptions,
    (ssrcs, rtx_ssrcs): (&[u32], &[u32]),
) -> Result<Vec<video::sdp::StreamDescription>, CameraError> {
    o.cameras
        .iter()
        .zip(&o.peers)
        .zip(ssrcs.iter().zip(rtx_ssrcs))
        .map(|((c, peer), (ssrc, rtx_ssrc))| {
            Ok(video::sdp::StreamDescription {
                rtx: o
                    .nack
                    .filter(|n| n.enabled)
                    .map(|_| video::sdp::Retransmission {
                        payload_type: video::rtx::RTX_PAYLOAD_TYPE,
                        ssrc: Some(*rtx_ssrc),
                    }),
                srtp: o
                    .key
                    .as_ref()
                    .map(|k| camera_keys(k, &c.name))
                    .transpose()?,
                ssrc: Some(*ssrc),
                ..video::sdp::StreamDescription::of_camera(&c.name, *peer)
            })
        })
        .collect()
}

impl SiteCameras {
    /// Starts the cameras; `sample` gives the site's latest ground truth (None before the
    /// machine's first).
    pub fn start(
        robot: Robot,
        options: CameraOptions,
        sample: impl Fn() -> Option<SiteSample> + Send + 'static,
    ) -> Result<Self, CameraError> {
        options.validate()?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(vec![
            CameraStats::default();
            options.cameras.len()
        ]));
        let (tx, rx) = sync_channel(PACKET_QUEUE);
        let force_key: Arc<Vec<AtomicBool>> = Arc::new(
            options
                .cameras
                .iter()
                .map(|_| AtomicBool::new(false))
                .collect(),
        );
        let names: Vec<&str> = options.cameras.iter().map(|c| c.name.as_str()).collect();
        let rate = options
            .rate_control
            .as_ref()
            .map(|c| rate::SharedRate::new(c, &names))
            .transpose()?;
        // Each camera's stream, its repairs', its probes' (padding the send thread numbers
        // itself, as it paces them) and its retransmissions'.
        let n = options.cameras.len();
        let mut ssrcs = draw_ssrcs(4 * n);
        let rtx_ssrcs = ssrcs.split_off(3 * n);
        let probe_ssrcs = ssrcs.split_off(2 * n);
        let repair_ssrcs = ssrcs.split_off(n);
        let descriptions = describe(&options, (&ssrcs, &rtx_ssrcs))?;
        let (nack_tx, nack_rx) = sync_channel(NACK_QUEUE);
        let capture = capture::Capture::new(
            robot,
            &options,
            tx,
            (&ssrcs, &repair_ssrcs),
            (force_key.clone(), rate.clone()),
        )?;
        let send = send::Send::new(
            &options,
            (&descriptions, &probe_ssrcs),
            (rx, nack_rx),
            rate.clone(),
        )?;
        let feedback = keyframe_requests::KeyRequests::new(
            &options,
            send.socket()?,
            (ssrcs, force_key, rate.clone(), nack_tx),
        )?;
        let feedback_address = send.local_address()?;
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|source| CameraError::Io {
                    what: format!("starting {name}"),
                    source,
                })
        };
        let threads = vec![
            spawn("vcr-cam-render", {
                let (stop, stats) = (stop.clone(), stats.clone());
                Box::new(move || capture.run(&stop, &stats, sample))
            })?,
            spawn("vcr-cam-link", {
                let stats = stats.clone();
                Box::new(move || send.run(&stats))
            })?,
            spawn("vcr-cam-feedback", {
                let (stop, stats) = (stop.clone(), stats.clone());
                Box::new(move || feedback.run(&stop, &stats))
            })?,
        ];
        Ok(Self {
            stop,
            stats,
            threads,
            rate,
            descriptions,
            feedback_address,
        })
    }

    /// Camera `k`'s SDP as this sender sends it — its destination, its SSRC and, with a link
    /// key, its SRTP key — for a standard receiver there (GStreamer, ffmpeg).
    pub fn sdp(&self, k: usize) -> Option<String> {
        self.descriptions
            .get(k)
            .map(video::sdp::StreamDescription::write)
    }

    /// Where the cameras send from, and where their receivers' feedback (RTCP) goes.
    pub fn feedback_address(&self) -> SocketAddr {
        self.feedback_address
    }

    /// Rate control's state as it goes, where it runs.
    pub fn rate_sampler(&self) -> Option<RateSampler> {
        let names = self.descriptions.iter().map(|d| d.name.clone()).collect();
        self.rate.clone().map(|r| RateSampler::new(r, names))
    }

    /// The depth image's part in rate control, where it runs: its weight is `priorities`'
    /// entry for the sensor `name` (1 if not named).
    pub fn depth_rate(&self, config: &congestion::RateConfig, name: &str) -> Option<DepthRate> {
        let weight = config.demand(name).weight;
        self.rate.clone().map(|r| DepthRate::new(r, weight))
    }

    /// What rate control did, where it runs.
    pub fn rate_report(&self) -> Option<RateReport> {
        self.rate.as_ref().map(rate::SharedRate::report)
    }

    /// Each camera's counts so far.
    pub fn stats(&self) -> Vec<CameraStats> {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Stops both threads (packets still in the delay line are dropped) and gives the counts.
    pub fn stop(self) -> Vec<CameraStats> {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.threads {
            let _ = t.join();
        }
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }
}
