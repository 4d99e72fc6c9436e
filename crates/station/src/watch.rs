//! The main thread while the station runs: each status report printed, logged, recorded and
//! handed to the HUD, the service manager and the metrics page, and the prediction scored
//! against the simulator's truth, until something asks the run to stop.

use std::sync::atomic::Ordering;
use std::sync::mpsc::Receiver;
use std::time::Duration;

use control::records::{LogLevel, Record, RecordSender};
use wire::{Clock as _, MonotonicClock};

use crate::outputs::Outputs;
use crate::sim::{SimThread, TruthTail};
use crate::start::Running;
use crate::status::{ControlStatus, MetricsFeed, OutputCounters, status_line};
use crate::{STOP, link, warn};

/// Status lines between handing the allocator's free memory back (ten seconds at the
/// default interval).
const TRIM_EVERY_STATUS: u64 = 10;

impl Running {
    /// The main thread until SIGINT/SIGTERM, the run's duration, the input's end or the
    /// window's closing.
    pub(crate) fn watch(&mut self, duration_s: Option<f64>) -> Watched {
        let clock = self.clock;
        let input_done = &self.input_done;
        let window = &self.window;
        let stop = || {
            STOP.load(Ordering::SeqCst)
                || duration_s.is_some_and(|d| clock.now_us() as f64 >= d * 1e6)
                || input_done.load(Ordering::SeqCst)
                || window.as_ref().is_some_and(window::Window::closed)
        };
        let hud = window.as_ref().map(|w| HudFeed {
            slot: &self.hud_status,
            recording: self.outputs.recording_path(),
            window: w,
        });
        let mut metrics_feed = self.metrics.as_mut().map(|(_, f)| (f, &self.outputs));
        let board = self.video.as_ref().map(|v| v.board.clone());
        let uplink = self.video.as_ref().and_then(|v| v.uplink());
        watch(
            &self.status_rx,
            self.sim.as_mut(),
            Cameras {
                board: board.as_ref(),
                uplink: uplink.as_ref(),
            },
            &self.record,
            clock,
            Listeners {
                machine: &self.machine,
                hud,
                service: &mut self.service,
                metrics: metrics_feed.as_mut(),
            },
            stop,
        )
    }
}

/// Who hears each status report besides the status line: the window's HUD, the service
/// manager and the metrics page.
struct Listeners<'a, 'b> {
    /// What the robot says of its bus's devices, and that bus.
    machine: &'a (link::SharedMachineFaults, kinematics::BusDescription),
    hud: Option<HudFeed<'a>>,
    service: &'a mut crate::service::Service,
    metrics: Option<&'a mut (&'b mut MetricsFeed, &'b Outputs)>,
}

/// What the main thread reads of the cameras: their board, and the simulated cameras' rate
/// control where it runs.
struct Cameras<'a> {
    board: Option<&'a video::board::Board>,
    uplink: Option<&'a site_sensors::RateSampler>,
}

/// What the window's HUD hears from the main thread.
struct HudFeed<'a> {
    slot: &'a window::hud::StatusSlot,
    recording: Option<String>,
    window: &'a window::Window,
}

/// The main thread while the daemon runs: prints and records each status line, scores the
/// prediction against the simulator's truth, and returns those errors (mm) once `stop` says.
fn watch(
    status_rx: &Receiver<ControlStatus>,
    mut sim: Option<&mut (SimThread, TruthTail)>,
    cameras: Cameras<'_>,
    record: &RecordSender,
    clock: MonotonicClock,
    listeners: Listeners<'_, '_>,
    stop: impl Fn() -> bool,
) -> Watched {
    let Listeners {
        machine,
        hud,
        service,
        mut metrics,
    } = listeners;
    let mut errors = Vec::new();
    let mut last = None;
    let mut offset_us: Option<f64> = None;
    let mut robot_lost = None;
    let mut statuses = 0u64;
    while !stop() {
        if let Some(sim) = sim.as_deref_mut() {
            watch_sim(sim, record, clock, offset_us, &mut robot_lost);
        }
        if let Ok(s) = status_rx.recv_timeout(Duration::from_millis(50)) {
            last = Some(s);
            offset_us = s.offset_us.or(offset_us);
            if let Some(b) = cameras.board {
                b.set_offset_us(offset_us);
            }
            let err = sim.as_deref_mut().and_then(|(_, t)| t.error_mm(&s));
            if let Some(e) = err {
                errors.push(e);
            }
            let mut line = status_line(&s, err);
            if let Some(r) = hud.as_ref().map(|h| h.window.recent()) {
                let photon = r
                    .input_to_photon_ms
                    .map_or_else(|| "?".to_owned(), |ms| format!("{ms:.0} ms"));
                line.push_str(&format!(
                    " | display {:.0} fps, input-to-photon {photon}",
                    r.fps
                ));
            }
            if let Some(b) = cameras.board {
                line.push_str(&video_ages(b, clock.now_us()));
            }
            let uplink = cameras.uplink.and_then(uplink_rate);
            let uplink_said = uplink.as_ref().map(uplink_words);
            if let (Some(u), Some(words)) = (&uplink, &uplink_said) {
                line.push_str(&format!(" | uplink {words}"));
                record.send(Record::Uplink {
                    t_us: s.t_us,
                    rate: u.clone(),
                });
            }
            if let Some(why) = &robot_lost {
                line.push_str(&format!(" | machine lost: {why}"));
            }
            if let Ok(mut faults) = machine.0.lock() {
                faults.expire(clock.now_us());
                if !faults.is_empty() {
                    line.push_str(&format!(" | machine: {}", faults.words(&machine.1)));
                }
            }
            log_status(&s, &line);
            service.on_report(s.ticks, s.telemetry, s.link_alarm, &line);
            if let Some((feed, outputs)) = metrics.as_deref_mut() {
                let counters = OutputCounters {
                    uplink: uplink.clone(),
                    ..output_counters(record, outputs)
                };
                feed.on_status(&s, counters, service.ready());
            }
            record.send(Record::Log {
                t_us: s.t_us,
                level: LogLevel::Info,
                text: line,
            });
            statuses += 1;
            if statuses.is_multiple_of(TRIM_EVERY_STATUS) {
                crate::rt::release_free_memory();
            }
            if let Some(h) = &hud {
                fill_hud(h, &s, record, (err, robot_lost.clone(), uplink_said));
            }
        }
    }
    Watched {
        errors,
        robot_lost,
        last,
    }
}

/// The simulated robot, where it runs: its exit named once (the machine is then lost), and its
/// ground truth recorded on the station's clock (robot time = station time + offset).
fn watch_sim(
    sim: &mut (SimThread, TruthTail),
    record: &RecordSender,
    clock: MonotonicClock,
    offset_us: Option<f64>,
    robot_lost: &mut Option<String>,
) {
    let (thread, truth) = sim;
    if let Some(why) = thread.take_exit() {
        // The machine is lost: the link watchdog stops commanding and alarms.
        let line = format!("error: the simulated robot stopped: {why}; the machine is lost");
        warn(&line);
        record.send(Record::Log {
            t_us: clock.now_us(),
            level: LogLevel::Error,
            text: line,
        });
        *robot_lost = Some(format!("the simulated robot stopped: {why}"));
    }
    truth.read_new(|sample| {
        if let (Some(off), Some(joints)) = (offset_us, sample.joints) {
            let t_us = (sample.t_us as f64 - off).max(0.0) as u64;
            record.send(Record::Truth {
                t_us,
                joints,
                bricks: sample.bricks.clone(),
                grasped: sample.grasped,
            });
        }
    });
}

/// The window's HUD from a status report, with the prediction's error, why the machine was
/// lost and the uplink in words, where each is known.
fn fill_hud(
    h: &HudFeed<'_>,
    s: &ControlStatus,
    record: &RecordSender,
    (err, robot_lost, uplink): (Option<f64>, Option<String>, Option<String>),
) {
    if let Ok(mut slot) = h.slot.lock() {
        *slot = window::hud::HudStatus {
            world: std::mem::take(&mut slot.world),
            task: std::mem::take(&mut slot.task),
            late_p99_us: s.late_p99_us,
            late_max_us: s.late_max_us,
            telemetry: s.telemetry,
            commands_dropped: s.commands_dropped,
            recording: h.recording.clone(),
            recorder_dropped: record.dropped(),
            prediction_error_mm: err,
            robot_lost,
            uplink,
        };
    }
}

/// The recorder's and the live view's counters now.
pub(crate) fn output_counters(record: &RecordSender, outputs: &Outputs) -> OutputCounters {
    OutputCounters {
        recorder_dropped: record.dropped(),
        live: outputs.live_stats(),
        uplink: None,
    }
}

/// The simulated cameras' rate control now, as the recording names it.
fn uplink_rate(sampler: &site_sensors::RateSampler) -> Option<control::records::UplinkRate> {
    let p = sampler.now()?;
    Some(control::records::UplinkRate {
        estimate_kbit_s: p.estimate_kbit_s,
        queue_ms: p.queue_ms,
        cameras: sampler
            .names()
            .iter()
            .zip(p.cameras_kbit_s.iter().zip(&p.frame_shares))
            .map(|(name, (kbit_s, share))| control::records::CameraRate {
                camera: name.clone(),
                kbit_s: *kbit_s,
                frame_share: *share,
            })
            .collect(),
        depth: p
            .depth_kbit_s
            .zip(p.depth_image_share)
            .map(|(kbit_s, image_share)| control::records::DepthShare {
                kbit_s,
                image_share,
            }),
    })
}

/// The uplink in words: the estimate, the queue and each camera's aim (with the share of
/// its frames where it sends fewer).
fn uplink_words(u: &control::records::UplinkRate) -> String {
    let cameras: Vec<String> = u
        .cameras
        .iter()
        .map(|c| {
            let share = if c.frame_share < 1.0 {
                format!(" ({:.0} % of frames)", 100.0 * c.frame_share)
            } else {
                String::new()
            };
            format!("{} {:.0}{share}", c.camera, c.kbit_s)
        })
        .collect();
    let depth = u.depth.as_ref().map_or_else(String::new, |d| {
        let share = if d.image_share < 1.0 {
            format!(" ({:.0} % of images)", 100.0 * d.image_share)
        } else {
            String::new()
        };
        format!(", depth {:.0} kbit/s{share}", d.kbit_s)
    });
    format!(
        "{:.2} Mbit/s, queue {:.0} ms, cameras {} kbit/s{depth}",
        u.estimate_kbit_s * 1e-3,
        u.queue_ms,
        cameras.join(", ")
    )
}

/// The status line's word on the cameras: how old each one's latest picture is, so that a
/// reader of the log sees a stream that lags or has stopped.
fn video_ages(board: &video::board::Board, now_us: u64) -> String {
    let ages: Vec<String> = board
        .picture_ages_s(now_us)
        .into_iter()
        .map(|(name, age)| match age {
            Some(s) => format!("{name} {s:.1} s"),
            None => format!("{name} none"),
        })
        .collect();
    format!(" | pictures' age {}", ages.join(", "))
}

/// The status line as a log event, with the fields the site's tools filter on.
fn log_status(s: &ControlStatus, line: &str) {
    let reasons: Vec<&str> = s.reasons.names().collect();
    tracing::info!(
        target: "vcrd::status",
        safety = %control::safety::status_text(s.reasons, s.estop, s.link_alarm),
        reasons = %reasons.join(","),
        estop = s.estop,
        link_alarm = s.link_alarm,
        uplink_ms = s.uplink_ms.unwrap_or(f64::NAN),
        downlink_ms = s.downlink_ms.unwrap_or(f64::NAN),
        telemetry = s.telemetry,
        late_p99_us = s.late_p99_us,
        "{line}"
    );
}

/// What the main thread saw while the daemon ran.
pub(crate) struct Watched {
    /// Prediction errors against the simulator's truth, mm.
    pub(crate) errors: Vec<f64>,
    /// Why the machine was lost, if it was.
    pub(crate) robot_lost: Option<String>,
    /// The last status the control thread sent.
    pub(crate) last: Option<ControlStatus>,
}
