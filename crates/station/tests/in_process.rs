//! The station started in process, as `vcrd run --sim` starts it but without the binary: the
//! simulated robot over its delayed link, driven by the demo operator, judged by its summary.

use config::{Config, InputKind, TransportKind};
use station::{RunOptions, StationError};

/// The simulated robot, and nothing that needs a display, a GPU, a disk or a port.
fn headless_sim() -> Config {
    let mut c = Config::default();
    c.link.transport = TransportKind::Sim;
    c.window.enabled = false;
    c.video.enabled = false;
    c.depth.enabled = false;
    c.record.enabled = false;
    c.live.enabled = false;
    c.metrics.enabled = false;
    c
}

#[test]
fn a_station_runs_the_simulated_robot_in_process_and_stops_it() {
    let summary = station::run(
        headless_sim(),
        RunOptions {
            duration_s: Some(4.0),
            ..Default::default()
        },
    )
    .unwrap();
    // Four seconds over a 250 ms link: commands went out, telemetry came back, the predictor
    // was scored against the simulator's truth, and the machine was never lost.
    assert!(summary.ticks > 0, "{summary:?}");
    assert!(summary.commands_sent > 0, "{summary:?}");
    assert!(summary.telemetry_received > 0, "{summary:?}");
    assert!(summary.prediction_error_mm.is_some(), "{summary:?}");
    assert_eq!(summary.robot_lost, None);
    assert!(summary.cpu_percent.contains_key("vcr-control"));
    assert!(summary.display.is_none() && summary.recording.is_none());
}

#[test]
fn a_script_that_is_not_there_is_named_with_its_cause() {
    let mut c = headless_sim();
    c.input.kind = InputKind::Script;
    c.input.script = "/nonexistent/operator.toml".into();
    let Err(e) = station::run(c, RunOptions::default()) else {
        panic!("a missing script started a run");
    };
    assert_eq!(e.to_string(), "reading /nonexistent/operator.toml");
    let StationError::Step { source, .. } = &e else {
        panic!("{e:?}");
    };
    let io = source.downcast_ref::<std::io::Error>().unwrap();
    assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
}
