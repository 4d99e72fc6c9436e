//! The `vcr-control` thread: a fixed-rate loop around `ControlCore::tick` that never blocks
//! and never allocates once started. It drains telemetry and input, ticks, queues the
//! command, shows the display, records state and safety changes, and reports its timing.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};

use collision::scene::brick_pose;
use control::ControlCore;
use control::operator::OperatorInput;
use control::records::{
    Display, DisplayHandoff, MAX_RECORDED_BRICKS, Record, RecordSender, Shown, TickRecord,
};
use control::stats::{Samples, percentiles};
use wire::protocol::{EStop, Message, Telemetry};
use wire::{Clock as _, MonotonicClock};

use crate::link::{CommandQueue, Queued};
use crate::status::ControlStatus;

/// The control loop's rates.
#[derive(Clone, Copy, Debug)]
pub struct Rates {
    pub rate_hz: f64,
    pub status_interval_s: f64,
    /// A state record every this many ticks.
    pub record_every: u64,
    /// The display shows the virtual robot (predictor on) or the delayed telemetry.
    pub show_predicted: bool,
    /// A gamepad reads the force feedback: worked out each tick only then.
    pub feedback: bool,
}

/// What the control loop reports when it ends.
#[derive(Clone, Copy, Debug)]
pub struct LoopSummary {
    pub ticks: u64,
    /// Tick lateness p50, p99 and max.
    pub lateness_us: [f64; 3],
    pub commands_dropped: u64,
    /// Operator inputs safety refused as corrupt (NaN, out of range), from any source.
    pub bad_inputs: u64,
    /// What the telemetry plausibility check rejected or dropped.
    pub telemetry_check: control::telemetry_check::TelemetryCheckStats,
}

impl Default for LoopSummary {
    fn default() -> Self {
        Self {
            ticks: 0,
            lateness_us: [f64::NAN; 3],
            commands_dropped: 0,
            bad_inputs: 0,
            telemetry_check: Default::default(),
        }
    }
}

/// The safety state the recording marks changes of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct SafetyState {
    reasons: control::safety::Reasons,
    estop_latched: bool,
    link_alarm: bool,
}

/// The joystick's feedback for a tick: the grip force from the latest telemetry, and the
/// nearer of the gripper's and the arm's approach to a guard stop.
fn feel(
    core: &ControlCore,
    out: &control::tick::TickOutput,
    full_grip_n: f64,
) -> control::feedback::Feedback {
    let (gripper, arm) = control::safety::guard_closeness(&out.clearances, &core.safety.config);
    control::feedback::feedback(
        core.grip_force_n.unwrap_or(0.0),
        full_grip_n,
        gripper.max(arm),
    )
}

/// Reason-only changes are recorded at most this often (a limit can flicker every tick).
const SAFETY_EVENT_MIN_US: u64 = 50_000;

fn tick_record(core: &ControlCore, now: u64, out: &control::tick::TickOutput) -> TickRecord {
    let d = &core.predictor.delays;
    let bricks = core.scene().bricks();
    let mut r = TickRecord {
        t_us: now,
        virtual_q: core.virtual_q,
        predicted_q: core.predictor.predicted_joints(),
        real_q: core.delayed_q(),
        real_sampled_us: core.delayed_sampled_us(),
        requested_rates: out.requested,
        decision: out.decision,
        link_alarm: core.safety.link_alarm(),
        estop_latched: core.safety.estop_latched(),
        clearance_m: out.clearance_m,
        grasped: out.grasped,
        contacts: out.contacts,
        uplink_ms: d.uplink_us.map(|u| u * 1e-3),
        downlink_ms: d.downlink_us.map(|u| u * 1e-3),
        brick_count: bricks.len().min(MAX_RECORDED_BRICKS) as u8,
        mode: out.mode,
        clearances: out.clearances,
        uncertainty_mm: core.predictor.uncertainty_m().map(|m| m * 1e3),
        ..TickRecord::default()
    };
    for (slot, b) in r.bricks.iter_mut().zip(bricks) {
        *slot = b.base_from_brick;
    }
    r
}

/// What the control thread takes and gives: its queues, its records and the display's
/// handoffs.
pub struct ControlEnds {
    pub clock: MonotonicClock,
    pub telemetry: Receiver<(u64, Telemetry)>,
    pub inputs: Receiver<(u64, OperatorInput)>,
    pub commands: CommandQueue,
    pub status: SyncSender<ControlStatus>,
    pub quit: Arc<AtomicBool>,
    pub record: RecordSender,
    pub display: Display,
    /// The window's handoff, where a window is open: safety then watches its frames.
    pub handoff: Option<DisplayHandoff>,
    /// The bricks as the site's registered world has them, where the world follows the site.
    pub world: Option<Receiver<Vec<[f64; 4]>>>,
}

/// Runs the loop until asked to quit, then commands a quarter second of hold so that the
/// machine is stopped when the link closes.
pub fn control_loop(
    core: ControlCore,
    ends: ControlEnds,
    rates: Rates,
    mut pacer: crate::rt::Pacer,
) -> LoopSummary {
    let mut l = ControlLoop::new(core, ends, rates);
    let period_us = (1.0e6 / rates.rate_hz) as u64;
    let mut next = l.ends.clock.now_us() + period_us;
    loop {
        // Wait for the deadline only: never block on anything else.
        pacer.wait_until(&l.ends.clock, next);
        let now = l.ends.clock.now_us();
        l.on_wake(now.saturating_sub(next) as f64);
        next += period_us;
        if next <= now {
            next = now + period_us;
        }
        let (quitting, oldest_input) = l.drain(now);
        let out = l.core.tick(now);
        l.show(&out);
        l.hand_off_and_record(now, &out, oldest_input);
        l.send_commands(now, &out);
        if now >= l.next_status_us {
            l.report(now, &out);
        }
        if quitting && l.stopping_ticks > (rates.rate_hz * 0.25) as u64 {
            return l.summary();
        }
    }
}

/// The loop's state between ticks, sized once at the start.
struct ControlLoop {
    core: ControlCore,
    ends: ControlEnds,
    rates: Rates,
    lateness: Samples,
    /// Lateness of the current status interval, sized once; ranked in place and cleared at
    /// each status.
    window: Vec<f64>,
    next_status_us: u64,
    ticks: u64,
    dropped: u64,
    telemetry_count: u64,
    newest_input: Option<u64>,
    /// The window's input-to-photon: the oldest input it has not been handed yet.
    window_missed: Option<u64>,
    full_grip_n: f64,
    estop_sent: bool,
    stopping_ticks: u64,
    safety_state: SafetyState,
    safety_event_us: u64,
    /// The site's bricks as last received, until the scene takes them (a held brick keeps
    /// their number as it is until it is let go).
    pending_bricks: Option<Vec<[f64; 4]>>,
    /// A world registered from depth has been taken into the scene.
    world_applied: bool,
}

impl ControlLoop {
    fn new(mut core: ControlCore, ends: ControlEnds, rates: Rates) -> Self {
        let window_len = (rates.rate_hz * rates.status_interval_s) as usize + 16;
        if ends.handoff.is_some() {
            core.safety.watch_display();
        }
        let next_status_us = ends.clock.now_us() + (rates.status_interval_s * 1e6) as u64;
        Self {
            full_grip_n: control::feedback::full_grip_force_n(core.robot()),
            core,
            ends,
            rates,
            lateness: Samples::new(1 << 18),
            window: Vec::with_capacity(window_len),
            next_status_us,
            ticks: 0,
            dropped: 0,
            telemetry_count: 0,
            newest_input: None,
            window_missed: None,
            estop_sent: false,
            stopping_ticks: 0,
            safety_state: SafetyState::default(),
            safety_event_us: 0,
            pending_bricks: None,
            world_applied: false,
        }
    }

    fn on_wake(&mut self, late_us: f64) {
        self.lateness.push(late_us);
        if self.window.len() < self.window.capacity() {
            self.window.push(late_us);
        }
        self.ticks += 1;
    }

    /// Takes the telemetry, the display's last present and the inputs that arrived; once
    /// quitting, inputs are dropped and the deadman released. Returns whether quitting and the
    /// oldest input taken.
    fn drain(&mut self, now: u64) -> (bool, Option<u64>) {
        let core = &mut self.core;
        while let Ok((t, tel)) = self.ends.telemetry.try_recv() {
            core.on_telemetry(t, &tel);
            self.telemetry_count += 1;
        }
        if let Some(world) = &self.ends.world {
            // The newest world only: the world thread sends one only when it changes.
            if let Some(bricks) = world.try_iter().last() {
                self.pending_bricks = Some(bricks);
            }
            if self
                .pending_bricks
                .as_ref()
                .is_some_and(|b| core.set_bricks(b))
            {
                self.pending_bricks = None;
                self.world_applied = true;
            }
        }
        if let Some(t) = self
            .ends
            .handoff
            .as_ref()
            .and_then(DisplayHandoff::last_presented_us)
        {
            core.safety.on_display_presented(t);
        }
        let quitting = self.ends.quit.load(Ordering::SeqCst);
        let mut oldest_input: Option<u64> = None;
        while let Ok((t, i)) = self.ends.inputs.try_recv() {
            if !quitting {
                core.on_input(t, i);
                self.newest_input = Some(t);
                oldest_input = oldest_input.or(Some(t));
                self.ends.record.send(Record::Input { t_us: t, input: i });
            }
        }
        if quitting {
            // Stop: the deadman is released, so the next ticks command a hold.
            core.on_input(now, OperatorInput::default());
            self.stopping_ticks += 1;
        }
        (quitting, oldest_input)
    }

    /// What the operator's display and joystick show, where the display is not being read.
    fn show(&self, out: &control::tick::TickOutput) {
        let core = &self.core;
        if let Ok(mut d) = self.ends.display.try_lock() {
            let shown = core.displayed(self.rates.show_predicted);
            let mut bricks = [[0.0; 4]; MAX_RECORDED_BRICKS];
            let poses = core
                .scene()
                .bricks()
                .iter()
                .map(|b| brick_pose(&b.base_from_brick));
            let brick_count = bricks.iter_mut().zip(poses).map(|(to, p)| *to = p).count();
            *d = Shown {
                bricks,
                brick_count: brick_count as u8,
                world_registered: self.world_applied,
                grasped: out.grasped,
                robot: shown.robot,
                safety_reasons: out.decision.reasons,
                lag_s: shown.lag_s,
                round_trip_us: core
                    .predictor
                    .delays
                    .uplink_us
                    .zip(core.predictor.delays.downlink_us)
                    .map(|(u, d)| u + d),
                feedback: if self.rates.feedback {
                    feel(core, out, self.full_grip_n)
                } else {
                    control::feedback::Feedback::default()
                },
            };
        }
    }

    /// One state record a tick at most, for the window and the recorder alike; and the grasp
    /// and safety events.
    fn hand_off_and_record(
        &mut self,
        now: u64,
        out: &control::tick::TickOutput,
        oldest_input: Option<u64>,
    ) {
        let record = &self.ends.record;
        let recording_tick =
            record.is_enabled() && self.ticks.is_multiple_of(self.rates.record_every);
        if self.ends.handoff.is_some() || recording_tick {
            let state = tick_record(&self.core, now, out);
            if let Some(h) = &self.ends.handoff {
                h.offer(&state, oldest_input, &mut self.window_missed);
            }
            if recording_tick {
                record.send(Record::Tick(state));
            }
        }
        if !record.is_enabled() {
            return;
        }
        if let Some(event) = out.grasp_event {
            record.send(Record::Grasp { t_us: now, event });
        }
        let s = SafetyState {
            reasons: out.decision.reasons,
            estop_latched: self.core.safety.estop_latched(),
            link_alarm: self.core.safety.link_alarm(),
        };
        let major = s.estop_latched != self.safety_state.estop_latched
            || s.link_alarm != self.safety_state.link_alarm;
        if s != self.safety_state
            && (major || now.saturating_sub(self.safety_event_us) >= SAFETY_EVENT_MIN_US)
        {
            self.safety_state = s;
            self.safety_event_us = now;
            record.send(Record::Safety {
                t_us: now,
                reasons: s.reasons,
                estop_latched: s.estop_latched,
                link_alarm: s.link_alarm,
            });
        }
    }

    /// An e-stop once when it latches, and the tick's command.
    fn send_commands(&mut self, now: u64, out: &control::tick::TickOutput) {
        let commands = &self.ends.commands;
        if out.decision.estop && !self.estop_sent {
            self.estop_sent = true;
            let _ = commands.try_send(Queued {
                message: Message::EStop(EStop {
                    seq: 1,
                    time_us: now,
                    source: 1,
                }),
                input_us: None,
            });
        }
        if !out.decision.estop {
            self.estop_sent = false;
        }
        if let Some(c) = out.command {
            let q = Queued {
                message: Message::Command(c),
                input_us: self.newest_input.take(),
            };
            if !commands.try_send(q) {
                self.dropped += 1;
            }
        }
    }

    /// The status interval's lateness, the loop and predictor records, and the status the
    /// main thread prints.
    fn report(&mut self, now: u64, out: &control::tick::TickOutput) {
        self.next_status_us += (self.rates.status_interval_s * 1e6) as u64;
        let window = &mut self.window;
        let max = window.iter().copied().fold(0.0, f64::max);
        let late_counts = control::stats::lateness_counts(window);
        let late_sum_us = window.iter().sum();
        let p99 = if window.is_empty() {
            f64::NAN
        } else {
            let k = ((window.len() as f64 * 0.99) as usize).min(window.len() - 1);
            *window.select_nth_unstable_by(k, f64::total_cmp).1
        };
        window.clear();
        let core = &self.core;
        let tip = core.predictor.predicted_joints().map(|m| {
            core.robot()
                .base_from_upper_tip(&m)
                .translation
                .vector
                .into()
        });
        let d = &core.predictor.delays;
        let record = &self.ends.record;
        record.send(Record::Loop {
            t_us: now,
            ticks: self.ticks,
            late_p99_us: p99,
            late_max_us: max,
            commands_dropped: self.dropped,
            telemetry: self.telemetry_count,
        });
        let uncertainty_mm = core.predictor.uncertainty_m().map(|m| m * 1e3);
        let estimates = core.predictor.estimates();
        record.send(Record::Predictor {
            t_us: now,
            adaptive: core.predictor.adaptive,
            estimates,
            uncertainty_mm,
        });
        let _ = self.ends.status.try_send(ControlStatus {
            t_us: now,
            ticks: self.ticks,
            late_p99_us: p99,
            late_max_us: max,
            uplink_ms: d.uplink_us.map(|u| u * 1e-3),
            downlink_ms: d.downlink_us.map(|u| u * 1e-3),
            offset_us: d.offset_us,
            predicted_tip: tip,
            link_alarm: core.safety.link_alarm(),
            estop: core.safety.estop_latched(),
            reasons: out.decision.reasons,
            grasped: out.grasped,
            clearance_m: out.clearance_m,
            telemetry: self.telemetry_count,
            commands_dropped: self.dropped,
            adaptive: core.predictor.adaptive,
            uncertainty_mm,
            estimates,
            late_counts,
            late_sum_us,
            telemetry_skipped: core.telemetry_check.stats.skipped,
        });
    }

    fn summary(&self) -> LoopSummary {
        let (p50, p99, max) = percentiles(&self.lateness.sorted());
        LoopSummary {
            ticks: self.ticks,
            lateness_us: [p50, p99, max],
            commands_dropped: self.dropped,
            bad_inputs: self.core.safety.bad_inputs(),
            telemetry_check: self.core.telemetry_check.stats,
        }
    }
}
