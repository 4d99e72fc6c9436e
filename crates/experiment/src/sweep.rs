//! The experiment swept over delay (`vcrd experiment --sweep`): the paper's task with the
//! human-like operator on the detailed plant, at each one-way delay, predictor on and off,
//! several seeds each. [`plan`] writes each run's scenario; the caller runs them (in parallel:
//! each is a real-time daemon that mostly waits); [`report`] reads the recordings back and
//! writes `sweep.md`, `sweep_task_time.png` and the `sweep` array of `summary.json`.

use std::path::PathBuf;

use control::records::Marker;
use control::scenario::{OperatorKind, Scenario};
use record::replay::Recording;
use record::{MarkerMsg, topics};
use serde::Serialize;

use crate::{ExperimentError, write};

/// A step may take this long in the sweep: move-and-wait through two seconds of delay is
/// slow, and a run abandoned at the scenario's own limit would hide how slow.
pub const STEP_TIMEOUT_S: f64 = 150.0;
/// How far the sweep's operator closes the gripper past first contact. The detailed
/// machine's gripper stops short of its command by its spool's dead band and hysteresis and
/// its seals' friction, about as far as the scenario's own squeeze: with that, one run in
/// five of the first sweep showed the grasp on the display while the machine's fingers never
/// closed on the brick.
pub const SQUEEZE_RAD: f64 = 0.04;
/// The longest a sweep run may take (the task's steps at their limit stop it sooner).
pub const RUN_LIMIT_S: f64 = 900.0;

/// What the sweep runs.
#[derive(Clone, Debug)]
pub struct SweepOptions {
    pub scenario: PathBuf,
    pub out: PathBuf,
    pub delays_ms: Vec<f64>,
    pub seeds: u32,
    pub plant: plant::PlantKind,
}

/// One run of the sweep, as planned.
#[derive(Clone, Debug)]
pub struct SweepRun {
    pub one_way_delay_ms: f64,
    pub predictor: bool,
    pub seed: u64,
    /// The run's scenario (the sweep's operator, plant, delay and seed written in).
    pub scenario: PathBuf,
    pub recording: PathBuf,
}

/// One run's result: the `sweep` array's rows.
#[derive(Clone, Debug, Serialize)]
pub struct SweepRow {
    pub one_way_delay_ms: f64,
    pub predictor: bool,
    pub seed: u64,
    /// From the first operator input to the `done` marker; none when the task was abandoned.
    pub task_time_s: Option<f64>,
    pub brick_error_m: Option<f64>,
    /// The operator finished every step (the `done` marker).
    pub completed: bool,
    /// And the real brick came to rest within the scenario's tolerance of the spot.
    pub placed: bool,
    /// Times the operator's stick left rest: each a move, the first of a step or a correction.
    pub corrections: u32,
}

/// Writes each run's scenario into `out/sweep/` and lists the runs.
pub fn plan(a: &SweepOptions) -> Result<Vec<SweepRun>, ExperimentError> {
    let base = Scenario::load(&a.scenario)?;
    let dir = a.out.join("sweep");
    std::fs::create_dir_all(&dir).map_err(|source| ExperimentError::Io {
        what: "creating",
        path: dir.display().to_string(),
        source,
    })?;
    let mut runs = Vec::new();
    for &delay in &a.delays_ms {
        for seed in 1..=u64::from(a.seeds) {
            let mut s = base.clone();
            s.operator.kind = OperatorKind::Human;
            s.operator.human.seed = seed;
            s.operator.step_timeout_s = s.operator.step_timeout_s.max(STEP_TIMEOUT_S);
            s.squeeze_rad = s.squeeze_rad.max(SQUEEZE_RAD);
            s.link.delay_ms = delay;
            // Jitter cannot exceed the delay (a message never arrives before it is sent).
            s.link.jitter_ms = s.link.jitter_ms.min(0.1 * delay);
            s.link.plant = a.plant;
            s.link.seed = base.link.seed.wrapping_add(seed);
            let name = format!("{:04.0}ms_seed{seed}", delay);
            let scenario = dir.join(format!("{name}.toml"));
            let text = toml::to_string(&s)
                .map_err(|e| ExperimentError::Invalid(format!("writing a scenario: {e}")))?;
            write(&scenario, text)?;
            for predictor in [true, false] {
                let on = if predictor { "on" } else { "off" };
                runs.push(SweepRun {
                    one_way_delay_ms: delay,
                    predictor,
                    seed,
                    scenario: scenario.clone(),
                    recording: dir.join(format!("{name}_predictor_{on}.mcap")),
                });
            }
        }
    }
    Ok(runs)
}

/// Reads one run's recording.
pub fn row(r: &SweepRun) -> Result<SweepRow, ExperimentError> {
    let scenario = Scenario::load(&r.scenario)?;
    let rec = Recording::read(&r.recording)?;
    let markers = rec.json::<MarkerMsg>(topics::SCENARIO);
    let inputs = rec.json::<control::operator::OperatorInput>(topics::OPERATOR);
    let start_ns = inputs.first().map(|(t, _)| *t);
    let done_ns = markers
        .iter()
        .find(|(_, m)| m.event == Marker::Done)
        .map(|(t, _)| *t);
    let task_time_s = match (start_ns, done_ns) {
        (Some(a), Some(b)) => Some(b.saturating_sub(a) as f64 * 1e-9),
        _ => None,
    };
    let mut corrections = 0;
    let mut resting = true;
    for (_, i) in &inputs {
        let moving = i.rates.iter().any(|r| r.abs() > 1e-9);
        if moving && resting {
            corrections += 1;
        }
        resting = !moving;
    }
    let brick = rec.json::<record::TruthBrickMsg>(topics::TRUTH_BRICK);
    let place = nalgebra::Vector3::from(scenario.place_m);
    let brick_error_m = brick
        .last()
        .map(|(_, b)| (nalgebra::Vector3::new(b.brick[0], b.brick[1], b.brick[2]) - place).norm());
    Ok(SweepRow {
        one_way_delay_ms: r.one_way_delay_ms,
        predictor: r.predictor,
        seed: r.seed,
        task_time_s,
        brick_error_m,
        completed: done_ns.is_some(),
        placed: done_ns.is_some()
            && brick_error_m.is_some_and(|e| e <= scenario.tolerances.brick_error_m),
        corrections,
    })
}

/// Mean and sample standard deviation.
fn mean_sd(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    Some((mean, var.sqrt()))
}

/// One condition's aggregate: delay, predictor, runs, completed, task time mean and spread,
/// brick error mean, corrections mean.
#[derive(Clone, Debug, Serialize)]
pub struct SweepCell {
    pub one_way_delay_ms: f64,
    pub predictor: bool,
    pub runs: usize,
    pub completed: usize,
    pub placed: usize,
    pub task_time_s: Option<(f64, f64)>,
    pub brick_error_mm: Option<f64>,
    pub corrections: f64,
}

/// Groups the rows by condition.
pub fn cells(rows: &[SweepRow]) -> Vec<SweepCell> {
    let mut delays: Vec<f64> = rows.iter().map(|r| r.one_way_delay_ms).collect();
    delays.sort_by(f64::total_cmp);
    delays.dedup();
    let mut out = Vec::new();
    for d in delays {
        for predictor in [true, false] {
            let of: Vec<&SweepRow> = rows
                .iter()
                .filter(|r| (r.one_way_delay_ms - d).abs() < 0.5 && r.predictor == predictor)
                .collect();
            if of.is_empty() {
                continue;
            }
            let times: Vec<f64> = of.iter().filter_map(|r| r.task_time_s).collect();
            let errors: Vec<f64> = of.iter().filter_map(|r| r.brick_error_m).collect();
            out.push(SweepCell {
                one_way_delay_ms: d,
                predictor,
                runs: of.len(),
                completed: of.iter().filter(|r| r.completed).count(),
                placed: of.iter().filter(|r| r.placed).count(),
                task_time_s: mean_sd(&times),
                brick_error_mm: mean_sd(&errors).map(|(m, _)| m * 1e3),
                corrections: of.iter().map(|r| f64::from(r.corrections)).sum::<f64>()
                    / of.len() as f64,
            });
        }
    }
    out
}

/// Reads every run back and writes the sweep's report, plot and the `sweep` array of
/// `summary.json` (kept beside whatever else that file holds).
pub fn report(a: &SweepOptions, runs: &[SweepRun]) -> Result<String, ExperimentError> {
    let rows = runs.iter().map(row).collect::<Result<Vec<_>, _>>()?;
    let cells = cells(&rows);
    crate::figures::register_font();
    let times = [true, false].map(|predictor| crate::figures::TaskTimes {
        predictor,
        points: cells
            .iter()
            .filter(|c| c.predictor == predictor)
            .filter_map(|c| c.task_time_s.map(|(m, sd)| (c.one_way_delay_ms, m, sd)))
            .collect(),
    });
    write(
        &a.out.join("sweep_task_time.png"),
        crate::figures::plot_sweep(&times)?,
    )?;
    write(&a.out.join("sweep.md"), markdown(a, &cells))?;
    let summary_path = a.out.join("summary.json");
    let mut summary: serde_json::Value = std::fs::read_to_string(&summary_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_else(|| serde_json::json!({}));
    summary["sweep"] = serde_json::to_value(&rows)?;
    summary["sweep_plant"] = serde_json::Value::from(a.plant.name());
    let json = serde_json::to_string_pretty(&summary)?;
    write(&summary_path, &json)?;
    Ok(markdown(a, &cells))
}

/// The report's table and the two ratios the literature asks about.
fn markdown(a: &SweepOptions, cells: &[SweepCell]) -> String {
    let mut s = format!(
        "# The paper's task swept over delay\n\n\
         Human-like operator (reaction time, visual threshold, limited stick speed, \
         move-and-wait), {} plant, {} seeds per condition, scenario `{}`. Task time runs from \
         the operator's first input to the `done` marker; a run that abandons a step (over its \
         time limit, {STEP_TIMEOUT_S:.0} s here) has none. Corrections count each time the \
         stick leaves rest. With the predictor on, the operator watches the virtual robot, \
         which answers at once and which the predicted machine re-anchors; off, the delayed \
         telemetry.\n\n\
         ![task time against delay](sweep_task_time.png)\n\n\
         Completed counts the runs whose operator finished every step; placed, those whose \
         real brick also came to rest within the scenario's tolerance of the spot.\n\n\
         | one-way delay | display | completed | placed | task time (mean ± sd) | brick error (mean) | corrections |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
        a.plant.name(),
        a.seeds,
        a.scenario.display()
    );
    for c in cells {
        s.push_str(&format!(
            "| {:.0} ms | {} | {}/{} | {}/{} | {} | {} | {:.1} |\n",
            c.one_way_delay_ms,
            if c.predictor {
                "virtual robot (predictor on)"
            } else {
                "delayed telemetry"
            },
            c.completed,
            c.runs,
            c.placed,
            c.runs,
            c.task_time_s
                .map_or("—".into(), |(m, sd)| format!("{m:.1} ± {sd:.1} s")),
            c.brick_error_mm
                .map_or("—".into(), |e| format!("{e:.1} mm")),
            c.corrections
        ));
    }
    let time = |d: f64, p: bool| {
        cells
            .iter()
            .find(|c| (c.one_way_delay_ms - d).abs() < 0.5 && c.predictor == p)
            .and_then(|c| c.task_time_s.map(|t| t.0))
    };
    s.push('\n');
    for (p, what) in [(true, "with the predictor"), (false, "without it")] {
        if let (Some(t0), Some(t1)) = (time(0.0, p), time(1000.0, p)) {
            s.push_str(&format!(
                "- {what}: task time at 1000 ms is {:.2}× the time at 0 ms.\n",
                t1 / t0
            ));
        }
    }
    s.push_str(
        "\nAims: with the predictor, within 1.2× at 1000 ms; without it, at least 1.8×. \
         Where runs were abandoned the mean is over the completed ones only, so the table's \
         completed column must be read with it.\n",
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(out: PathBuf) -> SweepOptions {
        SweepOptions {
            scenario: PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../assets/scenarios/paper_iv.toml"),
            out,
            delays_ms: vec![0.0, 1000.0],
            seeds: 2,
            plant: plant::PlantKind::Detailed,
        }
    }

    #[test]
    fn the_plan_writes_a_human_on_the_detailed_plant_for_each_condition() {
        let out = std::env::temp_dir().join(format!("vcr-sweep-{}", std::process::id()));
        let runs = plan(&options(out.clone())).unwrap();
        assert_eq!(runs.len(), 2 * 2 * 2, "delays × seeds × predictor");
        for r in &runs {
            let s = Scenario::load(&r.scenario).unwrap();
            assert_eq!(s.operator.kind, OperatorKind::Human);
            assert_eq!(s.operator.human.seed, r.seed);
            assert_eq!(s.link.plant, plant::PlantKind::Detailed);
            assert!((s.link.delay_ms - r.one_way_delay_ms).abs() < 1e-9);
            // No message arrives before it is sent, so none at no delay can jitter.
            assert!(s.link.jitter_ms <= 0.1 * r.one_way_delay_ms + 1e-9);
            assert!(s.squeeze_rad >= SQUEEZE_RAD && s.operator.step_timeout_s >= STEP_TIMEOUT_S);
        }
        std::fs::remove_dir_all(out).unwrap();
    }

    #[test]
    fn cells_average_the_completed_runs_and_count_the_placed_ones() {
        let row = |d: f64, p: bool, seed: u64, t: Option<f64>, placed: bool| SweepRow {
            one_way_delay_ms: d,
            predictor: p,
            seed,
            task_time_s: t,
            brick_error_m: Some(if placed { 0.003 } else { 1.2 }),
            completed: t.is_some(),
            placed,
            corrections: 10,
        };
        let rows = [
            row(0.0, true, 1, Some(50.0), true),
            row(0.0, true, 2, Some(54.0), true),
            row(1000.0, false, 1, Some(300.0), true),
            row(1000.0, false, 2, None, false),
        ];
        let c = cells(&rows);
        assert_eq!(c.len(), 2);
        let (mean, sd) = c[0].task_time_s.unwrap();
        assert!((mean - 52.0).abs() < 1e-9 && (sd - 8f64.sqrt()).abs() < 1e-9);
        assert_eq!((c[1].completed, c[1].placed, c[1].runs), (1, 1, 2));
        let text = markdown(&options(PathBuf::new()), &c);
        assert!(
            text.contains("| 1000 ms | delayed telemetry | 1/2 | 1/2 | 300.0 ± 0.0 s |"),
            "{text}"
        );
    }
}
