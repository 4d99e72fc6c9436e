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
    /// The operator's reset: drives in a fault state are asked to leave it (CiA 408's fault
    /// reset) with the next setpoints. Devices without fault states have nothing to do.
    fn reset_faults(&mut self, _now_us: u64) {}
}

/// Why the enable output could not be set.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the enable output: {0}")]
pub struct EnableError(pub String);

/// The hardware enable output: the line that powers the valve drives' output stages (or the
/// pilot pressure's dump valve), so that an e-stop holds even if a drive ignores the bus.
pub trait EnableLine {
    /// Drives the line: `true` lets the valves move.
    fn set(&mut self, enabled: bool) -> Result<(), EnableError>;
}

/// A simulated enable output: where it stands, how often it changed, and a fault to inject.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SimEnableLine {
    pub enabled: bool,
    pub changes: u32,
    /// Set: every write fails, as an unplugged line would.
    pub broken: bool,
}

impl EnableLine for SimEnableLine {
    fn set(&mut self, enabled: bool) -> Result<(), EnableError> {
        if self.broken {
            return Err(EnableError("the line does not answer".into()));
        }
        if enabled != self.enabled {
            self.changes += 1;
        }
        self.enabled = enabled;
        Ok(())
    }
}

/// Devices with the enable output beside them: the line is up unless the drives are
/// DISABLED, and a line that cannot be set is a device fault that holds the machine.
#[derive(Debug)]
pub struct WithEnable<'a, D, L: ?Sized> {
    pub devices: &'a mut D,
    pub line: &'a mut L,
    /// The last write failed.
    pub line_failed: bool,
}

impl<'a, D: Devices, L: EnableLine + ?Sized> WithEnable<'a, D, L> {
    pub fn new(devices: &'a mut D, line: &'a mut L) -> Self {
        Self {
            devices,
            line,
            line_failed: false,
        }
    }
}

impl<D: Devices, L: EnableLine + ?Sized> Devices for WithEnable<'_, D, L> {
    fn sense(&mut self, now_us: u64) -> Sensed {
        let mut sensed = self.devices.sense(now_us);
        if self.line_failed {
            sensed.faults |= wire::protocol::fault_flags::NODE;
        }
        sensed
    }

    fn reset_faults(&mut self, now_us: u64) {
        self.devices.reset_faults(now_us);
    }

    fn drive(&mut self, mode: DriveMode, valves: &ValveCommand, now_us: u64) {
        // Dropped first on the way down, raised last on the way up.
        let enabled = mode != DriveMode::Disabled;
        if !enabled {
            self.line_failed = self.line.set(false).is_err();
        }
        self.devices.drive(mode, valves, now_us);
        if enabled {
            self.line_failed = self.line.set(true).is_err();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Recorded(Vec<DriveMode>);

    impl Devices for Recorded {
        fn sense(&mut self, _now_us: u64) -> Sensed {
            Sensed::default()
        }
        fn drive(&mut self, mode: DriveMode, _valves: &ValveCommand, _now_us: u64) {
            self.0.push(mode);
        }
    }

    #[test]
    fn the_enable_line_drops_only_when_disabled_and_a_dead_line_is_a_fault() {
        let (mut devices, mut line) = (Recorded::default(), SimEnableLine::default());
        let mut both = WithEnable::new(&mut devices, &mut line);
        let v = ValveCommand::default();
        both.drive(DriveMode::Hold, &v, 0);
        assert!(both.line.enabled);
        both.drive(DriveMode::Active, &v, 1);
        both.drive(DriveMode::Disabled, &v, 2);
        assert!(!both.line.enabled);
        assert_eq!(both.sense(3).faults, 0);
        both.line.broken = true;
        both.drive(DriveMode::Hold, &v, 4);
        assert_ne!(both.sense(5).faults & wire::protocol::fault_flags::NODE, 0);
        assert_eq!(line.changes, 2);
        assert_eq!(devices.0.len(), 4);
    }
}
