//! The report's text: what was run, the figures, the table of instants and how to reproduce.

use std::fmt::Write as _;
use std::path::Path;

use control::scenario::{INSTANTS, Scenario};

use crate::{ExperimentSummary, RunResult};

fn mm(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{:.1} mm", v * 1e3))
}

/// The report, section by section; `figures` says whether the figures were made.
pub fn report(
    s: &Scenario,
    scenario_path: &Path,
    summary: &ExperimentSummary,
    figures: bool,
) -> String {
    let mut o = String::new();
    introduction(&mut o, s, summary);
    if figures {
        let _ = writeln!(
            o,
            "## The three instants (Fig. 5): virtual robot (left) beside the real robot (right)\n"
        );
        for name in INSTANTS {
            let _ = writeln!(o, "**{name}**\n\n![{name}](fig5_{name}.png)\n");
        }
    }
    instants(&mut o, summary);
    if figures {
        trajectories(&mut o, summary);
    }
    whole_run(&mut o, summary);
    offset_site(&mut o, summary);
    let _ = writeln!(
        o,
        "Scheduled location: {:.4}, {:.4}, {:.4} m. Reproduce with `cargo xtask experiment` \
         (scenario `{}`); it also leaves both runs' recordings, `predictor_on.mcap` and \
         `predictor_off.mcap`, in `target/experiment/`, for Foxglove and `vcrd replay`.",
        s.place_m[0],
        s.place_m[1],
        s.place_m[2],
        scenario_path.display()
    );
    o
}

/// The task where the site's brick lies off the configured place: the virtual world
/// registered to the site from depth, and not.
fn offset_site(o: &mut String, summary: &ExperimentSummary) {
    if summary.offset_site.is_empty() {
        return;
    }
    let _ = writeln!(
        o,
        "## A site whose brick lies off the configuration\n\n\
         The same task in lockstep, the site's brick moved from the configured place. \
         *Registered*: the site's depth sensor (`[depth]`, with its noise) registers the brick \
         and the operator works on the virtual world that follows it. *Configured*: the \
         virtual world stays as configured, as without a depth sensor. Tolerance {:.0} mm.\n\n\
         | offset (dx, dz mm; dyaw °) | registered: placed | brick error | configured: placed | brick error |\n\
         | --- | --- | --- | --- | --- |",
        summary.tolerances.brick_error_m * 1e3
    );
    let error = |t: &crate::lockstep::TaskOutcome| match (t.completed, t.brick_error_m) {
        (true, Some(e)) if e > 0.5 => {
            format!("{:.0} mm: the grasp failed, the brick never left", e * 1e3)
        }
        (true, Some(e)) => format!("{:.1} mm", e * 1e3),
        (false, _) => "not completed".into(),
        (true, None) => "no brick".into(),
    };
    let word = |b: bool| if b { "yes" } else { "**no**" };
    for r in &summary.offset_site {
        let _ = writeln!(
            o,
            "| {:.0}, {:.0}; {:.1} | {} | {} | {} | {} |",
            r.offset[0] * 1e3,
            r.offset[2] * 1e3,
            r.offset[3].to_degrees(),
            word(r.registered_placed),
            error(&r.registered),
            word(r.configured_placed),
            error(&r.configured)
        );
    }
    let _ = writeln!(o);
}

/// What was run, and the result against the tolerances.
fn introduction(o: &mut String, s: &Scenario, summary: &ExperimentSummary) {
    let _ = writeln!(o, "# Experiment: {}\n", s.description);
    let _ = writeln!(
        o,
        "The paper's section IV through the whole system: a scripted operator watching the \
         display, the daemon with its predictor and safety at 500 Hz, a link of {:.0} ms each \
         way (±{:.0} ms jitter, {:.0} % loss), and the simulated machine behind it \
         with {:.0} % parameter mismatch against the model. The machine grasps the brick for \
         real in its own collision scene: its weight loads the cylinders while it is held.\n",
        s.link.delay_ms,
        s.link.jitter_ms,
        s.link.loss * 100.0,
        s.link.mismatch * 100.0
    );
    let _ = writeln!(
        o,
        "Result: **{}** — brick placed {} from the scheduled location (tolerance {:.0} mm); \
         virtual against real fingertip after settling: {} (bound {:.0} mm).\n",
        if summary.passed { "passed" } else { "FAILED" },
        mm(summary.brick_error_m),
        s.tolerances.brick_error_m * 1e3,
        summary
            .tip_disagreement_m
            .iter()
            .map(|d| format!("{:.1} mm", d * 1e3))
            .collect::<Vec<_>>()
            .join(", "),
        s.tolerances.tip_disagreement_m * 1e3,
    );
}

/// A table per run of the virtual and real fingertips at each instant, once settled.
fn instants(o: &mut String, summary: &ExperimentSummary) {
    let _ = writeln!(o, "## Differences at each instant, once settled\n");
    for run in std::iter::once(&summary.predictor_on).chain(summary.predictor_off.as_ref()) {
        let _ = writeln!(
            o,
            "Predictor {}:\n\n| instant | t (s) | virtual tip (m) | real tip (m) | position difference | attitude difference |\n| --- | --- | --- | --- | --- | --- |",
            if run.predictor { "on" } else { "off" }
        );
        for i in &run.instants {
            let f = |p: &[f64; 3]| format!("{:.4}, {:.4}, {:.4}", p[0], p[1], p[2]);
            let _ = writeln!(
                o,
                "| {} | {:.1} | {} | {} | {:.2} mm | {:.3}° |",
                i.name,
                i.t_s,
                f(&i.virtual_tip_m),
                f(&i.real_tip_m),
                i.position_difference_m * 1e3,
                i.attitude_difference_deg
            );
        }
        let _ = writeln!(o);
    }
}

/// The trajectory figures, and with the baseline the displays against the machine.
fn trajectories(o: &mut String, summary: &ExperimentSummary) {
    let _ = writeln!(
        o,
        "## Fingertip trajectories\n\nThe virtual robot, the real (simulated) robot and the \
         theoretical D-H model (the matrix product 0T5 = A1·A2·A3·A4·A5 on the virtual \
         robot's joints; the renderer and the daemon use the closed form, which it \
         checks: largest difference {:.1e} m).\n\n![trajectories](tip_trajectory.png)\n",
        summary.predictor_on.dh_vs_virtual_max_m
    );
    if summary.predictor_off.is_some() {
        let _ = writeln!(
            o,
            "With the predictor off, the operator watches the delayed telemetry instead:\n\n\
             ![trajectories, predictor off](tip_trajectory_predictor_off.png)\n\n\
             The displayed robots against where the machine is: the virtual robot (the \
             command, answering the sticks at once) leads the machine by the link and servo \
             delay while moving and meets it once settled; the delayed telemetry (all an \
             operator has without vcr) trails it by as much; the predictor's estimate of the \
             machine now stays within a few millimetres throughout.\n\n![disagreement](tip_disagreement.png)\n"
        );
    }
}

/// The brick and the whole run, predictor on beside off.
fn whole_run(o: &mut String, summary: &ExperimentSummary) {
    let _ = writeln!(
        o,
        "## The brick and the whole run\n\n| | predictor on | predictor off |\n| --- | --- | --- |"
    );
    let (on, off) = (&summary.predictor_on, summary.predictor_off.as_ref());
    let row = |name: &str, f: &dyn Fn(&RunResult) -> String| {
        format!(
            "| {name} | {} | {} |",
            f(on),
            off.map_or("not run".into(), f)
        )
    };
    let rows = [
        row("task completed", &|r| r.completed.to_string()),
        row("duration", &|r| format!("{:.1} s", r.duration_s)),
        row("brick at rest (x, y, z, yaw)", &|r| {
            r.brick_final_m.map_or("n/a".into(), |b| {
                format!(
                    "{:.4}, {:.4}, {:.4} m, {:.1}°",
                    b[0],
                    b[1],
                    b[2],
                    b[3].to_degrees()
                )
            })
        }),
        row("real brick from the scheduled location", &|r| {
            mm(r.brick_error_m)
        }),
        row("virtual brick from the scheduled location", &|r| {
            mm(r.virtual_brick_error_m)
        }),
        row("virtual vs real fingertip, RMS over the run", &|r| {
            format!("{:.1} mm", r.tip_disagreement_rms_m * 1e3)
        }),
        row("predicted vs real fingertip, RMS", &|r| {
            r.prediction_error_rms_mm
                .map_or("n/a".into(), |e| format!("{e:.1} mm"))
        }),
    ];
    let _ = writeln!(o, "{}\n", rows.join("\n"));
}
