//! The site's depth sensor simulated, with the registration that runs beside it: at the
//! sensor's rate the site's latest ground truth is rendered as a depth image (the robot and
//! the bricks through a z-buffer over the surface's plane), the stereo noise added, the frame
//! registered against the site's world model with the robot's silhouette from its own joints,
//! and the world message — with the depth decimated to 80×60 for display and recording — sent
//! through the link's delay line to the operator side, sealed with the link's key.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::send::Toward;
use depth::raster::SiteModel;
use depth::sensor::DepthSensor;
use depth::site::{SiteRegistration, datagrams};
use kinematics::Robot;
use rand::SeedableRng as _;
use serde::Serialize;
use wire::auth::{Direction, Key, Sealer, seal_datagram};
use wire::conditioner::{DelayLine, Impairment};
use wire::{Clock as _, MonotonicClock};

use crate::{CameraError, SiteSample};

/// The simulated depth sensor's options.
#[derive(Clone, Debug)]
pub struct DepthOptions {
    pub sensor: DepthSensor,
    /// The bricks the configuration gives: the site's world model starts from them.
    pub configured: Vec<[f64; 4]>,
    pub peer: SocketAddr,
    pub key: Option<Key>,
    pub impairment: Impairment,
    /// The radio the machine's flows share, where one is modelled.
    pub radio: Option<wire::radio::RadioLink>,
    /// The depth image's part in the cameras' rate control, where it runs.
    pub rate: Option<crate::DepthRate>,
    pub seed: u64,
}

/// The sensor's counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct DepthStats {
    pub frames: u64,
    /// Frames due while the thread was still busy: not taken.
    pub frames_late: u64,
    pub refused: u64,
    pub datagrams: u64,
    pub bytes: u64,
    /// Of which the world messages.
    pub world_bytes: u64,
    pub send_errors: u64,
    /// Image datagrams dropped by the sender's pacer, having waited too long.
    pub pacer_dropped: u64,
    /// Frames whose image was not sent, its share of the uplink being under what its images
    /// need (the world message went).
    pub images_skipped: u64,
    /// Time rendering the truth, and registering (s).
    pub render_s: f64,
    pub register_s: f64,
}

/// The running sensor: one thread.
#[derive(Debug)]
pub struct SiteDepth {
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<DepthStats>>,
    thread: Option<JoinHandle<()>>,
}

struct DepthSensing {
    registration: SiteRegistration,
    socket: UdpSocket,
    peer: SocketAddr,
    sealer: Option<Sealer>,
    line: DelayLine<Vec<u8>>,
    /// The clock the delay line's times are on (the radio's, where there is one).
    clock: MonotonicClock,
    rng: rand::rngs::StdRng,
    frame_id: u32,
    /// The image's datagrams wait here and leave spread over nine tenths of the sensor's
    /// period, not in one burst at the radio (where one is modelled); the world message does
    /// not wait.
    pacer: congestion::MediaPacer<Vec<u8>>,
    rate: Option<crate::DepthRate>,
    images: crate::rate::FrameShare,
}

/// A depth image leaves within this share of the sensor's period.
const IMAGE_SPREAD: f64 = 0.9;

impl SiteDepth {
    /// Starts the sensor; `sample` gives the site's latest ground truth.
    pub fn start(
        robot: Robot,
        o: DepthOptions,
        sample: impl Fn() -> Option<SiteSample> + Send + 'static,
    ) -> Result<Self, CameraError> {
        o.sensor.validate().map_err(CameraError::Camera)?;
        if o.key.is_none() && !o.peer.ip().is_loopback() {
            return Err(CameraError::Unauthenticated {
                camera: o.sensor.name.clone(),
                peer: o.peer,
            });
        }
        let (socket, sealer) = crate::send::sending_socket(
            "the depth sensor",
            &[o.peer],
            o.key.as_ref(),
            Direction::Depth,
        )?;
        let s = DepthSensing {
            registration: SiteRegistration::new(
                o.sensor.clone(),
                SiteModel::generated(robot),
                &o.configured,
            ),
            socket,
            peer: o.peer,
            sealer,
            line: crate::send::machine_line(
                (o.impairment, o.seed ^ 0xde97, 1 << 12),
                o.radio.as_ref(),
                Toward::Operator,
            ),
            clock: crate::send::machine_clock(o.radio.as_ref()),
            rng: rand::rngs::StdRng::seed_from_u64(o.seed ^ 0x5e45),
            frame_id: 0,
            // Paced at each image's size from the first; unpaced where no radio is modelled.
            pacer: congestion::MediaPacer::new(o.radio.as_ref().map(|_| 1e6), 1000.0),
            rate: o.rate,
            images: crate::rate::FrameShare::default(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(DepthStats::default()));
        let thread = {
            let (stop, stats) = (stop.clone(), stats.clone());
            std::thread::Builder::new()
                .name("vcr-depth-sim".into())
                .spawn(move || s.run(&stop, &stats, sample))
                .map_err(|source| CameraError::Io {
                    what: "starting the depth sensor".into(),
                    source,
                })?
        };
        Ok(Self {
            stop,
            stats,
            thread: Some(thread),
        })
    }

    pub fn stats(&self) -> DepthStats {
        self.stats.lock().map(|s| *s).unwrap_or_default()
    }

    /// Stops the thread (what the delay line holds is dropped) and gives the counts.
    pub fn stop(mut self) -> DepthStats {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.stats()
    }
}

impl DepthSensing {
    fn run(
        mut self,
        stop: &AtomicBool,
        stats: &Mutex<DepthStats>,
        sample: impl Fn() -> Option<SiteSample>,
    ) {
        let clock = self.clock;
        let now_us = || clock.now_us();
        let period_us = self.registration.sensor.period_us();
        let mut next = period_us;
        while !stop.load(Ordering::SeqCst) {
            let now = now_us();
            if now >= next {
                if let Some(s) = sample() {
                    self.take(&s, now, stats);
                }
                next += period_us;
                let mut late = 0;
                while next <= now_us() {
                    next += period_us;
                    late += 1;
                }
                if let Ok(mut st) = stats.lock() {
                    st.frames_late += late;
                }
            }
            let now = now_us();
            while let Some((d, bytes)) = self.pacer.pop_ready(now) {
                let (d, bytes) = self.numbered(now, d, bytes);
                self.line.push_sized(now, d, bytes);
            }
            while let Some(d) = self.line.pop_due(now) {
                self.send(&d, stats);
            }
            let until = [self.line.next_due_us(), self.pacer.next_ready_us()]
                .into_iter()
                .flatten()
                .fold(next, u64::min);
            std::thread::sleep(Duration::from_micros(
                until.saturating_sub(now_us()).clamp(200, 20_000),
            ));
        }
    }

    /// One frame: rendered, measured, registered, and its datagrams into the delay line.
    fn take(&mut self, s: &SiteSample, now_us: u64, stats: &Mutex<DepthStats>) {
        let t0 = Instant::now();
        let r = &mut self.registration;
        let image = r.measure(&s.joints, &s.bricks, s.t_us, &mut self.rng);
        let rendered = t0.elapsed().as_secs_f64();
        let message = r.frame(&image, &s.joints, s.grasped);
        let registered = t0.elapsed().as_secs_f64() - rendered;
        self.frame_id = self.frame_id.wrapping_add(1);
        let out = datagrams(&message, &image, &r.sensor, self.frame_id);
        if let Ok(mut st) = stats.lock() {
            st.frames += 1;
            st.refused += u64::from(message.refused.is_some());
            st.render_s += rendered;
            st.register_s += registered;
            st.world_bytes += out[0].len() as u64;
            st.pacer_dropped = self.pacer.stats().dropped;
        }
        let seal = if self.sealer.is_some() {
            wire::auth::SEALED_DATAGRAM_OVERHEAD
        } else {
            0
        };
        let mut sized = out.into_iter().map(|d| {
            let bytes = crate::on_air(d.len(), seal);
            (d, bytes)
        });
        if let Some((world, bytes)) = sized.next() {
            self.line.push_sized(now_us, world, bytes);
        }
        let image: Vec<(Vec<u8>, usize)> = sized.collect();
        let image_bytes: usize = image.iter().map(|(_, b)| b).sum();
        let period_s = r.sensor.period_us() as f64 * 1e-6;
        if let Some(rate) = &self.rate {
            rate.set_need(image_bytes as f64 * 8.0 / period_s);
            if !self.images.admit(rate.image_share()) {
                if let Ok(mut st) = stats.lock() {
                    st.images_skipped += 1;
                }
                return;
            }
        }
        let spread_s = period_s * IMAGE_SPREAD;
        self.pacer.set_rate(image_bytes as f64 * 8.0 / spread_s);
        for (d, bytes) in image {
            self.pacer.push(now_us, d, bytes);
        }
    }

    /// An image's datagram as it leaves for the radio, numbered where rate control runs.
    fn numbered(&self, now_us: u64, d: Vec<u8>, bytes: usize) -> (Vec<u8>, usize) {
        // The number's two bytes.
        let on_air = bytes + 2;
        let Some(seq) = self.rate.as_ref().and_then(|r| r.on_sent(now_us, on_air)) else {
            return (d, bytes);
        };
        match depth::image::numbered(&d, seq) {
            Some(n) => (n, on_air),
            None => (d, bytes),
        }
    }

    fn send(&mut self, d: &[u8], stats: &Mutex<DepthStats>) {
        let sealed;
        let bytes = match &mut self.sealer {
            Some(s) => {
                sealed = seal_datagram(s, d);
                &sealed[..]
            }
            None => d,
        };
        let sent = self.socket.send_to(bytes, self.peer);
        if let Ok(mut st) = stats.lock() {
            match sent {
                Ok(n) => {
                    st.datagrams += 1;
                    st.bytes += n as u64;
                }
                Err(_) => st.send_errors += 1,
            }
        }
    }
}
