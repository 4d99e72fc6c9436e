//! The fleet on Eclipse Zenoh: a machine's end of the link (`machine_end`: every station's
//! sealed frames taken on the machine's key expression, the lease decided there, telemetry
//! sealed to the holder; its liveliness token and its announcement's queryable), a station's
//! end (`station_end`), the Zenoh session for vcr's settings (`settings`), and
//! the fleet surveyed from tokens and announcements (`survey`), and the cameras' streams
//! carried between a local socket and the fleet (`camera_relay`), and the site's depth sealed
//! to the holder (`depth_relay`).
//!
//! Frames stay sealed end to end with the link's keys exactly as on UDP, so that a router or
//! another member of the fleet can neither forge nor replay one; the routers only carry them.

mod arrivals;
pub mod camera_relay;
pub mod connecting;
pub mod depth_relay;
pub mod machine_end;
pub mod settings;
pub mod station_end;
pub mod survey;

pub use camera_relay::CameraRelay;
pub use connecting::Connecting;
pub use depth_relay::DepthRelay;
pub use fleet::settings::{
    CameraSdpFile, SettingsError, StationKeyFile, ZenohMode, ZenohSettings, ZenohTls,
};
pub use machine_end::{MachineEnd, MachineEndStats};
pub use settings::{OpenSession, SessionError};
pub use station_end::StationEnd;
pub use survey::survey;
/// The Zenoh session every end is built on, for callers that watch the fleet themselves.
pub use zenoh::Session;

/// The microseconds since `start`, the lease's clock.
fn micros_since(start: std::time::Instant) -> u64 {
    start.elapsed().as_micros() as u64
}
