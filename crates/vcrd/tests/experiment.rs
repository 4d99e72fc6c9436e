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

/// The same on a retrofit machine: inclinometers on the boom, the arm, the gripper's fixed
/// plate and the chassis instead of the three cylinders' encoders (their noise and resolution
/// in the simulated nodes), judged by the same tolerances.
#[test]
fn the_brick_is_picked_swung_and_placed_with_inclinometers_instead_of_encoders() {
    the_paper_task(&["--bus", "--inclinometers"]);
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

/// The sweep's lockstep is faithful to the daemon in real time: the same task, operator
/// seeds, delay and plant give task times within 5 %, with each display, so that both the
/// continuous and the move-and-wait operator are compared. A move-and-wait run is chaotic in
/// its cycles (a few milliseconds earlier and one correction more or fewer: ±3 % between real-
/// time runs of one seed), so four seeds' mean is compared there; their daemons run at once.
#[test]
fn the_same_seeds_in_lockstep_and_in_real_time_give_the_same_task_time() {
    let _one = support::one_at_a_time();
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let base = control::scenario::Scenario::load(std::path::Path::new(&format!(
        "{root}/assets/scenarios/paper_iv.toml"
    )))
    .unwrap();
    let out_dir = std::env::temp_dir().join(format!("vcrd-lockstep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).unwrap();
    let runs: Vec<experiment::sweep::SweepRun> = std::iter::once((true, 3))
        .chain((1..=4).map(|seed| (false, seed)))
        .map(|(predictor, seed)| experiment::sweep::SweepRun {
            plant: plant::PlantKind::Nominal,
            one_way_delay_ms: 250.0,
            predictor,
            seed,
            variant: None,
        })
        .collect();
    // Two daemons at a time: each has its control loop and simulated machine at 500 and
    // 1000 Hz, and more than two cores' worth would time the scheduler instead.
    let start = |r: &experiment::sweep::SweepRun| {
        let name = format!("{}_{}", if r.predictor { "on" } else { "off" }, r.seed);
        let scenario = experiment::sweep::scenario_for(&base, r);
        let scenario_path = out_dir.join(format!("{name}.toml"));
        std::fs::write(&scenario_path, toml::to_string(&scenario).unwrap()).unwrap();
        let recording = out_dir.join(format!("{name}.mcap"));
        let config = vcrd::commands::paper_experiment::config_for(
            &scenario,
            &scenario_path,
            &recording,
            r.predictor,
        );
        let config_path = out_dir.join(format!("{name}.config.toml"));
        std::fs::write(&config_path, toml::to_string(&config).unwrap()).unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_vcrd"))
            .args(["run", "--no-window", "--duration", "300", "--config"])
            .arg(&config_path)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        (scenario, recording, child)
    };
    let mut finished = Vec::new();
    for pair in runs.chunks(2) {
        let started: Vec<_> = pair.iter().map(start).collect();
        for (scenario, recording, child) in started {
            let out = child.wait_with_output().unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            finished.push((
                scenario,
                recording,
                String::from_utf8_lossy(&out.stderr).into_owned(),
            ));
        }
    }
    let robot = kinematics::Robot::builtin().unwrap();
    let mut times = [(Vec::new(), Vec::new()), (Vec::new(), Vec::new())];
    for (r, (scenario, recording, log)) in runs.iter().zip(finished) {
        let (result, _) = experiment::analyse(&scenario, &recording, r.predictor).unwrap();
        let real = result
            .task_time_s
            .unwrap_or_else(|| panic!("the real-time run of {r:?} did not finish: {log}"));
        let lockstep = experiment::lockstep::run_task(
            &robot,
            &scenario,
            &experiment::lockstep::TaskRun {
                predictor: r.predictor,
                limit_s: experiment::sweep::RUN_LIMIT_S,
                trips: 1,
                site: None,
            },
        )
        .unwrap()
        .task_time_s
        .expect("the lockstep run finished");
        eprintln!("{r:?}: real time {real:.2} s, lockstep {lockstep:.2} s");
        let k = usize::from(!r.predictor);
        times[k].0.push(real);
        times[k].1.push(lockstep);
    }
    for (display, (real, lockstep)) in ["virtual robot", "delayed telemetry"].iter().zip(times) {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (real, lockstep) = (mean(&real), mean(&lockstep));
        eprintln!(
            "{display}: real time {real:.2} s, lockstep {lockstep:.2} s ({:+.1} %)",
            (lockstep / real - 1.0) * 100.0
        );
        assert!(
            (lockstep / real - 1.0).abs() <= 0.05,
            "{display}: real time {real:.2} s against lockstep {lockstep:.2} s"
        );
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}
