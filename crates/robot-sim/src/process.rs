//! The simulated robot running (`vcrd robot-sim`, or a thread of `vcrd run --sim`): the far
//! end of the link — the onboard controller with the machine in process (or, with `[sim] bus`,
//! the whole chain through a CANopen bus: `chain_process`) behind a real serial, slcan, CAN or
//! UDP transport, with its own watchdog and latched e-stop, emulating a slow link in both
//! directions, and handing its ground truth to a file or a channel. A peer that misbehaves, a
//! stalled device or a failed send never ends it: errors are counted and it goes on.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kinematics::Robot;
use wire::protocol::Message;
use wire::{Clock as _, MonotonicClock, Transport};

use crate::STEP_US;
use crate::site::SiteMachine;
pub use crate::site::{SimError, SimOptions, SiteOptions, Truth, TruthSink};

/// The running machine: the machine at its site, and its link.
struct RunningMachine {
    m: SiteMachine,
    link: Box<dyn Transport>,
}

impl RunningMachine {
    fn start(robot: Robot, a: &SimOptions) -> Result<(Self, MonotonicClock), SimError> {
        let m = SiteMachine::start(robot, a)?;
        let (link, clock) = crate::machine_link::machine_link(a)?;
        Ok((
            Self {
                m,
                link: Box::new(link),
            },
            clock,
        ))
    }

    /// Sends one telemetry sample at `now` (after checking the grasp at the true pose) and
    /// writes its ground truth.
    fn telemetry(&mut self, now: u64) {
        let tel = self.m.telemetry(now);
        if self.link.send(&Message::Telemetry(tel)).is_err() {
            // A stalled device or a vanished peer: the frame is dropped and counted.
            self.m.ctl.summary.send_errors += 1;
        }
    }
}

/// Runs the simulated robot until its duration ends or `stop` is set; returns its summary as
/// JSON. Only a bad start is an error: once running, nothing a peer does ends it.
pub fn run(robot: Robot, a: &SimOptions, stop: &AtomicBool) -> Result<String, SimError> {
    if a.machine.bus {
        return crate::chain_process::run_chain(robot, a, stop);
    }
    let (mut m, clock) = RunningMachine::start(robot, a)?;
    let period_us = (1.0e6 / a.telemetry_hz) as u64;
    let end_us = a.duration_s.map(|d| (d.max(0.0) * 1.0e6) as u64);
    let mut next_step = clock.now_us();
    let mut next_telemetry = next_step;
    loop {
        let now = clock.now_us();
        if end_us.is_some_and(|e| now >= e) || stop.load(Ordering::SeqCst) {
            break;
        }
        // Sleep until a message arrives or the next telemetry is due; the physics catches up
        // in fixed steps on waking, so the machine moves exactly as if stepped every
        // millisecond without waking every millisecond.
        let wait = Duration::from_micros(next_telemetry.saturating_sub(now));
        let received = m.link.recv(wait);
        let now = clock.now_us();
        // Catch up on physics (bounded, so a stall does not spin forever).
        let mut steps = 0;
        while next_step <= now && steps < 1000 {
            m.m.ctl.step(next_step);
            next_step += STEP_US;
            steps += 1;
        }
        if next_step <= now {
            next_step = now + STEP_US;
        }
        match received {
            Ok(Some(msg)) => m.m.ctl.on_message(msg, now),
            Ok(None) => {}
            Err(_) => {
                // An unplugged adapter or a broken line: counted; the watchdog holds the
                // machine meanwhile, and a device that comes back is read again.
                m.m.ctl.summary.receive_errors += 1;
                std::thread::sleep(wait.min(Duration::from_millis(10)));
            }
        }
        if now >= next_telemetry {
            next_telemetry += period_us;
            if next_telemetry <= now {
                next_telemetry = now + period_us;
            }
            m.telemetry(now);
        }
    }
    m.m.ctl.summary.link = m.link.stats();
    m.m.ctl.summary.controller = m.m.ctl.controller.counts;
    m.m.ctl.summary.truth_write_errors = m.m.site.truth_write_errors;
    Ok(serde_json::to_string(&m.m.ctl.summary)?)
}
