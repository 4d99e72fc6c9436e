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

/// Starts one sweep run as a `vcrd run` child, its configuration, summary and log beside its
/// recording.
fn start_run(exe: &Path, r: &experiment::sweep::SweepRun) -> anyhow::Result<std::process::Child> {
    use anyhow::Context as _;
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
    std::process::Command::new(exe)
        .arg("run")
        .arg("--config")
        .arg(&config_path)
        .args(["--no-window", "--duration"])
        .arg(experiment::sweep::RUN_LIMIT_S.to_string())
        .stdout(out)
        .stderr(log)
        .spawn()
        .context("starting a sweep run")
}

/// Runs every sweep run, `jobs` at once, the longest (the largest delays) first.
fn run_pool(runs: &[experiment::sweep::SweepRun], jobs: usize) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let exe = std::env::current_exe().context("finding this program")?;
    let mut queue: Vec<&experiment::sweep::SweepRun> = runs.iter().collect();
    // Popped from the back: the longest runs start first.
    queue.sort_by(|a, b| {
        (a.one_way_delay_ms, !a.predictor)
            .partial_cmp(&(b.one_way_delay_ms, !b.predictor))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut running: Vec<(&experiment::sweep::SweepRun, std::process::Child)> = Vec::new();
    while !queue.is_empty() || !running.is_empty() {
        while running.len() < jobs
            && let Some(r) = queue.pop()
        {
            running.push((r, start_run(&exe, r)?));
        }
        let mut k = 0;
        while k < running.len() {
            if let Some(status) = running[k].1.try_wait()? {
                let (r, _) = running.swap_remove(k);
                if !status.success() {
                    anyhow::bail!(
                        "the sweep run for {} failed ({status}): see {}",
                        r.recording.display(),
                        r.recording.with_extension("log").display()
                    );
                }
            } else {
                k += 1;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    Ok(())
}

/// The sweep: each run a `vcrd run` child process (`jobs` at once), its summary and log beside
/// its recording; then the report.
fn sweep(a: &ExperimentArgs) -> anyhow::Result<String> {
    let options = a.sweep_options();
    let runs = experiment::sweep::plan(&options)?;
    if !a.reuse {
        run_pool(&runs, a.jobs.clamp(1, 64))?;
    }
    Ok(experiment::sweep::report(&options, &runs)?)
}

pub fn run(a: &ExperimentArgs) -> anyhow::Result<String> {
    if a.sweep {
        return sweep(a);
    }
    let run_one = |r: &experiment::RunRequest<'_>| -> anyhow::Result<()> {
        let mut config = config_for(r.scenario, r.scenario_path, r.recording, r.predictor);
        config.sim.bus |= a.bus;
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
