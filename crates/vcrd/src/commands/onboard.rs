//! `vcrd onboard`: the onboard controller on the machine's own computer — the robot's end of
//! the link exactly as the simulator runs it (`onboard::Controller`), driving the machine's
//! valve drives and reading its encoders on its CANopen bus as their master, with the
//! hardware enable output beside them. Runs until its duration ends or SIGINT/SIGTERM; a peer
//! that misbehaves, a silent node or a failed frame is said and counted, never the end of it.

use std::time::Duration;

use anyhow::Context as _;
use canopen::boot::Timeouts;
use onboard::bus_plan::BusPlan;
use onboard::canopen_devices::{BusEvent, CanopenDevices};
use onboard::{Controller, Devices as _, EnableError, EnableLine, SimEnableLine, WithEnable};
use serde::Serialize;
use transport::{BusAddress, CanBus};
use wire::protocol::Message;
use wire::{Clock as _, MonotonicClock, Transport};

use crate::args::OnboardArgs;

/// What the onboard controller did, printed as JSON when it stops.
#[derive(Debug, Default, Serialize)]
struct OnboardSummary {
    #[serde(flatten)]
    controller: onboard::ControllerCounts,
    /// From the reset to every node operational, when they all came up.
    boot_ms: Option<f64>,
    bus_frames_sent: u64,
    bus_frames_received: u64,
    bus_errors: u64,
    link_send_errors: u64,
    link_receive_errors: u64,
    /// Everything the bus said, in order (the last 100).
    events: Vec<String>,
    link: wire::LinkStats,
}

/// The enable output: a GPIO line, or none at all (a simulated line that only counts).
enum Enable {
    Gpio(transport::gpio::GpioOutput),
    None(SimEnableLine),
}

impl EnableLine for Enable {
    fn set(&mut self, enabled: bool) -> Result<(), EnableError> {
        match self {
            Self::Gpio(line) => line.set(enabled).map_err(|e| EnableError(e.to_string())),
            Self::None(line) => line.set(enabled),
        }
    }
}

fn open_enable(spec: Option<&str>) -> anyhow::Result<Enable> {
    let Some(spec) = spec else {
        tracing::warn!("no --enable-gpio: the drives have no hardware enable beside the bus");
        return Ok(Enable::None(SimEnableLine::default()));
    };
    let (chip, line) = spec
        .rsplit_once(':')
        .with_context(|| format!("--enable-gpio {spec:?}: expected CHIP:LINE"))?;
    let line: u32 = line
        .parse()
        .with_context(|| format!("--enable-gpio {spec:?}: {line:?} is not a line number"))?;
    Ok(Enable::Gpio(transport::gpio::GpioOutput::open(
        std::path::Path::new(chip),
        line,
    )?))
}

fn bus_address(a: &OnboardArgs, bitrate: u32) -> anyhow::Result<BusAddress> {
    if let Some(iface) = &a.bus_can {
        return Ok(BusAddress::SocketCan {
            iface: iface.clone(),
        });
    }
    let path = a.bus_slcan.clone().context("no bus given")?;
    let bitrate_code = transport::slcan_bitrate_code(bitrate)
        .with_context(|| format!("slcan has no code for bus.bitrate {bitrate}"))?;
    Ok(BusAddress::Slcan {
        path,
        baud: a.bus_baud,
        bitrate_code,
    })
}

/// The process's ends: the link to the daemon and the machine's bus.
struct OnboardEnds {
    link: Box<dyn Transport>,
    bus: Box<dyn CanBus>,
}

impl OnboardEnds {
    /// Everything waiting on the bus, the first within `wait`.
    fn drain_bus(
        &mut self,
        master: &mut CanopenDevices<'_>,
        wait: Duration,
        s: &mut OnboardSummary,
        clock: &MonotonicClock,
    ) {
        let mut wait = wait;
        for _ in 0..256 {
            match self.bus.recv(wait) {
                Ok(Some(f)) => {
                    s.bus_frames_received += 1;
                    master.on_frame(&f, clock.now_us());
                }
                Ok(None) => return,
                Err(_) => {
                    s.bus_errors += 1;
                    std::thread::sleep(Duration::from_millis(10));
                    return;
                }
            }
            wait = Duration::ZERO;
        }
    }

    fn flush_bus(&mut self, master: &mut CanopenDevices<'_>, s: &mut OnboardSummary) {
        for f in master.take_frames() {
            match self.bus.send(&f) {
                Ok(()) => s.bus_frames_sent += 1,
                Err(_) => s.bus_errors += 1,
            }
        }
    }
}

fn log_events(master: &mut CanopenDevices<'_>, s: &mut OnboardSummary) {
    for e in master.take_events() {
        match &e {
            BusEvent::Operational { boot_us } => {
                s.boot_ms = Some(*boot_us as f64 / 1000.0);
                tracing::info!("{e}");
            }
            _ => tracing::warn!("{e}"),
        }
        if s.events.len() == 100 {
            s.events.remove(0);
        }
        s.events.push(e.to_string());
    }
}

pub fn run(a: &OnboardArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    let d = robot.description();
    let stop = super::stop_flag(a.exit_on_stdin_close)?;
    let watchdog_ms = a.watchdog_ms.unwrap_or(d.controller.watchdog_s * 1e3);
    if !(watchdog_ms.is_finite() && (1.0..=60_000.0).contains(&watchdog_ms)) {
        anyhow::bail!("--watchdog-ms {watchdog_ms} is outside [1, 60000]");
    }
    if !(a.telemetry_hz.is_finite() && (1.0..=1000.0).contains(&a.telemetry_hz)) {
        anyhow::bail!("--telemetry-hz {} is outside [1, 1000]", a.telemetry_hz);
    }
    let plan = BusPlan::new(&d.bus).context("the machine description's bus")?;
    let mut enable = open_enable(a.enable_gpio.as_deref())?;
    let clock = MonotonicClock::new();
    let key = a.link.key()?;
    let key = key.as_ref().map(|k| (k, wire::auth::Direction::Downlink));
    let link_address = a.link.address().context("no transport given")?;
    let mut ends = OnboardEnds {
        link: transport::open(&link_address, clock, key)?,
        bus: transport::open_bus(&bus_address(a, d.bus.bitrate)?)?,
    };
    let params = plant::Params::nominal(&robot);
    let mut start = plant::State::default();
    if let Ok(home) = robot.actuators(&robot.home()) {
        start.swing_rad = home.swing_rad;
        for (axis, s) in start.axes.iter_mut().zip(home.strokes_m) {
            axis.stroke_m = s;
        }
    }
    let mut ctl = Controller::new(&robot, params, (watchdog_ms * 1000.0) as u64, &start);
    crate::rt::precise_timers();
    let t0 = clock.now_us();
    let mut master =
        CanopenDevices::start(&plan, Timeouts::default(), params.swing.max_speed_rad_s, t0)?;
    let mut s = OnboardSummary::default();
    let sync_us = u64::from(d.bus.sync_period_ms) * 1000;
    let telemetry_us = (1.0e6 / a.telemetry_hz) as u64;
    let end_us = a.duration.map(|d| t0 + (d.max(0.0) * 1.0e6) as u64);
    let (mut next_sync, mut next_telemetry) = (t0, t0);
    while !stop.load(std::sync::atomic::Ordering::SeqCst)
        && end_us.is_none_or(|e| clock.now_us() < e)
    {
        let due = next_sync.min(next_telemetry);
        let wait = Duration::from_micros(due.saturating_sub(clock.now_us()).clamp(100, 1000));
        ends.drain_bus(&mut master, wait, &mut s, &clock);
        match ends.link.recv(Duration::ZERO) {
            Ok(Some(m)) => ctl.on_message(m, clock.now_us()),
            Ok(None) => {}
            Err(_) => s.link_receive_errors += 1,
        }
        let now = clock.now_us();
        master.poll(now);
        if now >= next_sync {
            next_sync = (next_sync + sync_us).max(now + sync_us / 2);
            let mut devices = WithEnable::new(&mut master, &mut enable);
            ctl.run(&mut devices, now);
        }
        ends.flush_bus(&mut master, &mut s);
        if now >= next_telemetry {
            next_telemetry = (next_telemetry + telemetry_us).max(now + telemetry_us / 2);
            let sensed = master.sense(now);
            let tel = ctl.telemetry(now, &sensed);
            if ends.link.send(&Message::Telemetry(tel)).is_err() {
                s.link_send_errors += 1;
            }
            ends.flush_bus(&mut master, &mut s);
        }
        log_events(&mut master, &mut s);
    }
    s.controller = ctl.counts;
    s.link = ends.link.stats();
    Ok(serde_json::to_string(&s)?)
}
