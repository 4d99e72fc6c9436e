//! The site's video on the operator side: a socket and a named thread per camera that
//! receives its RTP stream (sealed with the link's key from the simulated robot, plain from a
//! real camera its SDP describes), reassembles and decodes each picture, puts it on the
//! board the window reads, and records it as `foxglove.CompressedVideo` with the camera's
//! calibration; and, with the simulated robot, its cameras rendering the site's ground truth.
//! A bad packet, a stream that stops or a picture of the wrong size is counted and named on
//! the board; the last good picture stays, and nothing else is touched.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::SiteViewError;
use crate::fleet_video::SharedGate;
use control::records::{CameraInfo, Record, RecordSender};
use control::stats::Samples;
use kinematics::Robot;
use optics::camera::Camera;
use robot_sim::site::SiteWatch;
use serde::Serialize;
use site_sensors::{CameraOptions, CameraStats, SiteCameras, SiteSample};
use video::board::{Board, FeedStats, Picture};
use video::codec::H264Decoder;
use video::fec::FecReceiver;
use video::rtx::{NackConfig, NackList};
use video::sdp::StreamDescription;
use video::srtp::SrtpReceiver;
use video::stream::{PAYLOAD_TYPE, RtpReceiver};
use wire::auth::{Direction, Key, Sealer, seal_datagram};
use wire::{Clock as _, MonotonicClock};

use config::Config;

/// The simulated robot's side of its cameras and depth sensor: the truth they render and the
/// link's key.
#[derive(Debug, Clone)]
pub struct SimSensors {
    pub watch: SiteWatch,
    pub key: Key,
    /// The radio the simulated machine's flows share, where one is modelled.
    pub radio: Option<wire::radio::RadioLink>,
}

impl SimSensors {
    /// The site's latest truth as the simulated cameras and depth sensor take it (None before
    /// the machine's first tick, or while its joints are unknown).
    pub fn sampler(&self) -> impl Fn() -> Option<SiteSample> + Send + 'static {
        let watch = self.watch.clone();
        move || {
            let t = watch.latest()?;
            Some(SiteSample {
                t_us: t.t_us,
                joints: t.joints?,
                bricks: t.bricks,
                grasped: t.grasped,
            })
        }
    }
}

/// One camera's figures at the end of a run.
#[derive(Clone, Debug, Serialize)]
pub struct CameraSummary {
    pub name: String,
    /// `simulated`, or the SDP file of a real camera.
    pub source: String,
    #[serde(flatten)]
    pub feed: FeedStats,
    /// Capture to decoded on the operator side (ms): p50, p95, max. Includes the link's
    /// delay; `added_ms` is beyond it.
    pub age_ms: Option<[f64; 3]>,
    /// The age beyond the link's configured one-way delay (ms): p50, p95, max (simulated).
    pub added_ms: Option<[f64; 3]>,
    /// The simulated camera's own counts: frames rendered, skipped, late; time rendering and
    /// encoding.
    pub sim: Option<CameraStats>,
    /// The stream's freezes (the W3C's rule).
    pub freezes: video::board::Freezes,
    /// When each picture was shown (the station's clock, µs; the first hour).
    #[serde(skip)]
    pub shown_us: Vec<u64>,
    /// The overlay error: the model's silhouette from this camera's calibration against the
    /// picture's edges (px), still and moving.
    pub overlay: Option<crate::overlay_watch::OverlaySummary>,
    /// A camera over the fleet: how often, and how long, its pictures were paused for the
    /// link's sake.
    pub link_first: Option<fleet::picture_gate::GateStats>,
}

/// The running video: the board, the receiving threads and the simulated cameras.
#[derive(Debug)]
pub struct SiteVideo {
    pub board: Board,
    stop: Arc<AtomicBool>,
    receivers: Vec<Receiver>,
    cameras: Option<SiteCameras>,
    one_way_delay_ms: Option<f64>,
    overlay: Option<crate::overlay_watch::Overlay>,
    clock: MonotonicClock,
    arrivals: Arc<Mutex<Arrivals>>,
}

/// The simulated depth image's part in the cameras' rate control: its share on the machine's
/// side, and on the station's the record of arrivals its numbered datagrams go into, reported
/// with the cameras' (the numbers run across every stream).
#[derive(Clone, Debug)]
pub struct DepthUplink {
    pub rate: site_sensors::DepthRate,
    pub arrivals: DepthArrivals,
}

/// Where the depth receiver notes each numbered datagram's arrival.
#[derive(Clone, Debug)]
pub struct DepthArrivals(Arc<Mutex<Arrivals>>);

/// The source the depth's arrivals are recorded under (the report's media source; the
/// numbers are the transport's, whatever the stream).
const DEPTH_SOURCE: u32 = u32::from_be_bytes(*b"VCRD");

impl DepthArrivals {
    /// The datagram numbered `seq` arrived at `now_us` (the station's clock).
    pub fn record(&self, seq: u16, now_us: u64) {
        if let Ok(mut a) = self.0.lock() {
            a.recorder.record(DEPTH_SOURCE, seq, now_us);
        }
    }
}

/// A camera's receiving thread: its name, its source's label, its pictures' ages, and which of
/// the simulated cameras it is, where it is one.
#[derive(Debug)]
struct Receiver {
    name: String,
    source: String,
    thread: JoinHandle<()>,
    pictures: Arc<Mutex<ShownPictures>>,
    simulated: Option<usize>,
    /// A camera over the fleet: its picture gate.
    gate: Option<SharedGate>,
}

/// A camera's pictures as they were shown: their ages (ms), and when.
#[derive(Debug)]
struct ShownPictures {
    ages_ms: Samples,
    at_us: Vec<u64>,
}

/// The shown pictures' times kept: the first hour of two cameras at 30 frames a second.
const SHOWN_KEPT: usize = 1 << 17;

impl ShownPictures {
    fn new() -> Self {
        Self {
            ages_ms: Samples::new(1 << 14),
            at_us: Vec::with_capacity(SHOWN_KEPT),
        }
    }

    fn push(&mut self, at_us: u64, age_us: Option<f64>) {
        if let Some(a) = age_us {
            self.ages_ms.push(a * 1e-3);
        }
        if self.at_us.len() < SHOWN_KEPT {
            self.at_us.push(at_us);
        }
    }
}

/// Where a camera's stream comes from.
#[derive(Debug)]
enum StreamSource {
    Simulated,
    Sdp(StreamDescription, String),
    /// The machine's own camera of this name over the fleet's Zenoh session, its SDP taken
    /// from the machine's announcement.
    Fleet,
}

/// A receiving thread's state between packets.
struct Playing {
    rx: RtpReceiver,
    decoder: H264Decoder,
    /// The frames' repairs and the order of packets, where the sender sends repairs or
    /// retransmits.
    repair: Option<FecReceiver>,
    /// The requests for lost packets, where the sender retransmits, and how long a gap is
    /// held without them.
    nack: Option<NackList>,
    hold_us: u64,
    serial: u64,
    last_request_us: Option<u64>,
    /// When the last picture came, and whether the stream has been called stopped since.
    last_picture_us: u64,
    stalled: bool,
    /// The stream's bitrate over the last second.
    kbit_s: f64,
}

/// What each camera's receiving thread takes.
struct Receiving {
    k: usize,
    camera: Camera,
    socket: UdpSocket,
    /// The stream's SRTP context, where it is protected: its packets are taken only once
    /// each and only under its key.
    srtp: Option<SrtpReceiver>,
    /// The repairs, where the sender sends them (vcr's simulated cameras).
    repair: Option<video::fec::FecConfig>,
    /// Requests for lost packets and the retransmissions' payload type, where the sender
    /// retransmits (vcr's simulated cameras; a camera whose SDP offers rtx).
    nack: Option<(NackConfig, u8)>,
    /// The receiver's own source in its feedback (RFC 3550 §8.1: drawn at random).
    feedback_ssrc: u32,
    /// Seals the requests for a key frame sent back, where the stream is sealed: one sealer
    /// for every camera's receiver, so that no two number their datagrams alike.
    sealer: Option<Arc<Mutex<Sealer>>>,
    payload_type: u8,
    info: CameraInfo,
    board: Board,
    record: RecordSender,
    clock: MonotonicClock,
    stop: Arc<AtomicBool>,
    pictures: Arc<Mutex<ShownPictures>>,
    /// Where each new picture is offered for the overlay measurement.
    overlay: Option<SyncSender<(usize, Arc<Picture>)>>,
    /// Every camera's packets' arrivals, for the machine's rate control.
    arrivals: Arc<Mutex<Arrivals>>,
    /// A camera over the fleet: its picture gate, and the display whose round trip it reads.
    gate: Option<(SharedGate, control::records::Display)>,
}

/// The arrivals of every camera's packets that carry a transport-wide number, recorded
/// together as the numbers run across the streams, and reported to the sender each
/// [`REPORT_EVERY_US`] (as libwebrtc's transport feedback is).
#[derive(Debug)]
struct Arrivals {
    recorder: video::transport_cc::ArrivalRecorder,
    last_report_us: u64,
}

const REPORT_EVERY_US: u64 = 50_000;

fn bind(c: &Camera, source: &StreamSource) -> Result<UdpSocket, SiteViewError> {
    let at: SocketAddr = match source {
        StreamSource::Simulated | StreamSource::Fleet => ([127, 0, 0, 1], 0).into(),
        StreamSource::Sdp(d, _) => (d.address, d.port).into(),
    };
    let socket = UdpSocket::bind(at)
        .or_else(|_| UdpSocket::bind(SocketAddr::from(([0, 0, 0, 0], at.port()))))
        .map_err(SiteViewError::io(format!(
            "camera {}: binding {at}",
            c.name
        )))?;
    // Poll the stop flag between packets.
    socket.set_read_timeout(Some(Duration::from_millis(100)))?;
    Ok(socket)
}

/// The cameras a run will show, each with where its stream comes from, and their board.
#[derive(Debug)]
pub struct Plan {
    chosen: Vec<(Camera, StreamSource)>,
    pub board: Board,
}

/// What the configuration's `[video]` names for this run: each real camera its SDP describes,
/// with the simulated robot (`sim`) its simulated cameras, and over the fleet's link each
/// camera without an SDP of its own as the machine announces it. None where video is off or
/// there is no camera to show.
pub fn plan(config: &Config, sim: bool) -> Result<Option<Plan>, SiteViewError> {
    if !config.video.enabled {
        return Ok(None);
    }
    let mut chosen = Vec::new();
    for c in &config.video.cameras {
        match &c.sdp {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(SiteViewError::io(format!(
                    "camera {}: reading {path}",
                    c.name
                )))?;
                let d = StreamDescription::parse(&text).map_err(|source| SiteViewError::Sdp {
                    what: format!("camera {}: {path}", c.name),
                    source,
                })?;
                chosen.push((c.clone(), StreamSource::Sdp(d, path.clone())));
            }
            None if sim => chosen.push((c.clone(), StreamSource::Simulated)),
            None if config.fleet_machine().is_some() => {
                chosen.push((c.clone(), StreamSource::Fleet));
            }
            None => {}
        }
    }
    if chosen.is_empty() {
        return Ok(None);
    }
    let cameras: Vec<Camera> = chosen.iter().map(|(c, _)| c.clone()).collect();
    Ok(Some(Plan {
        board: Board::new(&cameras),
        chosen,
    }))
}

impl SiteVideo {
    /// Starts the cameras of a plan: the receivers of each, and with the simulated robot its
    /// simulated cameras.
    pub fn start(
        plan: Plan,
        config: &Config,
        robot: &Robot,
        sim: Option<SimSensors>,
        (record, display): (&RecordSender, &control::records::Display),
        clock: MonotonicClock,
    ) -> Result<Self, SiteViewError> {
        let Plan { chosen, board } = plan;
        let overlay = crate::overlay_watch::Overlay::start(
            robot.clone(),
            board.clone(),
            record.clone(),
            clock,
        )?;
        let stop = Arc::new(AtomicBool::new(false));
        let mut receivers = Vec::new();
        let mut simulated = Vec::new();
        let feedback_sealer = sim
            .as_ref()
            .map(|s| Sealer::starting_now(&s.key, Direction::VideoFeedback))
            .transpose()?
            .map(|s| Arc::new(Mutex::new(s)));
        let arrivals = Arc::new(Mutex::new(Arrivals {
            recorder: video::transport_cc::ArrivalRecorder::new(0),
            last_report_us: 0,
        }));
        for (k, (camera, source)) in chosen.into_iter().enumerate() {
            let socket = bind(&camera, &source)?;
            let sim_index = matches!(source, StreamSource::Simulated).then_some(simulated.len());
            if let StreamSource::Simulated = source {
                simulated.push((camera.clone(), socket.local_addr()?));
            }
            let (srtp, sealer, payload_type, label, nack) =
                source_terms(config, &camera, &source, sim.as_ref(), &feedback_sealer)?;
            let pictures = Arc::new(Mutex::new(ShownPictures::new()));
            let gate = matches!(source, StreamSource::Fleet).then(SharedGate::default);
            let r = Receiving {
                k,
                info: crate::camera_frames::camera_info(robot, &camera),
                camera: camera.clone(),
                socket,
                srtp,
                repair: matches!(source, StreamSource::Simulated)
                    .then_some(config.video.fec)
                    .filter(|c| c.enabled),
                nack,
                feedback_ssrc: rand::random::<u32>() | 1,
                sealer,
                payload_type,
                board: board.clone(),
                record: record.clone(),
                clock,
                stop: stop.clone(),
                pictures: pictures.clone(),
                overlay: Some(overlay.pictures.clone()),
                arrivals: arrivals.clone(),
                gate: gate.clone().map(|g| (g, display.clone())),
            };
            let fleet = matches!(source, StreamSource::Fleet).then(|| config.link.zenoh.clone());
            let thread = std::thread::Builder::new()
                .name(format!("vcr-video-{}", camera.name))
                .spawn(move || match fleet {
                    Some(settings) => r.run_from_fleet(&settings),
                    None => r.run(),
                })
                .map_err(SiteViewError::io("starting a camera's receiver"))?;
            receivers.push(Receiver {
                name: camera.name.clone(),
                source: label,
                thread,
                pictures,
                simulated: sim_index,
                gate,
            });
        }
        let cameras = match (sim, simulated.is_empty()) {
            (Some(s), false) => Some(start_sim_cameras(config, robot, s, simulated)?),
            _ => None,
        };
        Ok(Self {
            board,
            stop,
            receivers,
            one_way_delay_ms: cameras.as_ref().map(|_| config.sim.delay_ms),
            cameras,
            overlay: Some(overlay),
            clock,
            arrivals,
        })
    }

    /// The depth image's part in the simulated cameras' rate control, where it runs.
    pub fn depth_uplink(&self, config: &Config) -> Option<DepthUplink> {
        let rate = self
            .cameras
            .as_ref()?
            .depth_rate(&config.video.rate_control, &config.depth.sensor.name)?;
        Some(DepthUplink {
            rate,
            arrivals: DepthArrivals(self.arrivals.clone()),
        })
    }

    /// The simulated cameras' rate control as it goes, where it runs.
    pub fn uplink(&self) -> Option<site_sensors::RateSampler> {
        self.cameras.as_ref().and_then(SiteCameras::rate_sampler)
    }

    /// Where the link thread hands the telemetry for the overlay measurement.
    pub fn telemetry_tap(&self) -> Option<SyncSender<wire::protocol::Telemetry>> {
        self.overlay.as_ref().map(|o| o.telemetry.clone())
    }

    /// Stops the cameras and the receivers; each camera's figures, and what the simulated
    /// cameras' rate control did where it ran.
    pub fn stop(self) -> (Vec<CameraSummary>, Option<site_sensors::RateReport>) {
        let now_us = self.clock.now_us();
        let rate = self.cameras.as_ref().and_then(SiteCameras::rate_report);
        let sim = self.cameras.map(SiteCameras::stop).unwrap_or_default();
        self.stop.store(true, Ordering::SeqCst);
        let overlay = self
            .overlay
            .map(crate::overlay_watch::Overlay::stop)
            .unwrap_or_default();
        let stats = self.board.stats();
        let mut out = Vec::new();
        for (k, r) in self.receivers.into_iter().enumerate() {
            let _ = r.thread.join();
            let (ages, shown_us) = r
                .pictures
                .lock()
                .map(|p| (p.ages_ms.sorted(), p.at_us.clone()))
                .unwrap_or_default();
            let added: Vec<f64> = match (self.one_way_delay_ms, r.simulated) {
                (Some(d), Some(_)) => ages.iter().map(|a| a - d).collect(),
                _ => Vec::new(),
            };
            out.push(CameraSummary {
                name: r.name,
                feed: stats.get(k).map(|(_, s)| s.clone()).unwrap_or_default(),
                age_ms: control::stats::p50_p95_max(&ages),
                added_ms: control::stats::p50_p95_max(&added),
                overlay: overlay.get(k).cloned(),
                sim: r.simulated.map(|i| sim.get(i).copied().unwrap_or_default()),
                source: r.source,
                link_first: r
                    .gate
                    .as_ref()
                    .and_then(|g| g.lock().ok().map(|g| g.stats(now_us))),
                freezes: video::board::freezes(&shown_us),
                shown_us,
            });
        }
        (out, rate)
    }
}

/// What a camera's source gives its receiver: the SRTP context, the sealer of its feedback,
/// its payload type and its label in the summary.
type SourceTerms = (
    Option<SrtpReceiver>,
    Option<Arc<Mutex<Sealer>>>,
    u8,
    String,
    Option<(NackConfig, u8)>,
);

fn source_terms(
    config: &Config,
    camera: &Camera,
    source: &StreamSource,
    sim: Option<&SimSensors>,
    feedback_sealer: &Option<Arc<Mutex<Sealer>>>,
) -> Result<SourceTerms, SiteViewError> {
    let asked = |rtx: Option<u8>| {
        rtx.filter(|_| config.video.nack.enabled)
            .map(|pt| (config.video.nack, pt))
    };
    let (srtp, sealer, payload_type, label, nack) = match source {
        StreamSource::Simulated => {
            let keys = sim
                .map(|s| site_sensors::camera_keys(&s.key, &camera.name))
                .transpose()?;
            (
                keys,
                feedback_sealer.clone(),
                PAYLOAD_TYPE,
                "simulated".to_owned(),
                asked(Some(video::rtx::RTX_PAYLOAD_TYPE)),
            )
        }
        StreamSource::Sdp(d, path) => (
            d.srtp.clone(),
            None,
            d.payload_type,
            path.clone(),
            asked(d.rtx.map(|r| r.payload_type)),
        ),
        // Its SDP comes with the machine's announcement, once that is in.
        StreamSource::Fleet => (
            None,
            None,
            PAYLOAD_TYPE,
            format!("fleet {}", config.link.zenoh.machine),
            None,
        ),
    };
    let srtp = srtp
        .as_ref()
        .map(SrtpReceiver::new)
        .transpose()
        .map_err(|source| SiteViewError::Sdp {
            what: format!("camera {}: its SRTP key", camera.name),
            source,
        })?;
    Ok((srtp, sealer, payload_type, label, nack))
}

/// How often a receiver waiting for a key frame asks for one again: about a round trip.
const KEY_REQUEST_EVERY_US: u64 = 300_000;

/// The simulated robot's cameras, rendering its ground truth and sending to `to`.
fn start_sim_cameras(
    config: &Config,
    robot: &Robot,
    s: SimSensors,
    to: Vec<(Camera, SocketAddr)>,
) -> Result<SiteCameras, SiteViewError> {
    let (cameras, peers) = to.into_iter().unzip();
    let options = CameraOptions {
        cameras,
        peers,
        key: Some(s.key.clone()),
        impairment: config.sim.impairment(),
        radio: s.radio.clone(),
        seed: config.sim.seed,
        bitrate_bps: config.video.bitrate_kbit_s * 1000,
        temporal_layers: config.video.temporal_layers,
        rate_control: Some(config.video.rate_control.clone()).filter(|c| c.enabled),
        fec: Some(config.video.fec).filter(|c| c.enabled),
        nack: Some(config.video.nack).filter(|c| c.enabled),
        msaa_samples: config.video.msaa_samples,
        tap: None,
    };
    SiteCameras::start(robot.clone(), options, s.sampler()).map_err(|source| {
        SiteViewError::Simulated {
            what: "the simulated cameras",
            source,
        }
    })
}

impl Receiving {
    /// Sends the stream's sender a picture loss indication: it answers with a key frame.
    fn ask_for_key_frame(&mut self, media_ssrc: u32, to: SocketAddr) {
        let pli = video::stream::picture_loss_indication(self.feedback_ssrc, media_ssrc);
        if self.send_feedback(video::stream::compound(self.feedback_ssrc, &pli), to) {
            self.board.update(self.k, |f| f.stats.key_requests += 1);
        }
    }

    /// Sends the stream's sender an RTCP packet, sealed where the stream is; whether it went.
    fn send_feedback(&self, rtcp: Vec<u8>, to: SocketAddr) -> bool {
        let bytes = match &self.sealer {
            Some(s) => match s.lock() {
                Ok(mut s) => seal_datagram(&mut s, &rtcp),
                Err(_) => return false,
            },
            None => rtcp,
        };
        self.socket.send_to(&bytes, to).is_ok()
    }

    /// Records an authenticated packet's arrival at `now` where it carries a transport-wide
    /// number, and sends the report of the arrivals when one is due.
    fn note_arrival(&self, datagram: &[u8], now: u64, to: SocketAddr) {
        let Some((ssrc, seq)) = video::transport_cc::number_of(datagram) else {
            return;
        };
        let due = match self.arrivals.lock() {
            Ok(mut a) => {
                a.recorder.record(ssrc, seq, now);
                let due = now.saturating_sub(a.last_report_us) >= REPORT_EVERY_US;
                if due {
                    a.last_report_us = now;
                }
                due.then(|| a.recorder.feedback())
            }
            Err(_) => None,
        };
        for report in due.into_iter().flatten() {
            self.send_feedback(report, to);
        }
    }

    fn run(mut self) {
        let decoder = match H264Decoder::new() {
            Ok(d) => d,
            Err(e) => {
                let why = e.to_string();
                self.note_error(why);
                return;
            }
        };
        // Retransmissions need the jitter buffer the repairs' receiver is, repairs or not.
        let jitter = self
            .repair
            .or_else(|| self.nack.map(|_| video::fec::FecConfig::default()));
        if self.nack.is_some() {
            // Awake often enough to ask again on time while nothing comes.
            let _ = self
                .socket
                .set_read_timeout(Some(Duration::from_millis(10)));
        }
        let mut st = Playing {
            rx: RtpReceiver::new(self.payload_type),
            decoder,
            repair: jitter.map(|c| FecReceiver::new(self.payload_type, &c)),
            nack: self.nack.map(|(c, _)| NackList::new(&c)),
            hold_us: jitter.map_or(0, |c| (c.hold_ms * 1e3) as u64),
            serial: 0,
            last_request_us: None,
            last_picture_us: self.clock.now_us(),
            stalled: false,
            kbit_s: 0.0,
        };
        let mut recent: VecDeque<(u64, usize)> = VecDeque::new();
        let mut buf = vec![0u8; 65_536];
        let mut from = None;
        while !self.stop.load(Ordering::SeqCst) {
            let Ok((n, sender)) = self.socket.recv_from(&mut buf) else {
                let now = self.clock.now_us();
                // A gap given up on while nothing came.
                let due = st.repair.as_mut().map(|r| r.poll(now)).unwrap_or_default();
                if let Some(from) = from {
                    for p in due {
                        self.take(&mut st, &p, now, from);
                    }
                    self.ask_for_lost(&mut st, now, from);
                }
                self.watch_stall(&mut st, now);
                continue;
            };
            from = Some(sender);
            let now = self.clock.now_us();
            recent.push_back((now, n));
            while recent.front().is_some_and(|(t, _)| now - t > 1_000_000) {
                recent.pop_front();
            }
            st.kbit_s = recent.iter().map(|(_, b)| *b).sum::<usize>() as f64 * 8e-3;
            let opened = match &mut self.srtp {
                Some(o) => o.unprotect(&buf[..n]).map_err(|e| e.to_string()),
                None => Ok(buf[..n].to_vec()),
            };
            let datagram = match opened {
                Ok(d) => d,
                Err(why) => {
                    self.board.update(self.k, |f| {
                        f.stats.unauthenticated += 1;
                        f.stats.last_error = Some(format!("refused a packet: {why}"));
                    });
                    continue;
                }
            };
            self.note_arrival(&datagram, now, sender);
            if video::transport_cc::is_padding_only(&datagram) {
                self.board.update(self.k, |f| f.stats.probes += 1);
                continue;
            }
            let Some(datagram) = self.retransmitted(&mut st, datagram, now) else {
                continue;
            };
            let due = match st.repair.as_mut() {
                Some(r) => r.push(&datagram, now),
                None => vec![datagram],
            };
            for p in due {
                self.take(&mut st, &p, now, sender);
            }
            self.ask_for_lost(&mut st, now, sender);
        }
    }

    /// A retransmission turned back into the media packet it carries, and each media
    /// packet's number noted for the requests; None for a retransmission that is not one.
    fn retransmitted(&self, st: &mut Playing, datagram: Vec<u8>, now: u64) -> Option<Vec<u8>> {
        let (Some(list), Some((_, rtx_pt))) = (st.nack.as_mut(), self.nack) else {
            return Some(datagram);
        };
        let payload_type = datagram.get(1).map(|b| b & 0x7f);
        let seq = |d: &[u8]| d.get(2..4).map(|b| u16::from_be_bytes([b[0], b[1]]));
        if payload_type != Some(rtx_pt) {
            if payload_type == Some(self.payload_type)
                && let Some(s) = seq(&datagram)
            {
                list.on_media(s, now);
            }
            return Some(datagram);
        }
        // Before the stream's first packet there is nothing it could repair.
        let media_ssrc = st.rx.ssrc()?;
        match video::rtx::original_of(&datagram, media_ssrc, self.payload_type) {
            Ok(original) => {
                if let Some(s) = seq(&original) {
                    list.on_retransmission(s, datagram.len(), now);
                }
                Some(original)
            }
            Err(e) => {
                self.note_error(format!("refused a retransmission: {e}"));
                None
            }
        }
    }

    /// Asks the sender for the lost packets due a request, and holds gaps as long as the
    /// round trip its answers measure (where it fits the deadline).
    fn ask_for_lost(&self, st: &mut Playing, now: u64, to: SocketAddr) {
        let Some(list) = st.nack.as_mut() else {
            return;
        };
        if let Some(r) = st.repair.as_mut() {
            r.set_hold_us(list.hold_us(st.hold_us));
        }
        let due = list.due(now);
        if let (false, Some(ssrc)) = (due.is_empty(), st.rx.ssrc()) {
            let nack = video::rtx::nack(self.feedback_ssrc, ssrc, &due);
            self.send_feedback(video::stream::compound(self.feedback_ssrc, &nack), to);
        }
    }

    /// Why the last packet, frame or picture was not shown.
    fn note_error(&self, why: String) {
        self.board
            .update(self.k, |f| f.stats.last_error = Some(why));
    }

    /// The relay's gate: the pictures taken while the link's round trip allows, the camera's
    /// line saying why while they are not.
    fn picture_gate(&self) -> fleet_zenoh::camera_relay::PictureTaking {
        let Some((gate, display)) = self.gate.clone() else {
            return Box::new(|| true);
        };
        let (board, k) = (self.board.clone(), self.k);
        crate::fleet_video::link_first(gate, display, self.clock, move |paused| {
            let why = paused.map(|p| {
                format!(
                    "pictures paused for the link: its round trip {:.0} ms over a floor of \
                     {:.0} ms, {:.1} s",
                    p.round_trip_ms, p.floor_ms, p.for_s
                )
            });
            board.update(k, |f| f.stats.last_error = why);
        })
    }

    /// Receives the machine's own camera of this name over the fleet that `settings` join,
    /// once the machine announces it.
    fn run_from_fleet(mut self, settings: &fleet_zenoh::ZenohSettings) {
        let note = |why| self.note_error(why);
        let Some(found) =
            crate::fleet_video::wait_for_camera(settings, &self.camera.name, &self.stop, note)
        else {
            return;
        };
        if let Some(keys) = &found.description.srtp {
            match SrtpReceiver::new(keys) {
                Ok(srtp) => self.srtp = Some(srtp),
                Err(e) => return self.note_error(format!("the announced SDP's SRTP key: {e}")),
            }
        }
        self.payload_type = found.description.payload_type;
        let gate = self.picture_gate();
        let relay = self
            .socket
            .local_addr()
            .map_err(|e| e.to_string())
            .and_then(|to| found.relay_to(&self.camera.name, to, gate));
        match relay {
            Ok(relay) => {
                self.board.update(self.k, |f| f.stats.last_error = None);
                self.run();
                drop(relay);
            }
            Err(why) => self.note_error(why),
        }
    }

    /// Says once that the stream stopped, where no picture came for a while.
    fn watch_stall(&self, st: &mut Playing, now_us: u64) {
        let idle_us = now_us.saturating_sub(st.last_picture_us);
        let stall_us = video::board::stale_after_us(self.camera.rate_hz);
        if !st.stalled && idle_us > stall_us && st.serial > 0 {
            st.stalled = true;
            let why = format!(
                "the stream stopped: no picture for {:.1} s",
                idle_us as f64 * 1e-6
            );
            tracing::warn!("camera {}: {why}", self.camera.name);
            self.board.update(self.k, |f| {
                f.stats.stalls += 1;
                f.stats.last_error = Some(why);
            });
        }
    }

    /// One media packet, in order: into the frame it belongs to, the frame shown and recorded
    /// once whole, a key frame asked for while the receiver waits for one.
    fn take(&mut self, st: &mut Playing, datagram: &[u8], now: u64, from: SocketAddr) {
        // A packet the repairs rebuilt fills its gap: it is not asked for again.
        if let (Some(list), Some(b)) = (st.nack.as_mut(), datagram.get(2..4)) {
            list.on_media(u16::from_be_bytes([b[0], b[1]]), now);
        }
        let pushed = st.rx.push(datagram);
        if let Some(ssrc) = st.rx.ssrc().filter(|_| st.rx.awaiting_key())
            && st
                .last_request_us
                .is_none_or(|t| now - t >= KEY_REQUEST_EVERY_US)
        {
            st.last_request_us = Some(now);
            self.ask_for_key_frame(ssrc, from);
        }
        let (stats, kbit_s) = (st.rx.stats, st.kbit_s);
        let repair = st.repair.as_ref().map(|r| r.stats);
        let nack = st.nack.as_ref().map(|n| n.stats);
        self.board.update(self.k, |f| {
            f.stats.receiver = stats;
            f.stats.kbit_s = kbit_s;
            f.stats.repair = repair;
            f.stats.nack = nack;
        });
        let frame = match pushed {
            Ok(Some(frame)) => frame,
            Ok(None) => return,
            Err(e) => {
                let why = e.to_string();
                self.note_error(why);
                return;
            }
        };
        self.record.send(Record::Video {
            t_us: now,
            camera: Arc::from(self.camera.name.as_str()),
            annexb: frame.annexb.clone(),
            calibration: frame.key.then(|| Box::new(self.info.clone())),
        });
        if let Some(done) = self.show(&mut st.decoder, &frame, st.serial + 1) {
            st.serial += 1;
            (st.last_picture_us, st.stalled) = (done, false);
        }
    }

    /// Decodes a frame and puts its picture on the board (and offers it to the overlay
    /// measurement) as picture `serial`; when it was shown, where it was.
    fn show(
        &mut self,
        decoder: &mut H264Decoder,
        frame: &video::stream::ReceivedFrame,
        serial: u64,
    ) -> Option<u64> {
        let pic = match decoder.decode(&frame.annexb) {
            Ok(Some(pic)) => pic,
            Ok(None) => return None,
            Err(e) => {
                let why = e.to_string();
                self.note_error(why);
                return None;
            }
        };
        let i = &self.camera.intrinsics;
        if (pic.width, pic.height) != (i.width_px, i.height_px) {
            let why = format!(
                "a picture of {}×{}, not the camera's {}×{}: refused",
                pic.width, pic.height, i.width_px, i.height_px
            );
            let mut refused = 0;
            self.board.update(self.k, |f| {
                f.stats.wrong_size += 1;
                refused = f.stats.wrong_size;
                f.stats.last_error = Some(why.clone());
            });
            if refused == 1 {
                tracing::warn!(
                    "camera {}: {why} (and every such picture)",
                    self.camera.name
                );
            }
            return None;
        }
        let done = self.clock.now_us();
        let age_us = frame.capture_us.and_then(|c| self.board.age_us(c, done));
        if let Ok(mut p) = self.pictures.lock() {
            p.push(done, age_us);
        }
        let picture = Arc::new(Picture {
            width: pic.width,
            height: pic.height,
            rgb: pic.rgb,
            capture_us: frame.capture_us,
            decoded_us: done,
            serial,
        });
        if let Some(o) = &self.overlay {
            // Dropped where the measurement is still busy with an earlier one.
            let _ = o.try_send((self.k, picture.clone()));
        }
        self.board.update(self.k, |f| {
            f.latest = Some(picture);
            f.stats.pictures += 1;
        });
        Some(done)
    }
}
