//! The machine's devices as the controller sees them: it reads their sensors and sets their
//! drives' state and valve commands. The simulated machine and the CANopen one implement it.

use plant::{State, ValveCommand};

/// The state the controller asks of the valve drives (CiA 408's: a drive in DISABLED has its
/// valve in the fail-safe position and its power off, in HOLD it holds its hold setpoint, in
/// ACTIVE it follows the bus).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum DriveMode {
    /// E-stop: valves to their fail-safe position, the enable output dropped.
    #[default]
    Disabled,
    /// No valid command (the watchdog) or not enabled: spools at zero, the machine holds.
    Hold,
    /// Spools follow the servo.
    Active,
}

impl DriveMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Disabled => "DISABLED",
            Self::Hold => "HOLD",
            Self::Active => "ACTIVE",
        }
    }
}

/// What the sensors read at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sensed {
    /// Strokes, speeds, spools, pressures and the swing, as measured.
    pub state: State,
    /// Faults the devices report, as the wire's `fault_flags`.
    pub faults: u16,
}

/// The devices of a machine.
pub trait Devices {
    /// What the sensors read now.
    fn sense(&mut self, now_us: u64) -> Sensed;
    /// Sets the drives to `mode` with `valves` (zero unless `mode` is ACTIVE).
    fn drive(&mut self, mode: DriveMode, valves: &ValveCommand, now_us: u64);
}
