//! `vcrd onboard`: the onboard controller on the machine's own computer (`onboard::process`)
//! with its real ends — the link to the daemon, the machine's CANopen bus (slcan or
//! SocketCAN) and the GPIO enable output — until its duration ends or SIGINT/SIGTERM. Bus
//! events go to the log as they happen.

use anyhow::Context as _;
use onboard::canopen_devices::BusEvent;
use onboard::process::{OnboardEnds, OnboardOptions};
use onboard::{EnableError, EnableLine, SimEnableLine};
use transport::BusAddress;
use wire::MonotonicClock;

use crate::args::OnboardArgs;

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

fn log(e: &BusEvent) {
    match e {
        BusEvent::Operational { .. } => tracing::info!("{e}"),
        _ => tracing::warn!("{e}"),
    }
}

pub fn run(a: &OnboardArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    let d = robot.description();
    let stop = super::stop_flag(a.end.exit_on_stdin_close)?;
    let watchdog_ms = a.watchdog_ms.unwrap_or(d.controller.watchdog_s * 1e3);
    if !(watchdog_ms.is_finite() && (1.0..=60_000.0).contains(&watchdog_ms)) {
        anyhow::bail!("--watchdog-ms {watchdog_ms} is outside [1, 60000]");
    }
    let mut enable = open_enable(a.enable_gpio.as_deref())?;
    let clock = MonotonicClock::new();
    let key = a.link.key()?;
    let key = key.as_ref().map(|k| (k, wire::auth::Direction::Downlink));
    let link_address = a
        .link
        .address(&robot, watchdog_ms)?
        .context("no transport given")?;
    let mut link = transport::open(&link_address, clock, key)?;
    let mut bus = transport::open_bus(&bus_address(a, d.bus.bitrate)?)?;
    let options = OnboardOptions::new(a.telemetry_hz, watchdog_ms, a.end.duration);
    let ends = OnboardEnds {
        link: link.as_mut(),
        bus: bus.as_mut(),
        enable: &mut enable,
    };
    station::rt::precise_timers();
    let summary = onboard::process::run(&robot, &options, ends, &clock, &stop, log)?;
    Ok(serde_json::to_string(&summary)?)
}
