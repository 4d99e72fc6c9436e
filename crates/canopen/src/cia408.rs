//! CiA 408 (fluid power: proportional valves): the objects the master uses, the device state
//! machine's states as the status word shows them (bits 0–3: Disabled, Hold, Active, Ready),
//! the control word that asks for each (bits 0–3: Disabled, Hold, Active, Reset fault), and the
//! device side of that machine, for a simulated valve drive. Not CiA 402: its states differ.

/// Object indices (sub-index 0 unless said).
pub mod object {
    /// Device type: 408 in its low 16 bits.
    pub const PROFILE: u16 = 408;
    pub const CONTROL_WORD: u16 = 0x6040;
    pub const STATUS_WORD: u16 = 0x6041;
    /// 1: the setpoint comes from the bus.
    pub const DEVICE_MODE: u16 = 0x6042;
    /// 1: spool position open loop; 2: spool position closed loop.
    pub const CONTROL_MODE: u16 = 0x6043;
    /// Spool position setpoint, sub-index 1 (INTEGER16, ±16384 = ±100 %).
    pub const SPOOL_SETPOINT: u16 = 0x6300;
    /// Spool position actual value, sub-index 1.
    pub const SPOOL_ACTUAL: u16 = 0x6301;
    /// The spool setpoint held in HOLD and FAULT_HOLD, sub-index 1.
    pub const SPOOL_HOLD_SETPOINT: u16 = 0x6314;
    /// Transducer interface 1's actual value, sub-index 1: the cylinder's port A (cap end)
    /// pressure, INTEGER16 (the Moog ACV's mapping of its pressure inputs; check the drive's).
    pub const PRESSURE_A_ACTUAL: u16 = 0x6210;
    /// Transducer interface 2's actual value, sub-index 1: port B (rod end).
    pub const PRESSURE_B_ACTUAL: u16 = 0x6211;
}

/// The setpoint from the bus.
pub const DEVICE_MODE_BUS: i8 = 1;
/// Spool position, closed loop.
pub const CONTROL_MODE_SPOOL_CLOSED_LOOP: i8 = 2;
/// Full spool travel in setpoint units (100 %).
pub const SPOOL_FULL_SCALE: i16 = 16384;

/// Status and control word bits 0–3.
pub mod bit {
    pub const DISABLED: u16 = 1 << 0;
    pub const HOLD: u16 = 1 << 1;
    pub const ACTIVE: u16 = 1 << 2;
    /// Status: ready (no fault). Control: reset fault (on its rising edge).
    pub const READY_OR_RESET: u16 = 1 << 3;
}

/// The device state machine's states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveState {
    NotReady,
    Init,
    /// Valve in its fail-safe position; parameters may be set.
    Disabled,
    /// The control loop holds the hold setpoint; bus setpoints are not effective.
    Hold,
    /// Bus setpoints are effective.
    Active,
    FaultDisabled,
    FaultHold,
    FaultReaction,
}

impl DriveState {
    /// The state a status word shows (bits 0–3, R M H D).
    pub fn from_status(status: u16) -> Self {
        match status & 0x0f {
            0b1000 => Self::Init,
            0b1001 => Self::Disabled,
            0b1011 => Self::Hold,
            0b1111 => Self::Active,
            0b0001 => Self::FaultDisabled,
            0b0011 => Self::FaultHold,
            0b0111 => Self::FaultReaction,
            _ => Self::NotReady,
        }
    }

    /// Its status word's bits 0–3.
    pub fn status(self) -> u16 {
        match self {
            Self::NotReady => 0b0000,
            Self::Init => 0b1000,
            Self::Disabled => 0b1001,
            Self::Hold => 0b1011,
            Self::Active => 0b1111,
            Self::FaultDisabled => 0b0001,
            Self::FaultHold => 0b0011,
            Self::FaultReaction => 0b0111,
        }
    }

    pub fn is_fault(self) -> bool {
        matches!(
            self,
            Self::FaultDisabled | Self::FaultHold | Self::FaultReaction
        )
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::NotReady => "NOT_READY",
            Self::Init => "INIT",
            Self::Disabled => "DISABLED",
            Self::Hold => "HOLD",
            Self::Active => "ACTIVE",
            Self::FaultDisabled => "FAULT_DISABLED",
            Self::FaultHold => "FAULT_HOLD",
            Self::FaultReaction => "FAULT_REACTION",
        }
    }
}

/// What the master asks of a drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveDemand {
    Disabled,
    Hold,
    Active,
}

/// The control word for `demand`; `reset` sets the reset-fault bit (a drive resets on its
/// rising edge, so the master sends it for one exchange, then clears it).
pub fn control_word(demand: DriveDemand, reset: bool) -> u16 {
    let mhd = match demand {
        DriveDemand::Disabled => bit::DISABLED,
        DriveDemand::Hold => bit::DISABLED | bit::HOLD,
        DriveDemand::Active => bit::DISABLED | bit::HOLD | bit::ACTIVE,
    };
    mhd | if reset { bit::READY_OR_RESET } else { 0 }
}

/// The device side of the state machine: a simulated valve drive's, stepped by the control
/// words it receives and the faults it detects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DriveStateMachine {
    state: DriveState,
    last_control: u16,
}

impl Default for DriveStateMachine {
    /// After power-on and initialisation: DISABLED.
    fn default() -> Self {
        Self {
            state: DriveState::Disabled,
            last_control: 0,
        }
    }
}

impl DriveStateMachine {
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The status word's bits 0–3.
    pub fn status(&self) -> u16 {
        self.state.status()
    }

    /// A fault detected: the drive holds (or, for a fault that forbids holding, disables).
    pub fn fault(&mut self, can_hold: bool) {
        self.state = if can_hold {
            DriveState::FaultHold
        } else {
            DriveState::FaultDisabled
        };
    }

    /// A control word received. Out of a fault only the reset bit's rising edge leads, and
    /// only to the state the word's other bits ask for, never higher than HOLD first.
    pub fn on_control(&mut self, word: u16) {
        let rising_reset =
            word & bit::READY_OR_RESET != 0 && self.last_control & bit::READY_OR_RESET == 0;
        self.last_control = word;
        let asked = if word & bit::DISABLED == 0 {
            None
        } else if word & bit::HOLD == 0 {
            Some(DriveState::Disabled)
        } else if word & bit::ACTIVE == 0 {
            Some(DriveState::Hold)
        } else {
            Some(DriveState::Active)
        };
        if self.state.is_fault() {
            if rising_reset {
                self.state = match asked {
                    Some(DriveState::Active | DriveState::Hold) => DriveState::Hold,
                    _ => DriveState::Disabled,
                };
            } else if asked == Some(DriveState::Disabled) || asked.is_none() {
                self.state = DriveState::FaultDisabled;
            }
            return;
        }
        self.state = asked.unwrap_or(DriveState::Init);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_master_words_drive_the_machine_through_its_states_and_out_of_a_fault() {
        let mut d = DriveStateMachine::default();
        assert_eq!(d.state(), DriveState::Disabled);
        for (demand, state) in [
            (DriveDemand::Hold, DriveState::Hold),
            (DriveDemand::Active, DriveState::Active),
            (DriveDemand::Hold, DriveState::Hold),
            (DriveDemand::Disabled, DriveState::Disabled),
            (DriveDemand::Active, DriveState::Active),
        ] {
            d.on_control(control_word(demand, false));
            assert_eq!(d.state(), state);
            assert_eq!(DriveState::from_status(d.status()), state);
        }
        d.fault(true);
        assert_eq!(d.state(), DriveState::FaultHold);
        // Asking for ACTIVE does not leave the fault; the reset's rising edge does, to HOLD.
        d.on_control(control_word(DriveDemand::Active, false));
        assert_eq!(d.state(), DriveState::FaultHold);
        d.on_control(control_word(DriveDemand::Active, true));
        assert_eq!(d.state(), DriveState::Hold);
        // A reset bit held high is no second edge.
        d.fault(false);
        d.on_control(control_word(DriveDemand::Active, true));
        assert_eq!(d.state(), DriveState::FaultDisabled);
        d.on_control(control_word(DriveDemand::Active, false));
        d.on_control(control_word(DriveDemand::Active, true));
        assert_eq!(d.state(), DriveState::Hold);
        d.on_control(control_word(DriveDemand::Active, false));
        assert_eq!(d.state(), DriveState::Active);
        assert_eq!(DriveState::from_status(0b0011).name(), "FAULT_HOLD");
        assert!(DriveState::from_status(0b0111).is_fault());
        assert_eq!(DriveState::from_status(0b0101), DriveState::NotReady);
    }
}
