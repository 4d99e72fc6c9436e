//! The onboard controller's loop, as `vcrd onboard` runs it on the machine's computer and the
//! experiment runs it in a thread: the link to the daemon, the machine's CANopen bus and the
//! enable output handed in (so this does no IO of its own), the clock injected. Each turn
//! takes what the bus and the link brought, ticks the controller at the SYNC period, sends its
//! frames, and telemetry at its rate. Nothing a peer or a node does ends it: errors are
//! counted, bus events said through `on_event`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use canopen::boot::{BootError, Timeouts};
use canopen::pdo::PdoError;
use kinematics::Robot;
use serde::Serialize;
use wire::protocol::{MachineFault, Message, machine_fault};
use wire::{CanBus, Clock, Transport};

use crate::bus_plan::BusPlan;
use crate::canopen_devices::{BusEvent, CanopenDevices, NodeFault};
use crate::{Controller, ControllerCounts, Devices as _, EnableLine, WithEnable};

/// How the loop runs.
#[derive(Clone, Copy, Debug)]
pub struct OnboardOptions {
    pub telemetry_hz: f64,
    pub watchdog_us: u64,
    /// Stop after this long (default: until `stop`).
    pub duration_us: Option<u64>,
    pub timeouts: Timeouts,
}

impl OnboardOptions {
    /// Telemetry at `telemetry_hz`, the watchdog at `watchdog_ms`, for `duration_s` (or until
    /// stopped), the boot's default timeouts.
    pub fn new(telemetry_hz: f64, watchdog_ms: f64, duration_s: Option<f64>) -> Self {
        Self {
            telemetry_hz,
            watchdog_us: (watchdog_ms * 1000.0) as u64,
            duration_us: duration_s.map(|s| (s.max(0.0) * 1e6) as u64),
            timeouts: Timeouts::default(),
        }
    }
}

/// The loop's ends.
pub struct OnboardEnds<'e> {
    pub link: &'e mut dyn Transport,
    pub bus: &'e mut dyn CanBus,
    pub enable: &'e mut dyn EnableLine,
}

impl std::fmt::Debug for OnboardEnds<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnboardEnds").finish_non_exhaustive()
    }
}

/// Why the loop could not start.
#[derive(Debug, thiserror::Error)]
pub enum OnboardError {
    #[error("the machine description's bus: {0}")]
    Plan(#[from] PdoError),
    #[error("the bus's boot: {0}")]
    Boot(#[from] BootError),
    #[error("a telemetry rate of {0} Hz is outside [1, 1000]")]
    TelemetryRate(f64),
}

/// What the onboard controller did.
#[derive(Debug, Default, Serialize)]
pub struct OnboardSummary {
    #[serde(flatten)]
    pub controller: ControllerCounts,
    /// From the reset to every node operational, when they all came up.
    pub boot_ms: Option<f64>,
    pub bus_frames_sent: u64,
    pub bus_frames_received: u64,
    pub bus_errors: u64,
    /// The last of them, in words.
    pub last_bus_error: Option<String>,
    pub link_send_errors: u64,
    pub link_receive_errors: u64,
    /// Everything the bus said, in order (the last 100).
    pub events: Vec<String>,
    pub link: wire::LinkStats,
    pub bus: wire::LinkStats,
    /// The frames the plan puts on the bus each second, and the share of its bitrate they
    /// take with worst-case stuffing.
    pub bus_planned_frames_per_s: f64,
    pub bus_planned_load: f64,
    /// Frames on the bus each second, as this end sent and received them.
    pub bus_frames_per_s: f64,
    /// How regularly the first stroke encoder's TPDO arrived.
    pub encoder_tpdo: Option<crate::period::PeriodSummary>,
}

/// What the link hears of the bus's faults: each standing one when it starts and every second
/// while it stands (a lost datagram is made good), its clearing once, and each emergency as it
/// comes.
#[derive(Debug, Default)]
pub struct FaultReports {
    standing: Vec<NodeFault>,
    next_repeat_us: u64,
    seq: u32,
}

/// A standing fault is said again this often.
pub const FAULT_REPEAT_US: u64 = 1_000_000;

impl FaultReports {
    fn message(&mut self, now: u64, f: &NodeFault, register: u8, active: bool) -> MachineFault {
        self.seq = self.seq.wrapping_add(1);
        MachineFault {
            seq: self.seq,
            time_us: now,
            node: f.node,
            what: f.what,
            code: f.code,
            register,
            active,
        }
    }

    /// The messages for the faults standing at `now`.
    pub fn update(&mut self, now: u64, current: Vec<NodeFault>, out: &mut Vec<MachineFault>) {
        let gone: Vec<NodeFault> = self
            .standing
            .iter()
            .filter(|f| !current.contains(f))
            .copied()
            .collect();
        for f in &gone {
            let m = self.message(now, f, 0, false);
            out.push(m);
        }
        if current != self.standing || (now >= self.next_repeat_us && !current.is_empty()) {
            for f in &current {
                let m = self.message(now, f, 0, true);
                out.push(m);
            }
            self.next_repeat_us = now + FAULT_REPEAT_US;
        }
        self.standing = current;
    }

    /// The message relaying an emergency.
    pub fn emergency(&mut self, now: u64, (node, code, register): (u8, u16, u8)) -> MachineFault {
        let f = NodeFault {
            node,
            what: machine_fault::EMERGENCY,
            code,
        };
        self.message(now, &f, register, true)
    }
}

/// Most frames taken from the bus in one turn, so that a babbling node cannot starve the link.
const FRAMES_PER_TURN: usize = 256;

struct Turn<'e, 'p, 'c, C> {
    ends: OnboardEnds<'e>,
    master: CanopenDevices<'p>,
    clock: &'c C,
    summary: OnboardSummary,
    faults: FaultReports,
    /// The first stroke encoder's TPDO: its COB-ID and its arrivals.
    encoder_tpdo: (u16, crate::period::PeriodStats),
}

impl<C: Clock> Turn<'_, '_, '_, C> {
    /// Everything waiting on the bus, the first within `wait`.
    fn drain_bus(&mut self, wait: Duration) {
        let mut wait = wait;
        for _ in 0..FRAMES_PER_TURN {
            match self.ends.bus.recv(wait) {
                Ok(Some(f)) => {
                    self.summary.bus_frames_received += 1;
                    if f.id == self.encoder_tpdo.0 {
                        self.encoder_tpdo.1.arrived(self.clock.now_us());
                    }
                    self.master.on_frame(&f, self.clock.now_us());
                }
                Ok(None) => return,
                Err(e) => {
                    // An unplugged adapter: counted; the nodes' silence holds the machine.
                    self.summary.bus_errors += 1;
                    self.summary.last_bus_error = Some(e.to_string());
                    std::thread::sleep(Duration::from_millis(10));
                    return;
                }
            }
            wait = Duration::ZERO;
        }
    }

    fn flush_bus(&mut self) {
        for f in self.master.take_frames() {
            match self.ends.bus.send(&f) {
                Ok(()) => self.summary.bus_frames_sent += 1,
                Err(e) => {
                    self.summary.bus_errors += 1;
                    self.summary.last_bus_error = Some(e.to_string());
                }
            }
        }
    }

    /// The bus's events said (and emergencies relayed), and its standing faults reported.
    fn take_events(&mut self, on_event: &mut impl FnMut(&BusEvent)) {
        let now = self.clock.now_us();
        let mut out = Vec::new();
        let events: Vec<BusEvent> = self.master.take_events().collect();
        for e in events {
            if let Some(emergency) = e.emergency() {
                out.push(self.faults.emergency(now, emergency));
            }
            if let BusEvent::Operational { boot_us } = e {
                self.summary.boot_ms = Some(boot_us as f64 / 1000.0);
            }
            on_event(&e);
            let events = &mut self.summary.events;
            if events.len() == 100 {
                events.remove(0);
            }
            events.push(e.to_string());
        }
        self.faults.update(now, self.master.standing(), &mut out);
        for m in out {
            if self.ends.link.send(&Message::MachineFault(m)).is_err() {
                self.summary.link_send_errors += 1;
            }
        }
    }
}

/// The controller for `robot`, holding until the first valid command (its setpoint the home
/// pose's, with the nominal model's servo gains).
pub fn controller_for(robot: &Robot, watchdog_us: u64) -> Controller {
    let mut start = plant::State::default();
    if let Ok(home) = robot.actuators(&robot.home()) {
        start.swing_rad = home.swing_rad;
        for (axis, s) in start.axes.iter_mut().zip(home.strokes_m) {
            axis.stroke_m = s;
        }
    }
    Controller::new(robot, plant::Params::nominal(robot), watchdog_us, &start)
}

/// Runs until the duration ends or `stop` is set.
pub fn run<C: Clock>(
    robot: &Robot,
    o: &OnboardOptions,
    ends: OnboardEnds<'_>,
    clock: &C,
    stop: &AtomicBool,
    mut on_event: impl FnMut(&BusEvent),
) -> Result<OnboardSummary, OnboardError> {
    if !(o.telemetry_hz.is_finite() && (1.0..=1000.0).contains(&o.telemetry_hz)) {
        return Err(OnboardError::TelemetryRate(o.telemetry_hz));
    }
    let d = robot.description();
    let plan = BusPlan::new(&d.bus)?;
    let mut ctl = controller_for(robot, o.watchdog_us);
    let t0 = clock.now_us();
    let swing_max = plant::Params::nominal(robot).swing.max_speed_rad_s;
    let mut turn = Turn {
        master: CanopenDevices::start(&plan, robot, o.timeouts, swing_max, t0)?,
        ends,
        clock,
        summary: OnboardSummary::default(),
        faults: FaultReports::default(),
        encoder_tpdo: (
            canopen::cob::TPDO1 + u16::from(first_sensor(&d.bus)),
            crate::period::PeriodStats::default(),
        ),
    };
    let sync_us = u64::from(d.bus.sync_period_ms) * 1000;
    let telemetry_us = (1.0e6 / o.telemetry_hz) as u64;
    let end_us = o.duration_us.map(|d| t0 + d);
    let (mut next_sync, mut next_telemetry) = (t0, t0);
    let mut heartbeat_seq = 0u32;
    while !stop.load(Ordering::SeqCst) && end_us.is_none_or(|e| clock.now_us() < e) {
        let due = next_sync.min(next_telemetry);
        turn.drain_bus(Duration::from_micros(
            due.saturating_sub(clock.now_us()).clamp(100, 1000),
        ));
        match turn.ends.link.recv(Duration::ZERO) {
            Ok(Some(m)) => ctl.on_message(m, clock.now_us()),
            Ok(None) => {}
            Err(_) => turn.summary.link_receive_errors += 1,
        }
        let now = clock.now_us();
        turn.master.poll(now);
        if now >= next_sync {
            next_sync = (next_sync + sync_us).max(now + sync_us / 2);
            let mut devices = WithEnable::new(&mut turn.master, &mut *turn.ends.enable);
            ctl.run(&mut devices, now);
        }
        turn.flush_bus();
        if now >= next_telemetry {
            next_telemetry = (next_telemetry + telemetry_us).max(now + telemetry_us / 2);
            // Until every sensor has spoken there is nothing measured to report: heartbeats
            // keep the link alive meanwhile (and the machine's faults say why).
            let m = if turn.master.has_measured() {
                let sensed = turn.master.sense(now);
                Message::Telemetry(ctl.telemetry(now, &sensed))
            } else {
                heartbeat_seq = heartbeat_seq.wrapping_add(1);
                Message::Heartbeat(wire::protocol::Heartbeat {
                    seq: heartbeat_seq,
                    time_us: now,
                })
            };
            if turn.ends.link.send(&m).is_err() {
                turn.summary.link_send_errors += 1;
            }
            turn.flush_bus();
        }
        turn.take_events(&mut on_event);
    }
    let run_s = clock.now_us().saturating_sub(t0) as f64 * 1e-6;
    let mut summary = turn.summary;
    (summary.bus_planned_frames_per_s, summary.bus_planned_load) = plan.load();
    summary.bus_frames_per_s =
        (summary.bus_frames_sent + summary.bus_frames_received) as f64 / run_s.max(1e-6);
    summary.encoder_tpdo = turn.encoder_tpdo.1.summary(f64::from(d.bus.sync_period_ms));
    summary.controller = ctl.counts;
    summary.link = turn.ends.link.stats();
    summary.bus = turn.ends.bus.stats();
    Ok(summary)
}

/// The node whose TPDO's period the summary reports: the boom's encoder, or its inclinometer.
fn first_sensor(bus: &kinematics::BusDescription) -> u8 {
    match bus.joint_sensors {
        kinematics::JointSensors::Encoders => bus.stroke_encoder_nodes[0],
        kinematics::JointSensors::Inclinometers => bus.inclinometer_nodes[0],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn silent(node: u8) -> NodeFault {
        NodeFault {
            node,
            what: machine_fault::SILENT,
            code: 0,
        }
    }

    #[test]
    fn a_standing_fault_is_said_at_once_every_second_and_once_more_when_it_clears() {
        let mut r = FaultReports::default();
        let mut out = Vec::new();
        r.update(0, vec![], &mut out);
        assert!(out.is_empty());
        r.update(10, vec![silent(33)], &mut out);
        assert_eq!(out.len(), 1);
        assert!(out[0].active && out[0].node == 33);
        r.update(500_000, vec![silent(33)], &mut out);
        assert_eq!(out.len(), 1, "said again before its second");
        r.update(1_000_010, vec![silent(33)], &mut out);
        assert_eq!(out.len(), 2);
        r.update(1_000_020, vec![], &mut out);
        assert_eq!(out.len(), 3);
        assert!(!out[2].active && out[2].node == 33);
        r.update(3_000_000, vec![], &mut out);
        assert_eq!(out.len(), 3, "nothing standing, nothing said");
        assert!(out.windows(2).all(|w| w[1].seq == w[0].seq.wrapping_add(1)));
    }
}
