//! `vcrd experiment`: the paper's experiment, each run a daemon in this process against the
//! simulated robot.

use std::path::Path;

use control::scenario::Scenario;

use crate::args::ExperimentArgs;
use crate::config::{Config, InputKind, TransportKind};

fn config_for(s: &Scenario, scenario_path: &Path, recording: &Path, predictor: bool) -> Config {
    let mut c = Config::default();
    c.link.transport = TransportKind::Sim;
    c.sim = s.link;
    c.predictor.nominal_one_way_delay_ms = s.link.delay_ms;
    c.predictor.enabled = predictor;
    c.input.kind = InputKind::Scenario;
    c.input.scenario = scenario_path.display().to_string();
    c.scene.bricks = vec![s.brick()];
    c.record.enabled = true;
    c.record.path = recording.display().to_string();
    c.live.enabled = false;
    // The experiment's runs are headless, whatever the display.
    c.window.enabled = false;
    c
}

/// The sweep: each run a `vcrd run` child process (`jobs` at once), its summary and log beside
/// its recording; then the report.
fn sweep(a: &ExperimentArgs) -> anyhow::Result<String> {
    use anyhow::Context as _;
    let options = a.sweep_options();
    let runs = experiment::sweep::plan(&options)?;
    if !a.reuse {
        let exe = std::env::current_exe().context("finding this program")?;
        let jobs = a.jobs.clamp(1, 64);
        for batch in runs.chunks(jobs) {
            let mut children = Vec::new();
            for r in batch {
                let scenario = Scenario::load(&r.scenario)?;
                let config = config_for(&scenario, &r.scenario, &r.recording, r.predictor);
                config
                    .validate()
                    .map_err(|e| anyhow::anyhow!("a sweep run's configuration: {e}"))?;
                let config_path = r.recording.with_extension("config.toml");
                std::fs::write(&config_path, toml::to_string(&config)?)
                    .with_context(|| format!("writing {}", config_path.display()))?;
                let _ = std::fs::remove_file(&r.recording);
                let log = std::fs::File::create(r.recording.with_extension("log"))?;
                let out = std::fs::File::create(r.recording.with_extension("json"))?;
                eprintln!(
                    "sweep: {} ms, predictor {}, seed {}",
                    r.one_way_delay_ms,
                    if r.predictor { "on" } else { "off" },
                    r.seed
                );
                let child = std::process::Command::new(&exe)
                    .arg("run")
                    .arg("--config")
                    .arg(&config_path)
                    .args(["--no-window", "--duration", "300"])
                    .stdout(out)
                    .stderr(log)
                    .spawn()
                    .context("starting a sweep run")?;
                children.push((r, child));
            }
            for (r, mut child) in children {
                let status = child.wait()?;
                if !status.success() {
                    anyhow::bail!(
                        "the sweep run for {} failed ({status}): see {}",
                        r.recording.display(),
                        r.recording.with_extension("log").display()
                    );
                }
            }
        }
    }
    Ok(experiment::sweep::report(&options, &runs)?)
}

pub fn run(a: &ExperimentArgs) -> anyhow::Result<String> {
    if a.sweep {
        return sweep(a);
    }
    let run_one = |r: &experiment::RunRequest<'_>| -> anyhow::Result<()> {
        let config = config_for(r.scenario, r.scenario_path, r.recording, r.predictor);
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("the scenario's configuration: {e}"))?;
        // Ends when the scripted operator is done; the limit only stops a stuck run.
        crate::daemon::run_config(
            config,
            crate::daemon::RunOptions {
                duration_s: Some(300.0),
                ..Default::default()
            },
        )?;
        Ok(())
    };
    Ok(experiment::run(&a.options(), &mut |r| {
        run_one(r).map_err(|e| format!("{e:#}"))
    })?)
}
