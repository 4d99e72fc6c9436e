//! The acceptance test of the whole product: the paper's section IV through the delayed link
//! (scripted operator, daemon, simulated machine behind the link, collision and grasp), with
//! the machine in process and through its whole chain (onboard controller, CANopen bus, nodes).
//! It fails when the brick is not placed within the scenario's tolerance, or when the virtual
//! and real fingertips disagree beyond its bound once settled.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::process::Command;

#[test]
fn the_brick_is_picked_swung_and_placed_through_the_delayed_link() {
    the_paper_task(&[]);
}

/// The same through the machine's whole chain: the onboard controller at the link's far end
/// driving the valve drives and encoders as CANopen nodes over a bus, the plant behind them.
#[test]
fn the_brick_is_picked_swung_and_placed_through_the_machines_canopen_bus() {
    the_paper_task(&["--bus"]);
}

/// The paper's section IV with `extra` arguments, judged by the scenario's tolerances.
fn the_paper_task(extra: &[&str]) {
    // Two 500 Hz daemons at once on two cores would test the scheduler, not the task.
    let _one = support::one_at_a_time();
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let scenario = format!("{root}/assets/scenarios/paper_iv.toml");
    let out_dir = std::env::temp_dir().join(format!(
        "vcrd-experiment-{}{}",
        std::process::id(),
        extra.concat()
    ));
    let _ = std::fs::remove_dir_all(&out_dir);
    // The predictor-on run only, numbers only: the baseline and figures are the report's.
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "experiment",
            "--no-baseline",
            "--no-figures",
            "--scenario",
            &scenario,
        ])
        .args(extra)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["completed"], true, "{s}");
    let tolerance = s["tolerances"]["brick_error_m"].as_f64().unwrap();
    let bound = s["tolerances"]["tip_disagreement_m"].as_f64().unwrap();
    let brick = s["brick_error_m"].as_f64().expect("the brick was tracked");
    assert!(
        brick <= tolerance,
        "brick {brick} m from the scheduled spot (tolerance {tolerance} m)"
    );
    let tips = s["tip_disagreement_m"].as_array().unwrap();
    assert_eq!(tips.len(), 3, "{s}");
    for (instant, d) in ["grasp", "swing", "release"].iter().zip(tips) {
        let d = d.as_f64().unwrap();
        assert!(d <= bound, "{instant}: tips {d} m apart (bound {bound} m)");
    }
    assert_eq!(s["passed"], true);
    // The recording it was judged from is there and complete.
    let rec = record::replay::Recording::read(&out_dir.join("predictor_on.mcap")).unwrap();
    assert!(rec.complete);
    assert!(out_dir.join("report.md").exists());
    let _ = std::fs::remove_dir_all(&out_dir);
}
