//! `vcrd experiment`: the paper's experiment, each run a daemon in this process against the
//! simulated robot.

use std::path::Path;

use control::scenario::Scenario;

use crate::args::ExperimentArgs;
use config::{Config, InputKind, TransportKind};

/// The daemon's configuration for one run of a scenario: the simulated robot behind the
/// scenario's link, its operator, the recording; headless.
pub fn config_for(s: &Scenario, scenario_path: &Path, recording: &Path, predictor: bool) -> Config {
    let mut c = Config::default();
    c.link.transport = TransportKind::Sim;
    c.sim = s.link.clone();
    c.predictor.nominal_one_way_delay_ms = s.link.delay_ms;
    c.predictor.enabled = predictor;
    c.input.kind = InputKind::Scenario;
    c.input.scenario = scenario_path.display().to_string();
    c.scene.bricks = vec![s.brick()];
    c.record.enabled = true;
    c.record.path = recording.display().to_string();
    c.live.enabled = false;
    // The experiment's runs are headless, whatever the display; its operator watches the
    // model's display, not the site's video, which would only load the CPU. Its site is as
    // configured (the offset site is the lockstep's), so it needs no depth sensor.
    c.window.enabled = false;
    c.video.enabled = false;
    c.depth.enabled = false;
    c.site = collision::site::SiteDifference::default();
    c
}

/// The sweep: every run in lockstep on a virtual clock, on every core; then the report.
fn sweep(a: &ExperimentArgs) -> anyhow::Result<String> {
    let robot = kinematics::Robot::builtin()?;
    Ok(experiment::sweep::run(&robot, &a.sweep_options())?)
}

/// The built-in machine with inclinometers instead of the boom's, arm's and wrist's encoders,
/// as a description file in `out` for the runs to load.
fn inclinometer_machine(out: &Path) -> anyhow::Result<String> {
    let mut d = kinematics::Robot::builtin()?.description().clone();
    d.bus.joint_sensors = kinematics::JointSensors::Inclinometers;
    std::fs::create_dir_all(out)?;
    let path = out.join("robot_inclinometers.toml");
    std::fs::write(&path, toml::to_string(&d)?)?;
    Ok(path.display().to_string())
}

pub fn run(a: &ExperimentArgs) -> anyhow::Result<String> {
    if a.sweep {
        return sweep(a);
    }
    let robot = a
        .inclinometers
        .then(|| inclinometer_machine(&a.out))
        .transpose()?;
    let run_one = |r: &experiment::RunRequest<'_>| -> anyhow::Result<()> {
        let mut config = config_for(r.scenario, r.scenario_path, r.recording, r.predictor);
        config.sim.bus |= a.bus;
        if let Some(path) = &robot {
            config.robot.clone_from(path);
        }
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("the scenario's configuration: {e}"))?;
        // Ends when the scripted operator is done; the limit only stops a stuck run.
        station::run(
            config,
            station::RunOptions {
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
