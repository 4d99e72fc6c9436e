//! The paper's section IV end to end (`vcrd experiment`). Runs a scenario through the whole
//! system — the scripted operator, the daemon with its predictor and safety, the conditioned
//! link, the simulated machine behind it, collision and grasp — once with the
//! predictor and once without, then reads both recordings back and writes `report.md`, its
//! figures and `summary.json`.

mod analysis;
pub mod eval;
mod figures;
pub mod lockstep;
mod report;
pub mod sweep;
mod sweep_analysis;
mod sweep_report;

use std::path::{Path, PathBuf};

use control::scenario::{INSTANTS, Scenario};
use kinematics::Robot;

pub use analysis::{ExperimentSummary, InstantResult, RunResult, Series, analyse};
use figures::{label_halves, plot_disagreement, plot_trajectories, register_font, render_instant};

/// Why the experiment could not run or report.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{0}")]
    Invalid(String),
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Scenario(#[from] control::scenario::ScenarioError),
    #[error(transparent)]
    Robot(#[from] kinematics::DescriptionError),
    #[error(transparent)]
    Replay(#[from] record::replay::ReplayError),
    #[error(transparent)]
    Assets(#[from] assets::AssetError),
    #[error(transparent)]
    Render(#[from] render::RenderError),
    #[error(transparent)]
    Png(#[from] render::PngError),
    #[error("drawing a plot: {0}")]
    Plot(String),
    #[error("the summary: {0}")]
    Json(#[from] serde_json::Error),
    /// The daemon's run failed, as the runner reported it.
    #[error("the run: {0}")]
    Run(String),
}

/// Writes a report file, naming it on failure.
fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), ExperimentError> {
    std::fs::write(path, bytes).map_err(|source| ExperimentError::Io {
        what: "writing",
        path: path.display().to_string(),
        source,
    })
}

/// Where a scenario is read and its report written, and what is run.
#[derive(Clone, Debug)]
pub struct ExperimentOptions {
    pub scenario: PathBuf,
    /// Where the report, figures, recordings and summary go.
    pub out: PathBuf,
    /// Also run with the predictor off.
    pub baseline: bool,
    /// Make the figures (renders and plots), not only the numbers.
    pub figures: bool,
    /// Re-make the report from the recordings already in `out`, without running.
    pub reuse: bool,
}

/// One run the experiment asks of the daemon: the scenario's operator, link and brick, the
/// predictor on or off, recorded to `recording`. The runner returns once the run has ended.
#[derive(Clone, Copy, Debug)]
pub struct RunRequest<'a> {
    pub scenario: &'a Scenario,
    pub scenario_path: &'a Path,
    pub recording: &'a Path,
    pub predictor: bool,
}

/// Runs the scenario (through `run_daemon`, once per predictor setting) and writes the report;
/// returns the summary as JSON.
pub fn run(
    a: &ExperimentOptions,
    run_daemon: &mut dyn FnMut(&RunRequest<'_>) -> Result<(), String>,
) -> Result<String, ExperimentError> {
    let scenario = Scenario::load(&a.scenario)?;
    let robot = Robot::builtin()?;
    scenario.steps(&robot)?;
    std::fs::create_dir_all(&a.out).map_err(|source| ExperimentError::Io {
        what: "creating",
        path: a.out.display().to_string(),
        source,
    })?;
    let mut results = Vec::new();
    for predictor in std::iter::once(true).chain(a.baseline.then_some(false)) {
        let file = record_run(a, &scenario, predictor, run_daemon)?;
        results.push(analyse(&scenario, &file, predictor)?);
    }
    let mut results = results.into_iter();
    let (on, on_series) = results
        .next()
        .ok_or_else(|| ExperimentError::Invalid("no run".into()))?;
    let off = results.next();
    if a.figures {
        write_figures(
            &a.out,
            &robot,
            &on,
            &on_series,
            off.as_ref().map(|(_, s)| s),
        )?;
    }
    let mut summary = judge(&scenario, on, off.map(|(r, _)| r));
    say("experiment: the task on sites whose brick lies off the configuration (lockstep)".into());
    summary.offset_site = lockstep::offset_sites(&robot, &scenario)?;
    let json = serde_json::to_string_pretty(&summary)?;
    write(&a.out.join("summary.json"), &json)?;
    write(
        &a.out.join("report.md"),
        report::report(&scenario, &a.scenario, &summary, a.figures),
    )?;
    say(format!(
        "experiment: {} — report in {}",
        if summary.passed { "passed" } else { "FAILED" },
        a.out.join("report.md").display()
    ));
    Ok(json)
}

/// One line on stderr, for whoever runs the experiment.
fn say(m: String) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr().lock(), "{m}");
}

/// The recording of one run, made by `run_daemon` unless the options reuse the one in `out`.
fn record_run(
    a: &ExperimentOptions,
    scenario: &Scenario,
    predictor: bool,
    run_daemon: &mut dyn FnMut(&RunRequest<'_>) -> Result<(), String>,
) -> Result<PathBuf, ExperimentError> {
    let name = if predictor {
        "predictor_on"
    } else {
        "predictor_off"
    };
    let file = a.out.join(format!("{name}.mcap"));
    if a.reuse {
        return Ok(file);
    }
    if file.exists() {
        std::fs::remove_file(&file).map_err(|source| ExperimentError::Io {
            what: "replacing",
            path: file.display().to_string(),
            source,
        })?;
    }
    say(format!("experiment: running {name} (about a minute)"));
    run_daemon(&RunRequest {
        scenario,
        scenario_path: &a.scenario,
        recording: &file,
        predictor,
    })
    .map_err(ExperimentError::Run)?;
    Ok(file)
}

/// Fig. 5 at each instant (virtual and real side by side), the fingertip trajectories and,
/// with the baseline, the disagreement of each display with the machine.
fn write_figures(
    out: &Path,
    robot: &Robot,
    on: &RunResult,
    on_series: &Series,
    off_series: Option<&Series>,
) -> Result<(), ExperimentError> {
    register_font();
    let meshes = assets::Meshes::load(None)?;
    let mut renderer = render::Renderer::new(|n| meshes.get(n).cloned())?;
    for i in &on.instants {
        let image = render_instant(&mut renderer, robot, on_series, i.t_s)?;
        let png = label_halves(
            &image,
            &format!("virtual robot: {} (t = {:.1} s)", i.name, i.t_s),
            "real (simulated) robot",
        )?;
        write(&out.join(format!("fig5_{}.png", i.name)), png)?;
    }
    write(
        &out.join("tip_trajectory.png"),
        plot_trajectories(on_series, "Fingertip, predictor on")?,
    )?;
    let Some(off_series) = off_series else {
        return Ok(());
    };
    write(
        &out.join("tip_trajectory_predictor_off.png"),
        plot_trajectories(off_series, "Fingertip, predictor off")?,
    )?;
    write(
        &out.join("tip_disagreement.png"),
        plot_disagreement(&[
            (
                "predictor on: the virtual robot (the command)",
                &on_series.display_tip,
                &on_series.real_tip,
            ),
            (
                "predictor off: the delayed telemetry",
                &off_series.display_tip,
                &off_series.real_tip,
            ),
            (
                "predictor on: the predicted machine",
                &on_series.predicted_tip,
                &on_series.real_tip,
            ),
        ])?,
    )
}

/// The runs against the scenario's tolerances: the brick placed, and the virtual and real
/// fingertips settled together at every instant.
fn judge(scenario: &Scenario, on: RunResult, off: Option<RunResult>) -> ExperimentSummary {
    let tip_disagreement_m: Vec<f64> = INSTANTS
        .iter()
        .filter_map(|n| on.instants.iter().find(|i| i.name == *n))
        .map(|i| i.position_difference_m)
        .collect();
    let t = scenario.tolerances;
    let passed = on.completed
        && on.brick_error_m.is_some_and(|e| e <= t.brick_error_m)
        && tip_disagreement_m.len() == INSTANTS.len()
        && tip_disagreement_m
            .iter()
            .all(|d| *d <= t.tip_disagreement_m);
    ExperimentSummary {
        scenario: scenario.name.clone(),
        completed: on.completed,
        brick_error_m: on.brick_error_m,
        tip_disagreement_m,
        tolerances: t,
        passed,
        predictor_on: on,
        predictor_off: off,
        offset_site: Vec::new(),
    }
}
