//! What the control, link and main threads record: fixed-size [`Record`]s handed to the
//! recorder through a bounded queue by a [`RecordSender`] that never blocks and counts what the
//! full queue refused. The recorder itself (MCAP, Foxglove) lives in the `record` crate.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};

use collision::GraspEvent;
use kinematics::MachineJoints;
use nalgebra::Isometry3;
use wire::framing::MAX_ENCODED;
use wire::protocol::{Command, Message, Telemetry};

use crate::operator::OperatorInput;
use crate::safety::Decision;

/// Bricks recorded per tick (the scene may hold more; the rest are left out of the record).
pub const MAX_RECORDED_BRICKS: usize = 8;

/// One encoded link frame, as the serial and UDP transports put it on the wire.
#[derive(Clone, Copy)]
pub struct RawFrame {
    len: u16,
    bytes: [u8; MAX_ENCODED],
}

impl std::fmt::Debug for RawFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RawFrame({})", frame_hex(self.as_slice()))
    }
}

impl RawFrame {
    pub fn of(msg: &Message) -> Self {
        let mut bytes = [0; MAX_ENCODED];
        let len = wire::framing::encode(msg, &mut bytes) as u16;
        Self { len, bytes }
    }

    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }
}

/// The control loop's state at one instant.
#[derive(Clone, Copy, Debug, Default)]
pub struct TickRecord {
    pub t_us: u64,
    /// The virtual robot (what the operator commands), the predicted real machine now, and
    /// the real machine as its latest (delayed) telemetry shows it.
    pub virtual_q: Option<MachineJoints>,
    pub predicted_q: Option<MachineJoints>,
    pub real_q: Option<MachineJoints>,
    /// When the machine sampled `real_q`, on its clock (µs): where a camera's picture of the
    /// same instant finds it.
    pub real_sampled_us: Option<u64>,
    pub requested_rates: [f64; 5],
    pub decision: Decision,
    pub link_alarm: bool,
    pub estop_latched: bool,
    pub clearance_m: f64,
    pub grasped: bool,
    pub contacts: u32,
    pub uplink_ms: Option<f64>,
    pub downlink_ms: Option<f64>,
    pub brick_count: u8,
    pub bricks: [Isometry3<f64>; MAX_RECORDED_BRICKS],
    /// The operator input's mode, and each part's clearance (the display's cues).
    pub mode: crate::operator::Mode,
    pub clearances: collision::Clearances,
    /// The predictor's running RMS fingertip error against the telemetry, mm.
    pub uncertainty_mm: Option<f64>,
}

/// Severity of a log record (the foxglove.Log levels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogLevel {
    Info,
    Warning,
    Error,
}

/// Everything the daemon records. Fixed-size apart from text and images, which only the
/// main and view threads make: the control and link threads never allocate to record.
// Boxing the large variants would allocate on the control thread for every tick.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Record {
    Tick(TickRecord),
    Input {
        t_us: u64,
        input: OperatorInput,
    },
    Command {
        t_us: u64,
        command: Command,
        frame: RawFrame,
    },
    Telemetry {
        t_us: u64,
        telemetry: Telemetry,
        frame: RawFrame,
    },
    /// The safety state changed (a rule started or stopped limiting, e-stop, link alarm).
    Safety {
        t_us: u64,
        reasons: crate::safety::Reasons,
        estop_latched: bool,
        link_alarm: bool,
    },
    Grasp {
        t_us: u64,
        event: GraspEvent,
    },
    Loop {
        t_us: u64,
        ticks: u64,
        late_p99_us: f64,
        late_max_us: f64,
        commands_dropped: u64,
        telemetry: u64,
    },
    Link {
        t_us: u64,
        stats: wire::LinkStats,
    },
    /// What the predictor has learnt of the machine, and how far off it has been.
    Predictor {
        t_us: u64,
        adaptive: bool,
        estimates: crate::identify::Estimates,
        uncertainty_mm: Option<f64>,
    },
    /// The simulated machine's ground truth, on the daemon's clock: its joints, the site's
    /// bricks (x, y, z, yaw each) and whether it holds one.
    Truth {
        t_us: u64,
        joints: MachineJoints,
        bricks: Vec<[f64; 4]>,
        grasped: bool,
    },
    /// A scenario's progress: a step begun, an instant reached, the task done or abandoned.
    Marker {
        t_us: u64,
        marker: Marker,
        name: &'static str,
    },
    /// A human operator's move-and-wait cycle, when it ended.
    Cycle {
        t_us: u64,
        cycle: crate::human::Cycle,
    },
    Log {
        t_us: u64,
        level: LogLevel,
        text: String,
    },
    /// A rendered predictive display (PNG).
    Image {
        t_us: u64,
        png: Vec<u8>,
    },
    /// One picture of a site camera as it arrived (H.264 Annex B), stamped with its arrival,
    /// as the real robot's telemetry is: the two then show the same instant on a link of one
    /// delay. A key frame carries the camera's calibration and mount.
    Video {
        t_us: u64,
        camera: Arc<str>,
        annexb: Vec<u8>,
        calibration: Option<Box<CameraInfo>>,
    },
    /// A camera picture's overlay error, stamped with the picture's arrival.
    Overlay {
        t_us: u64,
        camera: Arc<str>,
        measure: OverlayMeasure,
    },
    /// The site's world as registered after a depth frame, stamped with its arrival: each
    /// object where the site has it and where the configuration put it, and the changes it
    /// made, in words.
    SiteWorld {
        t_us: u64,
        objects: Vec<SiteObject>,
        changes: Vec<String>,
    },
    /// The machine's uplink as its rate control sees it, once a status report.
    Uplink {
        t_us: u64,
        rate: UplinkRate,
    },
    /// The site's depth as points in the base frame (m), stamped with its arrival.
    DepthPoints {
        t_us: u64,
        points: Vec<[f32; 3]>,
    },
}

/// The machine's uplink as its rate control sees it: the room the reports show, the queue
/// they met, each camera's share of the room and the depth image's.
#[derive(
    Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct UplinkRate {
    pub estimate_kbit_s: f64,
    pub queue_ms: f64,
    pub cameras: Vec<CameraRate>,
    /// Where the depth image takes part in the share.
    #[serde(default)]
    pub depth: Option<DepthShare>,
}

/// The depth image's share of the uplink: what its images may send, and the share of its
/// frames whose image goes (under 1 where that is below what the images need; the world
/// message goes with every frame).
#[derive(
    Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct DepthShare {
    pub kbit_s: f64,
    pub image_share: f64,
}

/// A camera's share of the uplink: its encoder's aim, and the share of its frames it sends
/// (under 1 where the aim is below the camera's floor).
#[derive(
    Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct CameraRate {
    pub camera: String,
    pub kbit_s: f64,
    pub frame_share: f64,
}

/// One object of the site's registered world.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct SiteObject {
    pub id: u32,
    /// The site has it (it was not removed).
    pub present: bool,
    /// A depth frame has fitted it.
    pub registered: bool,
    /// x, y, z of the bottom face's centre (m, base frame) and yaw (rad).
    pub pose: [f64; 4],
    pub configured: Option<[f64; 4]>,
    /// RMS point-to-surface distance of its last fit (m).
    pub residual_m: Option<f64>,
}

/// How far a camera's picture of the robot is from the model's (the overlay error).
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct OverlayMeasure {
    /// The shift (px) that lays the model's silhouette outline best on the picture's edges.
    pub error_px: f64,
    /// The mean distance from the shifted outline to the picture's edges (px).
    pub residual_px: f64,
    /// The outline's share with no picture edge near it.
    pub unmatched: f64,
    /// The machine was moving when the picture was taken.
    pub moving: bool,
}

/// A camera's calibration and mount, as the recording gives them to a viewer.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    pub width: u32,
    pub height: u32,
    /// The pinhole matrix, row-major.
    pub k: [f64; 9],
    /// The frame it is fixed to (`real/base_link` at the site, `real/swing` on the cab) and
    /// its optical frame (z forward, x right, y down) in it.
    pub parent_frame: String,
    pub parent_from_camera: Isometry3<f64>,
}

/// A scenario's progress, as the recording marks it.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Marker {
    /// A step begun.
    Step,
    /// An instant's hold ended: compare the robots now.
    Instant,
    /// The task is done.
    Done,
    /// A step timed out and the task was given up.
    Abandoned,
}

impl Marker {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Step => "step",
            Self::Instant => "instant",
            Self::Done => "done",
            Self::Abandoned => "abandoned",
        }
    }
}

/// The producers' end: never blocks, counts what the full queue refused.
#[derive(Clone, Debug)]
pub struct RecordSender {
    tx: Option<SyncSender<Record>>,
    dropped: Arc<AtomicU64>,
    tap: Option<Tap>,
}

/// A second consumer of the state records (ticks, link and loop; no text or images),
/// with its own bounded queue and drop count, taking ticks at most at its own rate: the ROS
/// publisher. Like the recorder's queue, it never blocks the producer.
#[derive(Clone, Debug)]
pub struct Tap {
    tx: SyncSender<Record>,
    dropped: Arc<AtomicU64>,
    tick_period_us: u64,
    next_tick_us: Arc<AtomicU64>,
}

impl Tap {
    /// A tap taking ticks at most `ticks_hz` a second through a queue of `capacity`.
    pub fn channel(capacity: usize, ticks_hz: f64) -> (Self, Receiver<Record>) {
        let (tx, rx) = sync_channel(capacity);
        let tap = Self {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
            tick_period_us: (1e6 / ticks_hz.max(1e-3)) as u64,
            next_tick_us: Arc::new(AtomicU64::new(0)),
        };
        (tap, rx)
    }

    /// The count of records the full queue refused.
    pub fn drop_counter(&self) -> Arc<AtomicU64> {
        self.dropped.clone()
    }

    fn offer(&self, r: &Record) {
        let wanted = match r {
            Record::Tick(t) => {
                // Only the control thread sends ticks, so a plain load and store suffice. A
                // quarter period of slack keeps to the rate when ticks come on a grid of it,
                // late by a little (strictly, every other one would be skipped).
                let (period, next) = (
                    self.tick_period_us,
                    self.next_tick_us.load(Ordering::Relaxed),
                );
                let due = t.t_us + period / 4 >= next;
                if due {
                    let after = if t.t_us >= next + period {
                        t.t_us
                    } else {
                        next
                    };
                    self.next_tick_us.store(after + period, Ordering::Relaxed);
                }
                due
            }
            Record::Link { .. } | Record::Loop { .. } | Record::Predictor { .. } => true,
            _ => false,
        };
        if wanted && self.tx.try_send(r.clone()).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Every sender of a consumer's queue is gone and the queue is drained.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Closed;

/// How long a consumer sleeps when its queue is empty.
pub const CONSUMER_POLL: std::time::Duration = std::time::Duration::from_millis(5);

/// The next record of a consumer's queue (the recorder's, the ROS publisher's), sleeping
/// [`CONSUMER_POLL`] when there is none. Consumers poll rather than wait in `recv`, so that
/// the control thread's sends never have to wake them: woken by each send, a consumer
/// preempted the control thread that had just sent whenever both cores were busy (the
/// window's software rendering; `docs/window.md`).
/// `Ok(None)`: nothing was waiting, and the consumer slept.
pub fn next_record(rx: &Receiver<Record>) -> Result<Option<Record>, Closed> {
    match rx.try_recv() {
        Ok(r) => Ok(Some(r)),
        Err(std::sync::mpsc::TryRecvError::Empty) => {
            std::thread::sleep(CONSUMER_POLL);
            Ok(None)
        }
        Err(std::sync::mpsc::TryRecvError::Disconnected) => Err(Closed),
    }
}

impl RecordSender {
    /// A bounded queue of `capacity` records: the producers' end and the recorder's.
    pub fn channel(capacity: usize) -> (Self, Receiver<Record>) {
        let (tx, rx) = sync_channel(capacity);
        let sender = Self {
            tx: Some(tx),
            dropped: Arc::new(AtomicU64::new(0)),
            tap: None,
        };
        (sender, rx)
    }

    /// A sender that records nothing (recording off).
    pub fn disabled() -> Self {
        Self {
            tx: None,
            dropped: Arc::new(AtomicU64::new(0)),
            tap: None,
        }
    }

    /// This sender, also offering its state records to `tap`.
    pub fn with_tap(self, tap: Tap) -> Self {
        Self {
            tap: Some(tap),
            ..self
        }
    }

    pub fn is_enabled(&self) -> bool {
        self.tx.is_some() || self.tap.is_some()
    }

    pub fn send(&self, r: Record) {
        if let Some(tap) = &self.tap {
            tap.offer(&r);
        }
        if let Some(tx) = &self.tx
            && let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = tx.try_send(r)
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The count of refused records, shared with every clone of this sender.
    pub fn drop_counter(&self) -> Arc<AtomicU64> {
        self.dropped.clone()
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Bytes as lower-case hex, as frames are shown in the recording.
pub fn frame_hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(2 * bytes.len());
    for b in bytes {
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// The newest tick, written by the recorder thread, taken by whoever draws it (the image
/// channel): a latest-value handoff, so a slow reader costs frames, never the producer.
pub type Latest = Arc<Mutex<Option<TickRecord>>>;

/// The control thread's handoff to a display: the newest tick, and the oldest operator input
/// sample that no frame has shown yet (for input-to-photon). The control thread only ever
/// tries the lock, so a display holding it costs a tick nothing but one skipped update. The
/// display stamps each frame it presents, which safety watches (`Reasons::DISPLAY`).
#[derive(Clone, Debug, Default)]
pub struct DisplayHandoff {
    slot: Arc<Mutex<HandoffSlot>>,
    /// When the display last presented a frame, µs on the daemon's clock plus one (0: never).
    presented: Arc<AtomicU64>,
}

#[derive(Clone, Copy, Debug, Default)]
struct HandoffSlot {
    tick: Option<TickRecord>,
    unshown_input_us: Option<u64>,
}

/// What a display takes: the newest tick and, if an input came since the last take, the time
/// of the oldest such input sample.
#[derive(Clone, Copy, Debug)]
pub struct Handed {
    pub tick: TickRecord,
    pub oldest_new_input_us: Option<u64>,
}

impl DisplayHandoff {
    /// Offers a tick that reflects the input sampled at `input_us`, if one came this tick.
    /// Never blocks: when the display holds the lock, the input's time waits in `missed` (the
    /// caller's) for the next offer.
    pub fn offer(&self, tick: &TickRecord, input_us: Option<u64>, missed: &mut Option<u64>) {
        let input_us = missed.or(input_us);
        match self.slot.try_lock() {
            Ok(mut slot) => {
                slot.tick = Some(*tick);
                if slot.unshown_input_us.is_none() {
                    slot.unshown_input_us = input_us;
                }
                *missed = None;
            }
            Err(_) => *missed = input_us,
        }
    }

    /// Takes the newest tick (it stays for the next take) and the oldest input not yet taken.
    pub fn take(&self) -> Option<Handed> {
        let mut slot = self.slot.lock().ok()?;
        let tick = slot.tick?;
        Some(Handed {
            tick,
            oldest_new_input_us: slot.unshown_input_us.take(),
        })
    }

    /// The display presented a frame at `now_us`.
    pub fn presented(&self, now_us: u64) {
        self.presented.fetch_max(now_us + 1, Ordering::Relaxed);
    }

    /// When the display last presented a frame, if it has.
    pub fn last_presented_us(&self) -> Option<u64> {
        self.presented.load(Ordering::Relaxed).checked_sub(1)
    }
}

/// What the operator's display shows, written by the control thread each tick.
#[derive(Clone, Copy, Debug, Default)]
pub struct Shown {
    /// The robot drawn solid (none before the first telemetry).
    pub robot: Option<MachineJoints>,
    /// The safety reasons of the last tick.
    pub safety_reasons: crate::safety::Reasons,
    /// How late the robot drawn solid is, as the HUD shows it (s): the link's round trip for
    /// the delayed telemetry, none for the virtual robot.
    pub lag_s: f64,
    /// What the operator's joystick should make felt (read by the gamepad, where it is built in).
    pub feedback: crate::feedback::Feedback,
    /// The bricks the display shows (x, y, z, yaw; the first `brick_count`), and whether
    /// they are the site's, registered from depth.
    pub bricks: [[f64; 4]; MAX_RECORDED_BRICKS],
    pub brick_count: u8,
    pub world_registered: bool,
    /// The gripper holds one of them.
    pub grasped: bool,
    /// The link's round trip as the predictor measures it (µs), once it has: what tells a
    /// queue growing on the way.
    pub round_trip_us: Option<f64>,
}

impl Shown {
    /// The bricks shown.
    pub fn bricks(&self) -> &[[f64; 4]] {
        &self.bricks[..usize::from(self.brick_count).min(MAX_RECORDED_BRICKS)]
    }
}

/// The handoff of what the display shows: the control thread only ever `try_lock`s it.
pub type Display = Arc<Mutex<Shown>>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_counts_drops_and_never_blocks() {
        let (s, _rx) = RecordSender::channel(2);
        for t_us in 0..10 {
            s.send(Record::Tick(TickRecord {
                t_us,
                ..TickRecord::default()
            }));
        }
        assert_eq!(s.dropped(), 8);
    }

    #[test]
    fn a_tap_takes_ticks_at_its_rate_and_its_own_drops_are_its_own() {
        let (tap, rx) = Tap::channel(4, 50.0);
        let drops = tap.drop_counter();
        let s = RecordSender::disabled().with_tap(tap);
        assert!(s.is_enabled());
        // 500 Hz ticks for 0.1 s: the tap takes one in ten.
        for k in 0..50 {
            s.send(Record::Tick(TickRecord {
                t_us: k * 2000,
                ..TickRecord::default()
            }));
        }
        s.send(Record::Log {
            t_us: 0,
            level: LogLevel::Info,
            text: "not for the tap".into(),
        });
        let got: Vec<u64> = rx
            .try_iter()
            .map(|r| match r {
                Record::Tick(t) => t.t_us,
                other => panic!("{other:?}"),
            })
            .collect();
        // One tick each 20 ms (taken up to 5 ms early), until the queue is full.
        assert_eq!(got, [0, 16_000, 36_000, 56_000]);
        assert_eq!(
            drops.load(Ordering::Relaxed),
            2,
            "the fifth and sixth found the queue full"
        );
        // Ticks on the tap's own grid, each a little late, are all taken.
        let (tap, rx) = Tap::channel(16, 50.0);
        let s = RecordSender::disabled().with_tap(tap);
        for k in 0..10 {
            s.send(Record::Tick(TickRecord {
                t_us: k * 20_000 + [0, 150, 30][k as usize % 3],
                ..TickRecord::default()
            }));
        }
        assert_eq!(rx.try_iter().count(), 10);
        assert_eq!(s.dropped(), 0, "the recorder's count is apart");
    }
}
