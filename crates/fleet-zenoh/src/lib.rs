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

/// A relay's named thread, told to stop and joined when dropped: it reads the flag between
/// datagrams (its socket's timeout is the poll).
#[derive(Debug)]
struct RelayThread {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl RelayThread {
    fn spawn(
        name: String,
        run: impl FnOnce(&std::sync::atomic::AtomicBool) + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name(name)
            .spawn(move || run(&flag))?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for RelayThread {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The microseconds since `start`, the lease's clock.
fn micros_since(start: std::time::Instant) -> u64 {
    start.elapsed().as_micros() as u64
}
