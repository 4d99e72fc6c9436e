//! `vcrd run`: the operator station. Its flags are laid over the configuration file, the
//! result checked with every file it names, and the station's runtime run with it until it
//! is asked to stop; the summary is printed as JSON.

use config::{DEFAULT_CONFIG, InputKind, TransportKind};
use station::RunOptions;

use crate::args::RunArgs;

pub fn run(a: &RunArgs) -> anyhow::Result<String> {
    if a.print_default_config {
        return Ok(DEFAULT_CONFIG.trim_end().to_owned());
    }
    let (mut config, _) = config::read(a.config.as_deref())?;
    if a.sim {
        config.link.transport = TransportKind::Sim;
    }
    if let Some(r) = a.rate_hz {
        config.control.rate_hz = r;
    }
    if let Some(k) = a.input {
        config.input.kind = k;
    }
    if let Some(p) = &a.record {
        config.record.enabled = true;
        config.record.path = p.display().to_string();
    }
    if a.no_record {
        config.record.enabled = false;
    }
    if a.no_live {
        config.live.enabled = false;
    }
    if a.ros2 {
        config.ros2.enabled = true;
    }
    // Checked once the flags are in: `--ros2` may be what enables it.
    if config.input.kind == InputKind::Ros2 && !config.ros2.enabled {
        anyhow::bail!(
            "configuration: input.kind = \"ros2\" needs [ros2] enabled = true (or --ros2)"
        );
    }
    if let Some(p) = a.live_port {
        config.live.port = p;
    }
    if a.no_window {
        config.window.enabled = false;
    }
    if a.no_video {
        config.video.enabled = false;
    }
    if let Some(p) = a.rt_priority {
        config.control.rt_priority = p;
    }
    if config.input.kind == InputKind::Keyboard && !config.window.enabled {
        anyhow::bail!(
            "configuration: input.kind = \"keyboard\" needs the window ([window] enabled = true, no --no-window)"
        );
    }
    if a.screenshot.is_some() && !config.window.enabled {
        anyhow::bail!("--screenshot needs the window ([window] enabled = true)");
    }
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    config::check_files(&config)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration {d} must be a positive number of seconds");
    }
    let options = RunOptions {
        duration_s: a.duration,
        lock_memory: a.lock_memory,
        screenshot: a.screenshot.clone(),
    };
    let summary = station::run(config, options)?;
    Ok(serde_json::to_string_pretty(&summary)?)
}
