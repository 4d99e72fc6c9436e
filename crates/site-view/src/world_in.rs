//! The site's registered world on the operator side: a socket and the `vcr-depth` thread take
//! what the depth sensor's side sends after each frame — the world message (the bricks as
//! registered, the changes, the points nothing explains) and the decimated depth — sealed with
//! the link's key from the simulated robot. Where the world follows the site, the present
//! bricks go to the control thread, which puts them in the collision scene (guard, grasp,
//! predictor's checks) and so in the display and the recording; the HUD names each change and
//! each brick's residual, warns of a grasp where the site has no brick, and says when frames
//! stop coming (the world then stays as last registered, marked stale). With the simulated
//! robot, its depth sensor renders the site's ground truth.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::SiteViewError;
use control::records::{Record, RecordSender, SiteObject};
use depth::image::{Reassembler, decimated};
use depth::message::{ObjectReport, WorldMessage, is_world_message};
use depth::site::DISPLAY_DECIMATION;
use depth::world::ObjectState;
use kinematics::Robot;
use serde::Serialize;
use site_sensors::depth_sensor::{DepthOptions, DepthStats, SiteDepth};
use window::hud::{Line, LineLevel, StatusSlot};
use wire::auth::{Direction, Opener, open_datagram};
use wire::{Clock as _, MonotonicClock};

use crate::streams::SimSensors;
use config::Config;
use control::records::Display;

/// Where the control thread takes the followed bricks from.
pub type FollowedBricks = Receiver<Vec<[f64; 4]>>;

/// How long a change stays on the HUD (µs).
const CHANGE_SHOWN_US: u64 = 10_000_000;
/// How often the HUD's lines and the grasp warning are made between world messages (µs).
const HUD_EVERY_US: u64 = 50_000;
/// Frames missed before the world is called stale.
const STALE_FRAMES: f64 = 3.0;

/// The registration's figures over a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct WorldSummary {
    pub messages: u64,
    /// Frames the sensor's side could not register (empty, all NaN), each named in `last_error`.
    pub refused: u64,
    /// Datagrams that were not a sealed world message or depth piece.
    pub rejected: u64,
    /// The depth's datagrams that carried the machine's transport-wide number, their
    /// arrivals reported to its rate control with the cameras'.
    pub numbered: u64,
    pub depth_frames: u64,
    pub depth_frames_lost: u64,
    pub last_error: Option<String>,
    /// Each change as the operator was told it, with when (s since the start).
    pub changes: Vec<(f64, String)>,
    /// The world at the end.
    pub objects: Vec<ObjectReport>,
    /// The largest residual of the present bricks' last fits (mm).
    pub residual_max_mm: Option<f64>,
    /// No world message for three frames at the end.
    pub stale: bool,
    /// The simulated sensor's counts: frames, bytes, time rendering and registering.
    pub sensor: Option<DepthStats>,
    /// The depth over the fleet: how often, and how long, it was paused for the link's sake.
    pub link_first: Option<fleet::picture_gate::GateStats>,
}

/// The running world: its thread and, with the simulated robot, its sensor.
#[derive(Debug)]
pub struct SiteWorld {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<WorldSummary>,
    sensor: Option<SiteDepth>,
    /// The depth relayed from the machine over the fleet, where the link is the fleet's.
    fleet: Option<(
        JoinHandle<()>,
        crate::fleet_video::SharedGate,
        MonotonicClock,
    )>,
}

/// What the `vcr-depth` thread holds.
struct Following {
    socket: UdpSocket,
    opener: Option<Opener>,
    sensor: depth::sensor::DepthSensor,
    brick_size_m: [f64; 3],
    robot: Robot,
    follow: Option<SyncSender<Vec<[f64; 4]>>>,
    hud: Option<StatusSlot>,
    display: Display,
    record: RecordSender,
    clock: MonotonicClock,
    pieces: Reassembler,
    /// Where the numbered datagrams' arrivals go, where the depth takes part in rate control.
    arrivals: Option<crate::streams::DepthArrivals>,
    last: Option<(u64, WorldMessage)>,
    recent: VecDeque<(u64, String)>,
    grasp: GraspWatch,
    /// When the HUD's lines were last made; None: a world message came since.
    shown_at: Option<u64>,
    /// The bricks last handed to the control thread.
    followed: Option<Vec<[f64; 4]>>,
    summary: WorldSummary,
}

impl SiteWorld {
    /// Starts the world's receiver and, with the simulated robot (`sim`), its depth sensor,
    /// which takes part in the simulated cameras' rate control where `uplink` says; the
    /// channel the control thread takes the followed bricks from.
    pub fn start(
        config: &Config,
        robot: &Robot,
        (sim, uplink): (Option<SimSensors>, Option<crate::streams::DepthUplink>),
        ends: (RecordSender, Option<StatusSlot>, Display, MonotonicClock),
    ) -> Result<(Self, Option<FollowedBricks>), SiteViewError> {
        let (record, hud, display, clock) = ends;
        let display_for_gate = display.clone();
        let at: SocketAddr = if config.depth.listen.is_empty() {
            ([127, 0, 0, 1], 0).into()
        } else {
            config
                .depth
                .listen
                .parse()
                .map_err(|source| SiteViewError::Listen {
                    value: config.depth.listen.clone(),
                    source,
                })?
        };
        let socket = UdpSocket::bind(at)
            .map_err(SiteViewError::io(format!("the depth sensor: binding {at}")))?;
        socket.set_read_timeout(Some(Duration::from_millis(100)))?;
        let opener = match (&sim, config.depth.listen.is_empty()) {
            (Some(s), true) => Some(Opener::new(&s.key, Direction::Depth)?),
            _ => real_sensor_opener(config, &at)?,
        };
        let (tx, rx) = sync_channel(4);
        let follow = config.depth.follow.then_some(tx);
        let stop = Arc::new(AtomicBool::new(false));
        let (sensor, arrivals) = match sim {
            Some(s) if config.depth.listen.is_empty() => {
                let (rate, arrivals) = uplink.map(|u| (u.rate, u.arrivals)).unzip();
                let to = socket.local_addr()?;
                (Some(start_sensor(config, robot, (s, rate), to)?), arrivals)
            }
            _ => (None, None),
        };
        let f = Following {
            socket,
            opener,
            sensor: config.depth.sensor.clone(),
            brick_size_m: robot.description().parts.brick_size_m,
            robot: robot.clone(),
            follow,
            hud,
            display,
            record,
            clock,
            pieces: Reassembler::default(),
            arrivals,
            last: None,
            recent: VecDeque::new(),
            grasp: GraspWatch::default(),
            shown_at: None,
            followed: None,
            summary: WorldSummary::default(),
        };
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("vcr-depth".into())
                .spawn(move || f.run(&stop))
                .map_err(SiteViewError::io("starting the depth receiver"))?
        };
        let rx = config.depth.follow.then_some(rx);
        let fleet = match config.fleet_machine() {
            Some(_) if !config.depth.listen.is_empty() => {
                let gate = crate::fleet_video::SharedGate::default();
                let ends = (gate.clone(), display_for_gate, clock);
                let thread = crate::fleet_video::depth_from_fleet(config, at, ends, stop.clone())?;
                Some((thread, gate, clock))
            }
            _ => None,
        };
        Ok((
            Self {
                stop,
                thread,
                sensor,
                fleet,
            },
            rx,
        ))
    }

    /// Stops the sensor and the receiver; the run's figures.
    pub fn stop(self) -> WorldSummary {
        let sensor = self.sensor.map(SiteDepth::stop);
        self.stop.store(true, Ordering::SeqCst);
        let mut s = self.thread.join().unwrap_or_default();
        s.sensor = sensor;
        if let Some((thread, gate, clock)) = self.fleet {
            let _ = thread.join();
            s.link_first = gate.lock().ok().map(|g| g.stats(clock.now_us()));
        }
        s
    }
}

/// A real sensor's side seals its datagrams with the link's key where there is one; without,
/// only a sensor on this host (loopback) is taken: anyone who can send to the port would
/// otherwise move the bricks the guard checks against.
fn real_sensor_opener(config: &Config, at: &SocketAddr) -> Result<Option<Opener>, SiteViewError> {
    if config.link.key_file.is_empty() {
        if !at.ip().is_loopback() {
            return Err(SiteViewError::Refused(format!(
                "depth.listen = {:?} is beyond loopback and there is no link.key_file to authenticate the sensor's side with",
                config.depth.listen
            )));
        }
        return Ok(None);
    }
    let key = config::read_key_file(std::path::Path::new(&config.link.key_file))?;
    Ok(Some(Opener::new(&key, Direction::Depth)?))
}

/// The simulated robot's depth sensor, rendering its ground truth and sending to `to`.
fn start_sensor(
    config: &Config,
    robot: &Robot,
    (s, rate): (SimSensors, Option<site_sensors::DepthRate>),
    to: SocketAddr,
) -> Result<SiteDepth, SiteViewError> {
    let options = DepthOptions {
        sensor: config.depth.sensor.clone(),
        configured: config.scene.bricks.clone(),
        peer: to,
        key: Some(s.key.clone()),
        impairment: config.sim.impairment(),
        radio: s.radio.clone(),
        rate,
        seed: config.sim.seed,
    };
    SiteDepth::start(robot.clone(), options, s.sampler()).map_err(|source| {
        SiteViewError::Simulated {
            what: "the simulated depth sensor",
            source,
        }
    })
}

impl Following {
    fn run(mut self, stop: &AtomicBool) -> WorldSummary {
        let mut buf = vec![0u8; 65_536];
        while !stop.load(Ordering::SeqCst) {
            match self.socket.recv_from(&mut buf) {
                Ok((n, _)) => self.take(&buf[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => self.summary.last_error = Some(format!("the depth socket: {e}")),
            }
            // The HUD at once after a world message, else at the display's pace at most:
            // the datagrams of a depth frame come in a burst.
            let now = self.clock.now_us();
            if self
                .shown_at
                .is_none_or(|t| now.saturating_sub(t) >= HUD_EVERY_US)
            {
                self.shown_at = Some(now);
                self.watch_grasp();
                self.show();
            }
        }
        let now = self.clock.now_us();
        self.summary.stale = self.is_stale(now);
        if let Some((_, m)) = &self.last {
            self.summary.objects = m.objects.clone();
            self.summary.residual_max_mm = residual_max_mm(m);
        }
        self.summary.depth_frames_lost = self.pieces.frames_lost;
        self.summary
    }

    /// One datagram: opened, then a world message or a piece of the depth.
    fn take(&mut self, datagram: &[u8]) {
        let plain = match &mut self.opener {
            Some(o) => match open_datagram(o, datagram) {
                Ok(p) => p,
                Err(e) => return self.reject(format!("a depth datagram refused: {e}")),
            },
            None => datagram.to_vec(),
        };
        if is_world_message(&plain) {
            match depth::message::decode(&plain) {
                Ok(m) => self.on_world(m),
                Err(e) => self.reject(e.to_string()),
            }
            return;
        }
        if let Some(seq) = depth::image::number_of(&plain) {
            self.summary.numbered += 1;
            if let Some(a) = &self.arrivals {
                a.record(seq, self.clock.now_us());
            }
        }
        match self.pieces.push(&plain) {
            Ok(Some(frame)) => self.on_depth(&frame),
            Ok(None) => {}
            Err(e) => self.reject(e.to_string()),
        }
    }

    fn reject(&mut self, why: String) {
        self.summary.rejected += 1;
        self.summary.last_error = Some(why);
    }

    fn on_world(&mut self, m: WorldMessage) {
        let now = self.clock.now_us();
        self.summary.messages += 1;
        if let Some(why) = &m.refused {
            self.summary.refused += 1;
            self.summary.last_error = Some(why.clone());
        }
        for c in &m.changes {
            let words = c.to_string();
            tracing::info!("the site: {words}");
            self.summary
                .changes
                .push((now as f64 * 1e-6, words.clone()));
            self.recent.push_back((now, words));
        }
        // The control thread takes the bricks only when they change (the message carries
        // millimetres and tenths of a degree, so a brick at rest sends the same pose).
        // Nothing to follow until a frame has measured the site: before, it is the configuration.
        let measured = m.objects.iter().any(|o| o.state != ObjectState::Configured);
        let present = m.present_poses();
        if let Some(tx) = &self.follow
            && measured
            && self.followed.as_ref() != Some(&present)
            && tx.try_send(present.clone()).is_ok()
        {
            self.followed = Some(present);
        }
        if self.record.is_enabled() {
            self.record.send(Record::SiteWorld {
                t_us: now,
                objects: m.objects.iter().map(site_object).collect(),
                changes: m.changes.iter().map(ToString::to_string).collect(),
            });
        }
        self.last = Some((now, m));
        self.shown_at = None;
    }

    /// The decimated depth, recorded as points in the base frame.
    fn on_depth(&mut self, frame: &[u8]) {
        let i = decimated(&self.sensor.intrinsics, DISPLAY_DECIMATION);
        let image = match depth::image::decode(frame, &i) {
            Ok(d) => d,
            Err(e) => return self.reject(e.to_string()),
        };
        self.summary.depth_frames += 1;
        if !self.record.is_enabled() {
            return;
        }
        let base_from_sensor = self.sensor.base_from_sensor();
        let points = image
            .points(&i, &base_from_sensor)
            .into_iter()
            .map(|(_, p)| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        self.record.send(Record::DepthPoints {
            t_us: self.clock.now_us(),
            points,
        });
    }

    fn is_stale(&self, now: u64) -> bool {
        let period_us = 1e6 / self.sensor.rate_hz;
        self.last
            .as_ref()
            .is_none_or(|(t, _)| now.saturating_sub(*t) as f64 > STALE_FRAMES * period_us)
    }

    /// Warns, through the HUD, when the gripper closes where the site has no brick but the
    /// configuration put one.
    fn watch_grasp(&mut self) {
        // A brick in the gripper is where the gripper is; the site's picture of it lags.
        let Some(q) = self
            .display
            .lock()
            .ok()
            .and_then(|d| d.robot.filter(|_| !d.grasped))
        else {
            return;
        };
        let Some((_, m)) = &self.last else { return };
        let warning = self.grasp.check(&self.robot, &q, m, self.brick_size_m);
        if let Some(w) = warning {
            let now = self.clock.now_us();
            if self.recent.back().is_none_or(|(_, last)| *last != w) {
                self.summary.changes.push((now as f64 * 1e-6, w.clone()));
                self.recent.push_back((now, w));
            }
        }
    }

    /// The HUD's world lines: the bricks and their residuals, the recent changes, staleness.
    fn show(&mut self) {
        let Some(hud) = &self.hud else { return };
        let now = self.clock.now_us();
        while self
            .recent
            .front()
            .is_some_and(|(t, _)| now.saturating_sub(*t) > CHANGE_SHOWN_US)
        {
            self.recent.pop_front();
        }
        let mut lines = Vec::new();
        let stale = self.is_stale(now);
        match &self.last {
            None => lines.push(Line {
                label: "world",
                value: "as configured: no depth frame yet".into(),
                level: if stale {
                    LineLevel::Notice
                } else {
                    LineLevel::Ok
                },
            }),
            Some((t, m)) => {
                let mut value = world_words(m);
                if stale {
                    value = format!(
                        "STALE {:.1} s, as last registered: {value}",
                        now.saturating_sub(*t) as f64 * 1e-6
                    );
                }
                lines.push(Line {
                    label: "world",
                    value,
                    level: if stale {
                        LineLevel::Alarm
                    } else {
                        LineLevel::Ok
                    },
                });
                if let Some(why) = &m.refused {
                    lines.push(Line {
                        label: "depth",
                        value: why.clone(),
                        level: LineLevel::Alarm,
                    });
                }
                for u in &m.unexplained {
                    lines.push(Line {
                        label: "site",
                        value: format!(
                            "{} points at ({:.2}, {:.2}) m fit no brick",
                            u.points, u.centroid_m[0], u.centroid_m[2]
                        ),
                        level: LineLevel::Notice,
                    });
                }
            }
        }
        for (_, words) in &self.recent {
            let level = if words.starts_with("grasping") {
                LineLevel::Alarm
            } else {
                LineLevel::Notice
            };
            lines.push(Line {
                label: "site",
                value: words.clone(),
                level,
            });
        }
        if let Ok(mut slot) = hud.lock() {
            slot.world = lines;
        }
    }
}

/// Whether the gripper, as the display shows it, is closing where the site has no brick.
#[derive(Debug, Default)]
struct GraspWatch {
    last_opening_rad: Option<f64>,
}

impl GraspWatch {
    /// The warning for this pose of the robot drawn solid, against the last registered world:
    /// only while its gripper closes, at its upper fingertip (where it meets the brick first).
    fn check(
        &mut self,
        robot: &Robot,
        q: &kinematics::MachineJoints,
        m: &WorldMessage,
        brick_size_m: [f64; 3],
    ) -> Option<String> {
        let closing = self
            .last_opening_rad
            .is_some_and(|o| q.opening_rad < o - 1e-4);
        self.last_opening_rad = Some(q.opening_rad);
        if !closing {
            return None;
        }
        let grip = robot.base_from_upper_tip(q).translation.vector;
        m.grasp_warning([grip.x, grip.y, grip.z], brick_size_m)
    }
}

/// "2 bricks · brick 1 res 1.2 mm · brick 3 res 0.9 mm".
fn world_words(m: &WorldMessage) -> String {
    let present: Vec<&ObjectReport> = m
        .objects
        .iter()
        .filter(|o| o.state != ObjectState::Removed)
        .collect();
    let mut words = vec![format!(
        "{} brick{}",
        present.len(),
        if present.len() == 1 { "" } else { "s" }
    )];
    for o in present {
        words.push(match (o.state, o.residual_m) {
            (ObjectState::Registered, Some(r)) => format!("brick {} res {:.1} mm", o.id, r * 1e3),
            _ => format!("brick {} not seen", o.id),
        });
    }
    words.join(" · ")
}

fn residual_max_mm(m: &WorldMessage) -> Option<f64> {
    m.objects
        .iter()
        .filter(|o| o.state == ObjectState::Registered)
        .filter_map(|o| o.residual_m)
        .map(|r| r * 1e3)
        .reduce(f64::max)
}

fn site_object(o: &ObjectReport) -> SiteObject {
    SiteObject {
        id: o.id,
        present: o.state != ObjectState::Removed,
        registered: o.state == ObjectState::Registered,
        pose: o.pose,
        configured: o.configured,
        residual_m: o.residual_m,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A world where brick 1 was configured at the gripper's upper fingertip at home, as the
    /// site has it: removed, or still there.
    fn world_at_the_gripper(robot: &Robot, state: ObjectState) -> WorldMessage {
        let tip = robot.base_from_upper_tip(&robot.home()).translation.vector;
        let brick = [tip.x, tip.y - 0.03, tip.z, 0.0];
        let report = ObjectReport {
            id: 1,
            state,
            configured: Some(brick),
            pose: brick,
            residual_m: None,
            points: 0,
        };
        WorldMessage {
            objects: vec![report],
            ..WorldMessage::default()
        }
    }

    #[test]
    fn closing_where_the_site_has_no_brick_is_warned_of_and_nothing_else_is() {
        let robot = Robot::builtin().unwrap();
        let size = robot.description().parts.brick_size_m;
        let (open, mut closing) = (robot.home(), robot.home());
        closing.opening_rad -= 0.05;
        let removed = world_at_the_gripper(&robot, ObjectState::Removed);
        let mut watch = GraspWatch::default();
        assert_eq!(
            watch.check(&robot, &open, &removed, size),
            None,
            "not closing yet"
        );
        let warning = watch.check(&robot, &closing, &removed, size).unwrap();
        assert!(warning.contains("brick 1 was removed"), "{warning}");
        // Opening again, or closing on the brick the site still has: no warning.
        assert_eq!(watch.check(&robot, &open, &removed, size), None);
        let there = world_at_the_gripper(&robot, ObjectState::Registered);
        assert_eq!(watch.check(&robot, &closing, &there, size), None);
    }
}
