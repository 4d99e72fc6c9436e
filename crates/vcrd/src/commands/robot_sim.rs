//! `vcrd robot-sim`: the simulated robot as its own process, until its duration ends, SIGINT,
//! or (with `--exit-on-stdin-close`) its standard input closes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;

use crate::args::RobotSimArgs;

pub fn run(a: &RobotSimArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    let options = a.options()?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handlers")?;
    }
    if a.exit_on_stdin_close {
        let closed = stop.clone();
        std::thread::Builder::new()
            .name("sim-stdin".into())
            .spawn(move || {
                let _ = std::io::copy(&mut std::io::stdin().lock(), &mut std::io::sink());
                closed.store(true, Ordering::SeqCst);
            })
            .context("starting the stdin watcher")?;
    }
    crate::rt::precise_timers();
    Ok(robot_sim::process::run(robot, &options, &stop)?)
}
