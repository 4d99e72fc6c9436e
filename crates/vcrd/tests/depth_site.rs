//! `vcrd depth-site` beside a real depth camera: an independent DDS implementation (Eclipse
//! Cyclone DDS's Python binding, `tests/clients/depth_camera.py`) plays the camera's ROS 2
//! driver (its depth, calibration and pose on `/tf_static`) and the machine's joint states; the
//! site lies 40 mm and 3° off the configuration; the registered world goes sealed to a daemon
//! listening for a real sensor, which follows it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::process::{Command, Stdio};

use depth::raster::SiteModel;
use depth::sensor::DepthSensor;
use kinematics::Robot;

const CONFIGURED: [f64; 4] = [0.9, 0.0, -0.6, 0.5];
/// Where the site has the brick: 40 mm along x, 3° turned.
const TRUTH: [f64; 4] = [0.94, 0.0, -0.6, 0.5524];

/// The site's depth as the camera sees it, in uint16 millimetres (0: no return).
fn site_depth_mm(robot: &Robot, sensor: &DepthSensor) -> Vec<u8> {
    let model = SiteModel::generated(robot.clone());
    let depth_m = model.depth(sensor, &robot.home(), &[TRUTH]);
    depth_m
        .iter()
        .flat_map(|z| {
            let mm = if z.is_finite() {
                (f64::from(*z) * 1e3).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            };
            mm.to_le_bytes()
        })
        .collect()
}

fn comma(v: [f64; 3]) -> String {
    v.map(|x| x.to_string()).join(",")
}

#[test]
fn a_cameras_ros2_depth_is_registered_at_the_site_and_the_daemon_follows_it() {
    let _one = support::one_at_a_time();
    let Some(python) = support::python_with("cyclonedds.domain", "cyclonedds") else {
        return;
    };
    let dir = support::scratch("depth-site-follow");
    let robot = Robot::builtin().unwrap();
    let sensor = DepthSensor::default();
    let i = sensor.intrinsics;
    std::fs::write(dir.join("depth.u16"), site_depth_mm(&robot, &sensor)).unwrap();
    std::fs::write(dir.join("link.key"), "5c".repeat(32)).unwrap();
    let port = vcr_tests::free_udp_port();
    let config = dir.join("vcrd.toml");
    std::fs::write(
        &config,
        format!(
            "[link]\nkey_file = {key:?}\n[ros2]\ndomain_id = 64\n[scene]\nbricks = [{CONFIGURED:?}]\n[site]\nbrick_offsets = []\n\
             [depth]\nlisten = \"127.0.0.1:{port}\"\n[depth.site]\nto = \"127.0.0.1:{port}\"\n",
            key = dir.join("link.key").to_str().unwrap(),
        ),
    )
    .unwrap();
    let daemon = support::Daemon::sim_with_config(&config, &[]);
    daemon.wait_running(1.0);
    let site = support::Daemon::start(&["depth-site", "--config", config.to_str().unwrap()]);

    let joints: serde_json::Map<String, serde_json::Value> =
        kinematics::urdf::joint_positions(&robot, &robot.home())
            .into_iter()
            .map(|(n, p)| (n, p.into()))
            .collect();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/clients/depth_camera.py");
    let mut camera = Command::new(&python)
        .arg(script)
        .args(["--domain", "64", "--depth"])
        .arg(dir.join("depth.u16"))
        .args(["--width", &i.width_px.to_string()])
        .args(["--height", &i.height_px.to_string()])
        .args([
            "--k",
            &format!("{},{},{},{}", i.fx_px, i.fy_px, i.cx_px, i.cy_px),
        ])
        .args(["--joints", &serde_json::Value::Object(joints).to_string()])
        .args(["--seconds", "120", "--colour-at", "3"])
        .args([
            "--eye",
            &comma(sensor.eye_m),
            "--target",
            &comma(sensor.target_m),
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();

    // The change is named where it is found and where the operator is.
    let found = site.wait_for("the site's change at the sensor", |l| {
        l.contains("the site: brick 1 moved").then(|| l.to_owned())
    });
    daemon.wait_for("the site's change at the daemon", |l| {
        l.contains("the site: brick 1 moved").then_some(())
    });
    println!("{found}");
    let _ = camera.kill();
    let _ = camera.wait();
    let at_site = site.interrupt();
    let run = daemon.interrupt();
    println!("{at_site}");
    let s = &at_site["depth_site"];
    assert!(s["frames"].as_u64().unwrap() >= 2, "{s}");
    assert_eq!(
        s["bad_images"], 1,
        "the colour frame on the depth topic: {s}"
    );
    assert!(
        at_site["sent"]["datagrams"].as_u64().unwrap() > 2,
        "{at_site}"
    );
    assert_eq!(at_site["sent"]["send_errors"], 0, "{at_site}");
    // The camera's pose, chained through its driver's frames on /tf_static, is the one
    // configured.
    let said = s["extrinsics"].as_str().unwrap();
    assert!(
        said.starts_with("/tf_static base_link → depth_optical_frame agrees"),
        "{said}"
    );
    assert_eq!(s["wrong_extrinsics"], 0, "{s}");

    let w = &run["world"];
    println!("{w}");
    assert!(w["messages"].as_u64().unwrap() >= 2, "{w}");
    assert_eq!(
        w["rejected"], 0,
        "every datagram sealed with the link's key: {w}"
    );
    let pose: [f64; 4] = serde_json::from_value(w["objects"][0]["pose"].clone()).unwrap();
    let off_mm = ((pose[0] - TRUTH[0]).powi(2) + (pose[2] - TRUTH[2]).powi(2)).sqrt() * 1e3;
    let off_deg = (pose[3] - TRUTH[3]).to_degrees().abs();
    println!("the daemon's brick 1 is {off_mm:.2} mm, {off_deg:.2}° from the site's");
    assert!(off_mm < 3.0 && off_deg < 0.5, "{pose:?} against {TRUTH:?}");
}
