//! The simulated robot as a real machine's whole chain (`[sim] bus = true`): the onboard
//! controller (`onboard::process`, the program a real machine runs) at the far end of the
//! link, driving the machine's valve drives and encoders as CANopen nodes over a bus in
//! memory, with the plant behind them in a thread of their own. What the link sees is what a
//! real machine's onboard computer would send.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use kinematics::Robot;
use onboard::SimEnableLine;
use onboard::process::{OnboardEnds, OnboardOptions};
use serde::Serialize;

use crate::devices_process::{DevicesSummary, serve_devices};
use crate::memory_bus::memory_bus;
use crate::site::{SimError, SimOptions};

#[derive(Serialize)]
struct ChainSummary {
    onboard: onboard::process::OnboardSummary,
    devices: DevicesSummary,
}

/// Runs the chain until its duration ends or `stop` is set; its summary as JSON.
pub fn run_chain(robot: Robot, a: &SimOptions, stop: &AtomicBool) -> Result<String, SimError> {
    a.machine.validate().map_err(SimError::RunningMachine)?;
    let d = robot.description();
    let watchdog_ms = a.watchdog_ms.unwrap_or(d.controller.watchdog_s * 1e3);
    let site = a.site_options(a.brick_mass_kg.unwrap_or(d.masses.brick_kg));
    let (mut link, clock) = crate::machine_link::machine_link(a)?;
    let (mut master_end, mut nodes_end) = memory_bus();
    let devices_stop = Arc::new(AtomicBool::new(false));
    let devices = {
        let (robot, machine, stop) = (robot.clone(), a.machine.clone(), devices_stop.clone());
        let truth_hz = a.telemetry_hz;
        std::thread::Builder::new()
            .name("vcr-sim-devices".into())
            .spawn(move || {
                serve_devices(
                    robot,
                    &machine,
                    &site,
                    truth_hz,
                    None,
                    &mut nodes_end,
                    &stop,
                )
            })
            .map_err(|source| SimError::Io {
                what: "starting the simulated devices".into(),
                source,
            })?
    };
    let options = OnboardOptions::new(a.telemetry_hz, watchdog_ms, a.duration_s);
    let ends = OnboardEnds {
        link: &mut link,
        bus: &mut master_end,
        enable: &mut SimEnableLine::default(),
    };
    let onboard = onboard::process::run(&robot, &options, ends, &clock, stop, |_| {});
    devices_stop.store(true, Ordering::SeqCst);
    let devices = devices
        .join()
        .map_err(|_| SimError::RunningMachine("the simulated devices panicked".into()))??;
    let onboard = onboard.map_err(|e| SimError::RunningMachine(e.to_string()))?;
    Ok(serde_json::to_string(&ChainSummary { onboard, devices })?)
}
