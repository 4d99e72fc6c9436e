//! The paper's task on a site whose brick lies off the configured place, in lockstep: with the
//! virtual world registered to the site from depth the brick is placed within the scenario's
//! tolerance; without, the run misses (or the grasp fails), and says so.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use experiment::lockstep::{SiteRun, TaskRun, run_task};

#[test]
fn an_offset_brick_is_placed_with_registration_and_missed_without() {
    let robot = kinematics::Robot::builtin().unwrap();
    let scenario = control::scenario::Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/scenarios/paper_iv.toml"
    )))
    .unwrap();
    let tolerance = scenario.tolerances.brick_error_m;
    // 40 mm along the brick and 3° (the report adds 35 mm across it, where the grasp fails).
    {
        let offset = [0.0, 0.0, 0.04, 0.05];
        let outcome = |registered| {
            run_task(
                &robot,
                &scenario,
                &TaskRun {
                    predictor: true,
                    limit_s: 120.0,
                    site: Some(SiteRun { offset, registered }),
                },
            )
            .unwrap()
        };
        let (with, without) = (outcome(true), outcome(false));
        println!(
            "offset {offset:?}: registered: completed {} brick {:?} m in {:?} s; configured: completed {} brick {:?} m",
            with.completed,
            with.brick_error_m,
            with.task_time_s,
            without.completed,
            without.brick_error_m
        );
        assert!(
            with.completed && with.brick_error_m.unwrap() <= tolerance,
            "{with:?}"
        );
        assert!(
            !without.completed || without.brick_error_m.unwrap() > tolerance,
            "{without:?}"
        );
    }
}
