//! CiA 410 (inclinometers): the objects the master uses of a one- or two-axis slope sensor.

/// Device type: 410 in its low 16 bits.
pub const PROFILE: u16 = 410;
/// The slopes' unit, UNSIGNED16 in 0.001° (10: 0.01°).
pub const RESOLUTION: u16 = 0x6000;
/// The longitudinal slope, INTEGER16 in the resolution's unit.
pub const SLOPE_LONG16: u16 = 0x6010;
/// The lateral slope, INTEGER16.
pub const SLOPE_LATERAL16: u16 = 0x6020;
