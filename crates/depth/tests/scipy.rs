//! The brick fit against an independent one: the same depth frame's points fitted by SciPy's
//! least squares (`clients/fit_box.py`, written from the cuboid's signed distance, not from
//! this crate's code), both against the simulator's truth and against each other.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write as _;
use std::process::{Command, Stdio};

use depth::fit::{FitParams, fit_brick, pose_error};
use depth::raster::SiteModel;
use depth::sensor::DepthSensor;
use kinematics::MachineJoints;
use rand::SeedableRng as _;

#[test]
fn scipy_fits_the_same_points_to_the_same_brick() {
    let Some(python) = vcr_tests::python_with("scipy", "scipy") else {
        return;
    };
    let robot = kinematics::Robot::builtin().unwrap();
    let q = MachineJoints {
        swing_rad: -1.2,
        ..robot.home()
    };
    let model = SiteModel::generated(robot);
    let sensor = DepthSensor::default();
    let truth = [1.235, 0.0, -0.02, 1.62];
    let mut depth_m = model.depth(&sensor, &q, &[truth]);
    sensor.measure(&mut depth_m, &mut rand::rngs::StdRng::seed_from_u64(11));
    let image = depth::image::DepthImage {
        width: 320,
        height: 240,
        capture_us: 0,
        depth_m,
    };
    // The brick's neighbourhood: its returns and the surface's around it.
    let points: Vec<nalgebra::Point3<f64>> = image
        .points(&sensor.intrinsics, &sensor.base_from_sensor())
        .into_iter()
        .map(|(_, p)| p)
        .filter(|p| (p.x - truth[0]).hypot(p.z - truth[2]) < 0.2 && p.y < 0.2)
        .collect();
    let seed = [1.2, 0.0, 0.0, core::f64::consts::FRAC_PI_2];
    let distance = (sensor.base_from_sensor().translation.vector
        - nalgebra::Vector3::new(1.2, 0.0, 0.0))
    .norm();
    let huber_m = (2.0 * sensor.sigma_m(distance)).max(0.005);
    let size = model.brick_size_m();
    let ours = fit_brick(
        &points,
        size,
        seed,
        &FitParams {
            huber_m,
            surface: true,
            ..FitParams::default()
        },
    );

    let job = serde_json::json!({
        "points": points.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "seed": seed,
        "size_m": size,
        "huber_m": huber_m,
        "compare": ours.pose,
    });
    let mut child = Command::new(python)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/clients/fit_box.py"
        ))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(job.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (cost_theirs, cost_ours) = (
        theirs["cost"].as_f64().unwrap(),
        theirs["compare_cost"].as_f64().unwrap(),
    );
    let theirs: [f64; 4] = serde_json::from_value(theirs["pose"].clone()).unwrap();

    let (d_ours, t_ours) = pose_error(&ours.pose, &truth);
    let (d_theirs, t_theirs) = pose_error(&theirs, &truth);
    let (d, t) = pose_error(&ours.pose, &theirs);
    println!(
        "{} points at {distance:.2} m, {} iterations: ours {:.2} mm {:.2}°, SciPy's {:.2} mm {:.2}° from the truth; {:.2} mm {:.2}° apart",
        points.len(),
        ours.iterations,
        d_ours * 1e3,
        t_ours.to_degrees(),
        d_theirs * 1e3,
        t_theirs.to_degrees(),
        d * 1e3,
        t.to_degrees()
    );
    assert!(
        d_theirs < 0.005 && t_theirs < 1f64.to_radians(),
        "SciPy's fit: {theirs:?}"
    );
    println!("Huber cost (SciPy's measure): ours {cost_ours:.2}, SciPy's {cost_theirs:.2}");
    // The objective is flat in yaw with one frame's noise at this distance: the two minima lie
    // within a few millimetres and a degree, and ours costs no more than 3 % above SciPy's.
    assert!(
        d < 0.003 && t < 1f64.to_radians(),
        "ours {:?}, SciPy's {theirs:?}",
        ours.pose
    );
    assert!(
        cost_ours <= 1.03 * cost_theirs,
        "ours {cost_ours}, SciPy's {cost_theirs}"
    );
}
