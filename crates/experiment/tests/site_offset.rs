//! The paper's task on a site whose brick lies off the configured place, in lockstep: with the
//! virtual world registered to the site from depth the brick is placed within the scenario's
//! tolerance; without, the run misses (or the grasp fails), and says so. And the station's
//! default task, there and back again, each trip planned on the brick as the site shows it.

#![allow(clippy::unwrap_used, clippy::expect_used)]
#![allow(clippy::float_cmp)] // the trips' ends are copied, not computed, where compared exactly

use experiment::lockstep::{SiteRun, TaskRun, run_task};

fn paper_task() -> control::scenario::Scenario {
    control::scenario::Scenario::from_toml_str(assets::PAPER_TASK).unwrap()
}

#[test]
fn an_offset_brick_is_placed_with_registration_and_missed_without() {
    let robot = kinematics::Robot::builtin().unwrap();
    let scenario = paper_task();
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
                    trips: 1,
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

#[test]
fn the_task_there_and_back_places_the_brick_each_way_on_the_registered_world() {
    let robot = kinematics::Robot::builtin().unwrap();
    let scenario = paper_task();
    let tolerance = scenario.tolerances.brick_error_m;
    let out = run_task(
        &robot,
        &scenario,
        &TaskRun {
            predictor: true,
            limit_s: 240.0,
            trips: 2,
            site: Some(SiteRun {
                offset: [0.0, 0.0, 0.04, 0.05],
                registered: true,
            }),
        },
    )
    .unwrap();
    println!("{:#?}", out.trips);
    assert!(out.completed, "{out:?}");
    let [there, back] = &out.trips[..] else {
        panic!("two trips: {:?}", out.trips)
    };
    // Out from where the site has the brick (40 mm off the configured place), to the spot...
    assert!((there.from_m[2] - 0.04).abs() < 0.01, "{there:?}");
    assert_eq!(there.to_m, scenario.place_m);
    // ...judged on the registered world once at rest, then back to where it was found,
    // judged on the site's truth.
    assert!(there.brick_error_m.unwrap() <= tolerance, "{there:?}");
    assert_eq!(back.to_m, there.from_m);
    assert!(out.brick_error_m.unwrap() <= tolerance, "{out:?}");
}

#[test]
fn the_lockstep_run_goes_through_the_scenarios_radio() {
    let robot = kinematics::Robot::builtin().unwrap();
    let run = TaskRun {
        predictor: true,
        limit_s: 60.0,
        trips: 1,
        site: None,
    };
    let radio = |kbit_s: f64| wire::radio::RadioConfig {
        kbit_s,
        queue_ms: 500.0,
        changes: Vec::new(),
    };
    // A 4 Mbit/s uplink carries the telemetry as if there were none: the task as without.
    let mut wide = paper_task();
    wide.link.radio.from_machine = radio(4000.0);
    let out = run_task(&robot, &wide, &run).unwrap();
    assert!(out.completed, "{out:?}");
    assert_eq!(out.telemetry_radio_dropped, 0);
    // 20 kbit/s cannot carry it: its queue fills and drops what it cannot hold.
    let mut narrow = paper_task();
    narrow.link.radio.from_machine = radio(20.0);
    let out = run_task(&robot, &narrow, &run).unwrap();
    println!(
        "20 kbit/s: completed {}, {} telemetry messages dropped at the radio",
        out.completed, out.telemetry_radio_dropped
    );
    assert!(out.telemetry_radio_dropped > 100, "{out:?}");
}
