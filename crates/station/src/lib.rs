//! The operator station's runtime: what `vcrd run` starts, and what a test can start in
//! process. Named threads behind bounded queues — `vcr-control` (fixed rate, never blocks,
//! never allocates, never waits on IO), `vcr-link` (the transport), `vcr-input` (operator
//! input), the site's video and world receivers — while the calling thread prints a status
//! line every second and handles SIGINT/SIGTERM: the machine is brought to a stop, then
//! everything is flushed and closed. With `link.transport = "sim"` the station starts the
//! simulated robot and its site itself, over a conditioned link.
//!
//! `start` wires the threads, `watch` is the calling thread while they run, `stop` brings
//! them down into the `summary`; each thread lives in a file of its own.

mod control_loop;
mod error;
#[cfg(feature = "gamepad")]
mod gilrs_pad;
mod input;
mod link;
mod outputs;
pub mod rt;
pub mod rumble;
pub mod service;
mod sim;
mod start;
mod status;
mod stop;
mod summary;
mod watch;

use std::sync::atomic::AtomicBool;

use config::Config;
use wire::Clock as _;

pub use error::StationError;
pub use summary::{PredictorSummary, RunSummary};

/// The station's result: what was wrong, with what it was doing.
pub type Result<T> = std::result::Result<T, StationError>;

/// Set by SIGINT or SIGTERM, or by [`request_stop`].
pub(crate) static STOP: AtomicBool = AtomicBool::new(false);

/// What a run takes besides its configuration.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Stop by itself after this long.
    pub duration_s: Option<f64>,
    pub lock_memory: bool,
    /// Write the window's last presented frame here at the end.
    pub screenshot: Option<std::path::PathBuf>,
}

/// Runs the daemon: starts it, watches it from the main thread until it is asked to stop,
/// then brings the machine to a stop and closes everything.
pub fn run(config: Config, options: RunOptions) -> Result<RunSummary> {
    let duration_s = options.duration_s;
    let mut running = start::start(config, options)?;
    let cpu_start = (running.clock.now_us(), rt::thread_cpu_s());
    let watched = running.watch(duration_s);
    let cpu_percent = rt::cpu_percent(
        &cpu_start.1,
        &rt::thread_cpu_s(),
        (running.clock.now_us() - cpu_start.0) as f64 * 1e-6,
    );
    running.stop(watched, cpu_percent)
}

/// One line on stderr, for the operator at the console.
pub(crate) fn warn(line: &str) {
    log_line(line);
}

/// Logs a line the daemon prints as it always has: one that starts `warning: ` or `error: `
/// at that level (without the prefix, which stderr's format writes back), others as info.
pub(crate) fn log_line(text: &str) {
    if let Some(rest) = text.strip_prefix("warning: ") {
        tracing::warn!("{rest}");
    } else if let Some(rest) = text.strip_prefix("error: ") {
        tracing::error!("{rest}");
    } else {
        tracing::info!("{text}");
    }
}
