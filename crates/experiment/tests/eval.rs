//! The predictor's evaluation in process (`vcrd eval-predictor` runs the same): the daemon's
//! control core and the simulated robot in lockstep on simulated time, so the figures are the
//! same on every run and on any machine.

#![allow(clippy::unwrap_used)]

use experiment::eval::EvalOptions;
use kinematics::Robot;
use plant::PlantKind;

/// `vcrd eval-predictor`'s defaults, as JSON.
fn defaults() -> EvalOptions {
    EvalOptions {
        json: true,
        duration_s: 30.0,
        delays_ms: vec![0.0, 100.0, 250.0, 500.0, 1000.0],
        loss: 0.05,
        loss_burst_ms: 0.0,
        mismatch: 0.15,
        seed: 7,
        plant: PlantKind::Nominal,
        synchronized_clocks: false,
    }
}

fn eval(options: EvalOptions) -> serde_json::Value {
    let text = experiment::eval::run(&Robot::builtin().unwrap(), &options).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The aims for the nominal machine 15 % off its model, with the robot's clock offset
/// estimated from the exchanges (no synchronized clocks): at most 2 mm RMS at 250 ms one way
/// and 3 mm at 1000 ms, after convergence. Simulated time, so the figures are the same on
/// every run; the least-round-trip offset this replaced gave 4.4 and 5.1 mm.
#[test]
fn eval_predictor_meets_its_aims_with_the_clock_offset_estimated() {
    let v = eval(EvalOptions {
        delays_ms: vec![250.0, 1000.0],
        ..defaults()
    });
    let rows = v.as_array().unwrap();
    for (delay, aim) in [(250.0, 2.0), (1000.0, 3.0)] {
        let row = rows
            .iter()
            .find(|r| r["one_way_delay_ms"] == delay && r["adaptive"] == true)
            .unwrap();
        assert_eq!(row["clock"], "estimated");
        let rms = row["predicted_rms_mm"].as_f64().unwrap();
        assert!(rms <= aim, "{rms} mm at {delay} ms, aim {aim} mm");
    }
}

/// Against the detailed machine (a structure the predictor's model does not have), learning
/// it online beats the nominal model, and with no delay the prediction is never worse than
/// the latest telemetry, learning or not.
#[test]
fn eval_predictor_learns_the_detailed_machine_and_at_zero_delay_beats_the_telemetry() {
    let v = eval(EvalOptions {
        plant: PlantKind::Detailed,
        duration_s: 10.0,
        delays_ms: vec![0.0, 250.0],
        ..defaults()
    });
    let rows = v.as_array().unwrap();
    let row = |delay: f64, adaptive: bool| {
        rows.iter()
            .find(|r| r["one_way_delay_ms"] == delay && r["adaptive"] == adaptive)
            .unwrap_or_else(|| panic!("no row for {delay} ms, adaptive {adaptive}: {v}"))
    };
    let mm = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    assert!(rows.iter().all(|r| r["plant"] == "detailed"));
    for adaptive in [true, false] {
        let r = row(0.0, adaptive);
        assert!(
            mm(r, "predicted_rms_mm") <= mm(r, "delayed_rms_mm"),
            "at 0 ms, adaptive {adaptive}: {r}"
        );
    }
    let (learnt, nominal) = (row(250.0, true), row(250.0, false));
    assert!(
        mm(learnt, "predicted_rms_mm") < 0.9 * mm(nominal, "predicted_rms_mm"),
        "{learnt} vs {nominal}"
    );
}

/// With the clocks synchronized (the offset known), the predictor's own uncertainty, scored
/// against telemetry alone, agrees with its error against the simulator's truth.
#[test]
fn eval_predictor_uncertainty_agrees_with_the_error_against_truth() {
    let v = eval(EvalOptions {
        plant: PlantKind::Detailed,
        synchronized_clocks: true,
        duration_s: 10.0,
        delays_ms: vec![250.0],
        ..defaults()
    });
    for r in v.as_array().unwrap() {
        assert_eq!(r["clock"], "synchronized");
        let rms = r["predicted_rms_mm"].as_f64().unwrap();
        let said = r["uncertainty_mm"].as_f64().unwrap();
        assert!(
            (0.6 * rms..=1.6 * rms).contains(&said),
            "uncertainty {said} mm against an error of {rms} mm: {r}"
        );
    }
}

/// Losses in bursts (Gilbert–Elliott: 2 % of the messages, in bursts of 30 ms on average)
/// against the same share lost one by one, at 250 ms one way: the predictor's error under
/// each, printed; under bursts it still beats the latest telemetry tenfold.
#[test]
fn eval_predictor_under_bursty_loss_against_random_loss_at_the_same_rate() {
    let at = |burst_ms: f64| {
        let v = eval(EvalOptions {
            delays_ms: vec![250.0],
            loss: 0.02,
            loss_burst_ms: burst_ms,
            duration_s: 20.0,
            ..defaults()
        });
        let row = v
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["adaptive"] == true)
            .unwrap()
            .clone();
        (
            row["predicted_rms_mm"].as_f64().unwrap(),
            row["delayed_rms_mm"].as_f64().unwrap(),
        )
    };
    let (random_mm, random_delayed_mm) = at(0.0);
    let (bursty_mm, bursty_delayed_mm) = at(30.0);
    eprintln!(
        "250 ms one way, 2 % loss: predicted RMS {random_mm:.2} mm one by one, {bursty_mm:.2} mm in 30 ms bursts (latest telemetry {random_delayed_mm:.1} / {bursty_delayed_mm:.1} mm)"
    );
    assert!(
        bursty_delayed_mm > 10.0 * bursty_mm,
        "{bursty_mm} vs {bursty_delayed_mm}"
    );
}
