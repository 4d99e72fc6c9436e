//! The built-in simulated robot for `--sim`: the robot-sim crate's machine on its own thread,
//! over authenticated UDP on loopback (a fresh key each start) through its emulated slow link, with its ground truth handed back
//! through a bounded queue to score the prediction.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError, sync_channel};
use std::thread::JoinHandle;

use crate::error::Context as _;
use kinematics::Robot;
use robot_sim::process::{SimError, SimOptions, Truth, TruthSink};
use robot_sim::site::SiteWatch;
use transport::{LinkAddress, UdpTransport};
use wire::Transport;
use wire::auth::{Direction, Key};

use crate::status::ControlStatus;
use config::Config;

/// How many ground-truth samples may wait for the main thread (a few seconds' worth).
const TRUTH_QUEUE: usize = 1024;

/// The simulated robot running on its thread.
#[derive(Debug)]
pub struct SimThread {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<String, SimError>>>,
    radio: Option<wire::radio::RadioLink>,
}

/// What the simulated machine shares with its site's sensors: where its ground truth is shown
/// to them, and the radio all their flows cross.
#[derive(Debug, Default)]
pub struct SimSite {
    pub watch: Option<SiteWatch>,
    pub radio: Option<wire::radio::RadioLink>,
}

impl SimThread {
    /// Starts the machine the configuration describes, sending to the daemon's UDP port.
    pub fn start(
        config: &Config,
        robot: Robot,
        (daemon_port, key): (u16, Key),
        SimSite { watch, radio }: SimSite,
    ) -> crate::Result<(Self, Receiver<Truth>)> {
        let (truth_tx, truth_rx) = sync_channel(TRUTH_QUEUE);
        let options = SimOptions {
            link: LinkAddress::Udp {
                bind: "127.0.0.1:0".into(),
                peer: Some(std::net::SocketAddr::from(([127, 0, 0, 1], daemon_port))),
            },
            key: Some(key),
            machine: config.sim.clone(),
            telemetry_hz: 100.0,
            watchdog_ms: None,
            noise: 1.0,
            payload_kg: 0.0,
            bricks: config.scene.bricks.clone(),
            brick_mass_kg: None,
            site: config.site.clone(),
            truth: TruthSink::Channel(truth_tx),
            watch,
            duration_s: (config.sim.power_off_after_s > 0.0)
                .then_some(config.sim.power_off_after_s),
            radio: radio.clone(),
        };
        let radio = options.radio.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("vcr-sim".into())
                .spawn(move || {
                    crate::rt::precise_timers();
                    robot_sim::process::run(robot, &options, &stop)
                })
                .context("starting the simulated robot")?
        };
        Ok((
            Self {
                stop,
                thread: Some(thread),
                radio: radio.filter(|_| config.sim.radio.limited()),
            },
            truth_rx,
        ))
    }

    /// The radio the machine's flows cross, where `[sim.radio]` models one.
    pub fn radio(&self) -> Option<&wire::radio::RadioLink> {
        self.radio.as_ref()
    }

    /// Why the simulated robot stopped, once, if it stopped by itself.
    pub fn take_exit(&mut self) -> Option<String> {
        if !self.thread.as_ref().is_some_and(JoinHandle::is_finished) {
            return None;
        }
        let why = match self.thread.take()?.join() {
            Ok(Ok(_)) => "it powered off".to_owned(),
            Ok(Err(e)) => e.to_string(),
            Err(_) => "it panicked".to_owned(),
        };
        Some(why)
    }

    /// Stops it and waits for it.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The daemon's end of the link to the simulated robot, its port, and the fresh key the pair
/// shares: it answers only frames sealed with that key, so no other program on the host can
/// drive the simulated machine.
pub fn sim_link() -> crate::Result<(Box<dyn Transport>, u16, Key)> {
    let key = Key::generate().context("making the simulated robot's link key")?;
    let auth = transport::link_auth(&key, Direction::Uplink)?;
    let t = UdpTransport::bind("127.0.0.1:0", None, Some(auth))?;
    let port = t
        .local_addr()
        .context("reading the simulator link's port")?
        .port();
    Ok((Box::new(t), port, key))
}

/// The simulator's ground truth as it arrives, and the prediction scored against it.
#[derive(Debug)]
pub struct TruthTail {
    samples: Receiver<Truth>,
    recent: VecDeque<(u64, [f64; 3])>,
}

impl TruthTail {
    pub fn new(samples: Receiver<Truth>) -> Self {
        Self {
            samples,
            recent: VecDeque::with_capacity(512),
        }
    }

    /// Takes the samples that arrived since the last call, handing each to `on_sample`.
    pub fn read_new(&mut self, mut on_sample: impl FnMut(&Truth)) {
        loop {
            match self.samples.try_recv() {
                Ok(sample) => {
                    if let Some(tip) = sample.tip_m {
                        if self.recent.len() == self.recent.capacity() {
                            self.recent.pop_front();
                        }
                        self.recent.push_back((sample.t_us, tip));
                    }
                    on_sample(&sample);
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
            }
        }
    }
    /// Fingertip error (mm) of a status snapshot's prediction against the truth at the same
    /// instant (robot time = daemon time + clock offset).
    pub fn error_mm(&mut self, s: &ControlStatus) -> Option<f64> {
        self.read_new(|_| {});
        let at = (s.t_us as f64 + s.offset_us?) as u64;
        let tip = s.predicted_tip?;
        let (_, truth) = self.recent.iter().min_by_key(|(t, _)| t.abs_diff(at))?;
        let d: f64 = (0..3)
            .map(|k| (tip[k] - truth[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        d.is_finite().then_some(d * 1e3)
    }
}
