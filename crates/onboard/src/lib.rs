//! The machine's onboard controller, one implementation for the simulator and for a real
//! machine: the robot's side of the vcr protocol (`controller`: command checks, the watchdog,
//! the latched e-stop, telemetry) and the servo that turns commanded strokes into valve
//! commands, over a machine's [`Devices`] — simulated in process, or drives and sensors on a
//! CANopen bus. Nothing here does IO: a process hands it messages, the clock and its devices.

pub mod bus_plan;
pub mod canopen_devices;
pub mod controller;
pub mod devices;
pub mod inclinometers;
pub mod period;
pub mod process;

pub use controller::{Controller, ControllerCounts, DriveOutputs};
pub use devices::{Devices, DriveMode, EnableError, EnableLine, Sensed, SimEnableLine, WithEnable};
