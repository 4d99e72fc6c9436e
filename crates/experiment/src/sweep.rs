//! The experiment swept over delay (`vcrd experiment --sweep`): the paper's task with the
//! human operator model, at each one-way delay, each display (the virtual robot with the
//! predictor, or the delayed telemetry), each plant, many seeds, every run in lockstep on a
//! virtual clock (`lockstep`), on every core. [`run`] plans and runs it and writes
//! `sweep.md`, `sweep_task_time.png`, the cycles each run logged (`sweep_cycles.json`) and the
//! `sweep` rows, fits and aims of `summary.json`; with the sensitivity runs, each operator
//! parameter moved by ±20 % is run again and its conclusions set beside the baseline's.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use control::scenario::{Cycle, CycleMode, OperatorKind, Scenario};
use kinematics::Robot;
use plant::PlantKind;

use crate::lockstep::{TaskOutcome, TaskRun, run_task};
pub use crate::sweep_analysis::{
    Check, Conclusions, SweepCell, SweepRow, Variant, cells, conclude, round_trip_s,
};
use crate::{ExperimentError, write};

/// A step may take this long in the sweep: move-and-wait through two seconds of delay is
/// slow, and a run abandoned at the scenario's own limit would hide how slow.
pub const STEP_TIMEOUT_S: f64 = 150.0;
/// How far the sweep's operator closes the gripper past first contact. The detailed
/// machine's gripper stops short of its command by its spool's dead band and hysteresis and
/// its seals' friction, about as far as the scenario's own squeeze.
pub const SQUEEZE_RAD: f64 = 0.04;
/// The longest a sweep run may take (virtual seconds; the task's steps at their limit stop
/// it sooner).
pub const RUN_LIMIT_S: f64 = 900.0;
/// The sensitivity runs move each operator parameter by this share either way.
pub const SENSITIVITY: f64 = 0.2;
/// The sensitivity runs' delays and seeds: enough to see each conclusion, at a fraction of the
/// sweep's cost.
const SENSITIVITY_DELAYS_MS: [f64; 4] = [0.0, 250.0, 1000.0, 2000.0];
const SENSITIVITY_SEEDS: u32 = 5;

/// What the sweep runs.
#[derive(Clone, Debug)]
pub struct SweepOptions {
    pub scenario: PathBuf,
    pub out: PathBuf,
    pub delays_ms: Vec<f64>,
    pub seeds: u32,
    pub plants: Vec<PlantKind>,
    /// Runs at once (threads).
    pub jobs: usize,
    /// Also each operator parameter at ±20 %.
    pub sensitivity: bool,
}

/// One run of the sweep, as planned.
#[derive(Clone, Copy, Debug)]
pub struct SweepRun {
    pub plant: PlantKind,
    pub one_way_delay_ms: f64,
    pub predictor: bool,
    pub seed: u64,
    pub variant: Option<Variant>,
}

/// One run's row from what it did.
fn row_of(r: &SweepRun, o: &TaskOutcome, tolerance_m: f64) -> SweepRow {
    let waits: Vec<&Cycle> = o
        .cycles
        .iter()
        .filter(|c| c.mode == CycleMode::MoveAndWait)
        .collect();
    SweepRow {
        plant: r.plant,
        variant: r.variant,
        one_way_delay_ms: r.one_way_delay_ms,
        round_trip_s: round_trip_s(r.one_way_delay_ms),
        predictor: r.predictor,
        seed: r.seed,
        task_time_s: o.task_time_s,
        brick_error_m: o.brick_error_m,
        completed: o.completed,
        placed: o.completed && o.brick_error_m.is_some_and(|e| e <= tolerance_m),
        corrections: o.corrections,
        wait_cycles: waits.len() as u32,
        move_s: waits.iter().map(|c| c.move_s).sum(),
        wait_s: waits
            .iter()
            .map(|c| c.wait_s)
            .filter(|w| w.is_finite())
            .sum(),
    }
}

/// Every run the options ask for: the sweep, then the sensitivity runs.
pub fn plan(a: &SweepOptions) -> Vec<SweepRun> {
    let mut runs = Vec::new();
    let mut add = |plant, delays: &[f64], seeds: u32, variant| {
        for &d in delays {
            for seed in 1..=u64::from(seeds) {
                for predictor in [true, false] {
                    runs.push(SweepRun {
                        plant,
                        one_way_delay_ms: d,
                        predictor,
                        seed,
                        variant,
                    });
                }
            }
        }
    };
    for &plant in &a.plants {
        add(plant, &a.delays_ms, a.seeds, None);
    }
    if a.sensitivity {
        let names = control::scenario::HumanModel::default()
            .parameters_mut()
            .map(|(n, _)| n);
        for parameter in names {
            for factor in [1.0 - SENSITIVITY, 1.0 + SENSITIVITY] {
                let v = Variant { parameter, factor };
                add(
                    PlantKind::Nominal,
                    &SENSITIVITY_DELAYS_MS,
                    SENSITIVITY_SEEDS,
                    Some(v),
                );
            }
        }
    }
    runs
}

/// The scenario of one run: the human operator, its seed and variant, the run's plant and
/// delay.
pub fn scenario_for(base: &Scenario, r: &SweepRun) -> Scenario {
    let mut s = base.clone();
    s.operator.kind = OperatorKind::Human;
    s.operator.human.seed = r.seed;
    if let Some(v) = r.variant {
        for (name, value) in s.operator.human.parameters_mut() {
            if name == v.parameter {
                *value *= v.factor;
            }
        }
    }
    s.operator.step_timeout_s = s.operator.step_timeout_s.max(STEP_TIMEOUT_S);
    s.squeeze_rad = s.squeeze_rad.max(SQUEEZE_RAD);
    s.link.delay_ms = r.one_way_delay_ms;
    // Jitter cannot exceed the delay (a message never arrives before it is sent).
    s.link.jitter_ms = s.link.jitter_ms.min(0.1 * r.one_way_delay_ms);
    s.link.plant = r.plant;
    s.link.seed = base.link.seed.wrapping_add(r.seed);
    s
}

/// One run's row and cycle log, or why it could not run.
type RunDone = Result<(SweepRow, Vec<Cycle>), ExperimentError>;

/// Runs every run on `jobs` named threads, the longest (the largest delays without the
/// predictor) first; returns the rows and each run's cycle log in the plan's order.
pub fn run_all(
    robot: &Robot,
    base: &Scenario,
    runs: &[SweepRun],
    jobs: usize,
) -> Result<Vec<(SweepRow, Vec<Cycle>)>, ExperimentError> {
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by(|&a, &b| {
        let key = |r: &SweepRun| (!r.predictor, r.one_way_delay_ms);
        key(&runs[b])
            .partial_cmp(&key(&runs[a]))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<RunDone>>> = Mutex::new((0..runs.len()).map(|_| None).collect());
    let tolerance_m = base.tolerances.brick_error_m;
    std::thread::scope(|scope| {
        for k in 0..jobs.max(1) {
            let (next, results, order) = (&next, &results, &order);
            let work = move || {
                while let Some(&i) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let r = &runs[i];
                    let s = scenario_for(base, r);
                    let out = run_task(
                        robot,
                        &s,
                        &TaskRun {
                            predictor: r.predictor,
                            limit_s: RUN_LIMIT_S,
                            trips: 1,
                            site: None,
                        },
                    )
                    .map(|o| (row_of(r, &o, tolerance_m), o.cycles));
                    if let Ok(mut all) = results.lock() {
                        all[i] = Some(out);
                    }
                }
            };
            let spawned = std::thread::Builder::new()
                .name(format!("vcr-sweep-{k}"))
                .spawn_scoped(scope, work);
            if spawned.is_err() {
                // Fewer threads than asked: the others take the work.
                break;
            }
        }
    });
    let all = results
        .into_inner()
        .map_err(|_| ExperimentError::Run("a sweep thread panicked".into()))?;
    all.into_iter()
        .map(|r| r.unwrap_or_else(|| Err(ExperimentError::Run("a sweep run never ran".into()))))
        .collect()
}

/// Runs the sweep and writes its report, plot, cycle logs and its part of `summary.json`
/// (kept beside whatever else that file holds); returns the report.
pub fn run(robot: &Robot, a: &SweepOptions) -> Result<String, ExperimentError> {
    let base = Scenario::load(&a.scenario)?;
    let runs = plan(a);
    let started = std::time::Instant::now();
    let done = run_all(robot, &base, &runs, a.jobs)?;
    let wall_s = started.elapsed().as_secs_f64();
    let (rows, logs): (Vec<SweepRow>, Vec<Vec<Cycle>>) = done.into_iter().unzip();
    let cells = cells(&rows);
    let mut conclusions: Vec<Conclusions> = a
        .plants
        .iter()
        .map(|&p| conclude(&cells, p, None))
        .collect();
    let variants: Vec<Variant> =
        runs.iter()
            .filter_map(|r| r.variant)
            .fold(Vec::new(), |mut v, x| {
                if !v.contains(&x) {
                    v.push(x);
                }
                v
            });
    let sensitivity: Vec<Conclusions> = variants
        .iter()
        .map(|&v| conclude(&cells, PlantKind::Nominal, Some(v)))
        .collect();
    std::fs::create_dir_all(&a.out).map_err(|source| ExperimentError::Io {
        what: "creating",
        path: a.out.display().to_string(),
        source,
    })?;
    crate::figures::register_font();
    write(
        &a.out.join("sweep_task_time.png"),
        crate::figures::plot_sweep(&plot_lines(&cells))?,
    )?;
    let report = crate::sweep_report::markdown(&crate::sweep_report::SweepReport {
        scenario: &a.scenario,
        seeds: a.seeds,
        plants: &a.plants,
        jobs: a.jobs,
        step_timeout_s: STEP_TIMEOUT_S,
        sensitivity_share: SENSITIVITY,
        sensitivity_delays_ms: &SENSITIVITY_DELAYS_MS,
        sensitivity_seeds: SENSITIVITY_SEEDS,
        cells: &cells,
        conclusions: &conclusions,
        sensitivity: &sensitivity,
        runs: runs.len(),
        wall_s,
    });
    write(&a.out.join("sweep.md"), &report)?;
    let cycle_log: Vec<serde_json::Value> = rows
        .iter()
        .zip(&logs)
        .map(|(r, l)| serde_json::json!({ "run": r, "cycles": l }))
        .collect();
    write(
        &a.out.join("sweep_cycles.json"),
        serde_json::to_string(&cycle_log)?,
    )?;
    let summary_path = a.out.join("summary.json");
    let mut summary: serde_json::Value = std::fs::read_to_string(&summary_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_else(|| serde_json::json!({}));
    summary["sweep"] = serde_json::to_value(
        rows.iter()
            .filter(|r| r.variant.is_none())
            .collect::<Vec<_>>(),
    )?;
    conclusions.extend(sensitivity);
    summary["sweep_conclusions"] = serde_json::to_value(&conclusions)?;
    summary["sweep_wall_s"] = serde_json::Value::from(wall_s);
    write(&summary_path, serde_json::to_string_pretty(&summary)?)?;
    Ok(report)
}

/// The plot's lines: each plant and display over round trip, the baseline runs only.
fn plot_lines(cells: &[SweepCell]) -> Vec<crate::figures::TaskTimes> {
    let mut lines = Vec::new();
    for plant in [PlantKind::Nominal, PlantKind::Detailed] {
        for predictor in [true, false] {
            let points: Vec<(f64, f64, f64)> = cells
                .iter()
                .filter(|c| c.plant == plant && c.predictor == predictor && c.variant.is_none())
                .filter_map(|c| {
                    c.task_time_s
                        .map(|(m, sd)| (round_trip_s(c.one_way_delay_ms), m, sd))
                })
                .collect();
            if !points.is_empty() {
                lines.push(crate::figures::TaskTimes {
                    predictor,
                    detailed: plant == PlantKind::Detailed,
                    points,
                });
            }
        }
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options() -> SweepOptions {
        SweepOptions {
            scenario: PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../assets/scenarios/paper_iv.toml"),
            out: PathBuf::new(),
            delays_ms: vec![0.0, 1000.0],
            seeds: 2,
            plants: vec![PlantKind::Detailed],
            jobs: 1,
            sensitivity: false,
        }
    }

    #[test]
    fn the_plan_runs_a_human_for_each_condition_and_each_variant() {
        let a = options();
        let runs = plan(&a);
        assert_eq!(runs.len(), 2 * 2 * 2, "delays × seeds × display");
        let base = Scenario::load(&a.scenario).unwrap();
        for r in &runs {
            let s = scenario_for(&base, r);
            assert_eq!(s.operator.kind, OperatorKind::Human);
            assert_eq!(s.operator.human.seed, r.seed);
            assert_eq!(s.link.plant, PlantKind::Detailed);
            assert!((s.link.delay_ms - r.one_way_delay_ms).abs() < 1e-9);
            // No message arrives before it is sent, so none at no delay can jitter.
            assert!(s.link.jitter_ms <= 0.1 * r.one_way_delay_ms + 1e-9);
        }
        let with = plan(&SweepOptions {
            sensitivity: true,
            ..a
        });
        let variants = with.len() - runs.len();
        assert_eq!(
            variants,
            8 * 2 * 4 * 5 * 2,
            "parameters × ± × delays × seeds × display"
        );
        let v = with.last().unwrap();
        let s = scenario_for(&base, v);
        let name = v.variant.unwrap().parameter;
        let mut moved = s.operator.human.clone();
        let mut default = control::scenario::HumanModel::default();
        let moved_value = moved
            .parameters_mut()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v);
        let default_value = default
            .parameters_mut()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v);
        assert!((moved_value.unwrap() / default_value.unwrap() - 1.2).abs() < 1e-9);
    }
}
