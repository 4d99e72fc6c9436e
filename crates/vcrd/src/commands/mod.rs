//! The subcommands that run a crate's job: each turns its arguments into the crate's options
//! and calls it.

pub mod check_config;
pub mod depth_site;
pub mod eval;
pub mod fleet_list;
pub mod on_machine;
pub mod paper_experiment;
pub mod replay;
pub mod run;
pub mod simulated_robot;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;

/// The flag SIGINT and SIGTERM set, and (with `on_stdin_close`) the end of standard input, so
/// that a process started by another ends with it however that one ends.
pub fn stop_flag(on_stdin_close: bool) -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handlers")?;
    }
    if on_stdin_close {
        let closed = stop.clone();
        std::thread::Builder::new()
            .name("stdin-watch".into())
            .spawn(move || {
                let _ = std::io::copy(&mut std::io::stdin().lock(), &mut std::io::sink());
                closed.store(true, Ordering::SeqCst);
            })
            .context("starting the stdin watcher")?;
    }
    Ok(stop)
}
