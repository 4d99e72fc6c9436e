//! The simulated machine's devices as their own process (`vcrd robot-sim --devices-slcan`):
//! its valve drives and encoders as CANopen nodes on a real bus, the plant behind them, for
//! the onboard controller (`vcrd onboard`) to drive. No link and no controller here: this is
//! the machine as an integrator's CAN bus sees it. Ground truth as the linked simulator
//! writes it; a frame that cannot be sent or a failed read is counted, never fatal.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kinematics::Robot;
use plant::SimulatedMachine;
use serde::Serialize;
use transport::BusAddress;
use wire::{Clock as _, MonotonicClock};

use crate::STEP_US;
use crate::bus_machine::BusMachine;
use crate::site::{SimError, Site, SiteOptions, simulated_robot};

/// Most frames taken off the bus in one turn (a babbling node cannot starve the physics).
const FRAMES_PER_TURN: usize = 256;

/// Everything the devices' process needs besides its robot description.
#[derive(Clone, Debug)]
pub struct DevicesOptions {
    pub bus: BusAddress,
    /// The machine's mismatch and structure (its link impairment is not used: no link).
    pub machine: SimulatedMachine,
    pub site: SiteOptions,
    /// Ground truth this often.
    pub truth_hz: f64,
    pub duration_s: Option<f64>,
}

/// What the devices' process did, printed as JSON when it stops.
#[derive(Debug, Default, Serialize)]
pub struct DevicesSummary {
    pub frames_received: u64,
    pub frames_sent: u64,
    pub send_errors: u64,
    pub receive_errors: u64,
    pub truth_write_errors: u64,
    /// Each node's NMT state and (valve drives) CiA 408 state at the end.
    pub nodes: Vec<String>,
    /// How regularly the master's SYNC (and with it the drives' RPDOs) arrived.
    pub sync: Option<onboard::period::PeriodSummary>,
}

/// Runs the nodes and the plant until the duration ends or `stop` is set.
pub fn run_devices(
    robot: Robot,
    a: &DevicesOptions,
    stop: &AtomicBool,
) -> Result<String, SimError> {
    let mut bus = transport::open_bus(&a.bus)?;
    let summary = serve_devices(
        robot,
        &a.machine,
        &a.site,
        a.truth_hz,
        a.duration_s,
        bus.as_mut(),
        stop,
    )?;
    Ok(serde_json::to_string(&summary)?)
}

/// The nodes and the plant on `bus` until `duration_s` ends or `stop` is set.
pub fn serve_devices(
    robot: Robot,
    machine: &SimulatedMachine,
    site: &SiteOptions,
    truth_hz: f64,
    duration_s: Option<f64>,
    bus: &mut dyn wire::CanBus,
    stop: &AtomicBool,
) -> Result<DevicesSummary, SimError> {
    machine.validate().map_err(SimError::RunningMachine)?;
    let mut site = Site::open(&robot, site)?;
    let (sim, _) = simulated_robot(robot, machine, u64::MAX);
    let mut machine = BusMachine::new(sim.machine);
    let clock = MonotonicClock::new();
    let mut summary = DevicesSummary::default();
    let truth_period_us = (1.0e6 / truth_hz.clamp(1.0, 1000.0)) as u64;
    let end_us = duration_s.map(|d| (d.max(0.0) * 1.0e6) as u64);
    let mut next_step = clock.now_us();
    let mut next_truth = next_step;
    let mut out = Vec::new();
    let mut sync = onboard::period::PeriodStats::default();
    while !stop.load(Ordering::SeqCst) && end_us.is_none_or(|e| clock.now_us() < e) {
        // Everything waiting on the bus, the first within the wait: a turn that took one frame
        // while the physics caught up would fall further behind with every turn.
        let mut wait = Duration::from_micros(next_step.saturating_sub(clock.now_us()).max(100));
        for _ in 0..FRAMES_PER_TURN {
            match bus.recv(wait) {
                Ok(Some(f)) => {
                    summary.frames_received += 1;
                    if f.id == canopen::cob::SYNC && f.len == 0 {
                        sync.arrived(clock.now_us());
                    }
                    machine.on_frame(&f, clock.now_us(), &mut |g| out.push(g));
                }
                Ok(None) => break,
                Err(_) => {
                    summary.receive_errors += 1;
                    std::thread::sleep(Duration::from_millis(10));
                    break;
                }
            }
            wait = Duration::ZERO;
        }
        let now = clock.now_us();
        machine.poll(now, &mut |g| out.push(g));
        for f in out.drain(..) {
            match bus.send(&f) {
                Ok(()) => summary.frames_sent += 1,
                Err(_) => summary.send_errors += 1,
            }
        }
        // The physics catches up in fixed steps, bounded so that a stall does not spin.
        let mut steps = 0;
        while next_step <= now && steps < 1000 {
            machine.step(STEP_US as f64 * 1e-6);
            next_step += STEP_US;
            steps += 1;
        }
        if next_step <= now {
            next_step = now + STEP_US;
        }
        if now >= next_truth {
            next_truth = now + truth_period_us;
            let enabled = machine.nodes[..5]
                .iter()
                .all(|n| n.drive_state() == canopen::cia408::DriveState::Active);
            site.observe(&mut machine.machine, now, enabled);
        }
    }
    summary.truth_write_errors = site.truth_write_errors;
    let sync_ms = machine.machine.robot.description().bus.sync_period_ms;
    summary.sync = sync.summary(f64::from(sync_ms));
    summary.nodes = machine
        .nodes
        .iter()
        .map(|n| {
            format!(
                "{} {}{}",
                n.node,
                n.nmt_state().name(),
                if n.kind == crate::nodes::NodeKind::Valve {
                    format!(" {}", n.drive_state().name())
                } else {
                    String::new()
                }
            )
        })
        .collect();
    Ok(summary)
}
