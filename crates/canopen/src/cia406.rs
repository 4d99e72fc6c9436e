//! CiA 406 (encoders): the objects the master reads and sets on a linear encoder (a cylinder's
//! stroke) and a rotary one (the swing).

/// Object indices (sub-index 0 unless said).
pub mod object {
    /// Device type: 406 in its low 16 bits.
    pub const PROFILE: u16 = 406;
    /// Rotary: measuring units per revolution (UNSIGNED32).
    pub const COUNTS_PER_REV: u16 = 0x6001;
    /// Rotary: position value (UNSIGNED32, counts; read as two's complement about the preset).
    pub const ROTARY_POSITION: u16 = 0x6004;
    /// Linear: measuring step settings, sub-index 1 the position step in nm (UNSIGNED32).
    pub const MEASURING_STEP: u16 = 0x6005;
    /// Linear: position value, sub-index 1 (INTEGER32, measuring steps).
    pub const LINEAR_POSITION: u16 = 0x6020;
    /// Speed value, sub-index 1 (INTEGER16, the speed unit a count).
    pub const SPEED: u16 = 0x6030;
}
