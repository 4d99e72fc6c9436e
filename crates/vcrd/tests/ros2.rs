//! The daemon in the ROS 2 graph, checked by an independent DDS implementation: Eclipse
//! Cyclone DDS's Python binding (`tests/clients/ros2_peer.py`) subscribes with the ROS 2 type
//! names, decodes joint states, `/tf`, the robot description and diagnostics, and publishes a
//! Twist and an e-stop; three daemons on one domain are all seen. Each test has its own domain
//! id; discovery is DDS's own multicast on this host's interfaces.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use support::Daemon;

fn peer(python: &str, args: &[&str]) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/clients/ros2_peer.py");
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "the ROS 2 peer failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn daemon(dir: &std::path::Path, name: &str, config: &str) -> Daemon {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, config).unwrap();
    Daemon::with_config(&path)
}

#[test]
fn the_machine_is_in_the_ros_graph_and_a_twist_from_it_drives_the_machine() {
    let _one = support::one_at_a_time();
    let Some(python) = support::python_with("cyclonedds.domain", "cyclonedds") else {
        return;
    };
    let dir = support::scratch("ros2-one");
    let d = daemon(
        &dir,
        "vcrd",
        "[input]\nkind = \"ros2\"\n[ros2]\nenabled = true\ndomain_id = 61\n",
    );
    d.wait_running(1.0);
    let report = peer(
        &python,
        &[
            "--domain",
            "61",
            "--namespaces",
            "vcr_lab_1",
            "--seconds",
            "2",
            "--drive",
            "--estop",
        ],
    );
    let m = &report["machines"]["vcr_lab_1"];

    // Joint states carry the URDF's joints, read from robot_description by a plain XML
    // parser: every joint but the mimic ones, and nothing else.
    let names: BTreeSet<&str> = m["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    let urdf: BTreeSet<&str> = m["urdf_joints"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, mimic)| !mimic.as_bool().unwrap())
        .map(|(n, _)| n.as_str())
        .collect();
    assert_eq!(names, urdf, "{m}");
    assert!(names.contains("gripper_joint") && !names.contains("lower_gripper_joint"));

    // /tf holds each machine's links in the URDF's tree, under its own prefix.
    let parents: BTreeMap<&str, &str> = m["parents"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(c, p)| (c.as_str(), p.as_str().unwrap()))
        .collect();
    let urdf_parents = m["urdf_parents"].as_object().unwrap();
    for which in ["virtual", "predicted", "real"] {
        let prefix = format!("vcr_lab_1/{which}/");
        assert_eq!(parents[format!("{prefix}base_link").as_str()], "world");
        for link in [
            "swing",
            "boom",
            "arm",
            "upper_gripper",
            "fixed_plate",
            "lower_tip",
        ] {
            let want = format!("{prefix}{}", urdf_parents[link].as_str().unwrap());
            assert_eq!(parents[format!("{prefix}{link}").as_str()], want, "{link}");
        }
    }
    for which in ["real", "virtual", "predicted"] {
        assert!(m["rates_hz"][which].as_f64().unwrap() > 0.0, "{m}");
    }
    for what in ["link", "safety", "control loop", "recorder"] {
        assert!(
            m["diagnostics"][format!("vcrd/vcr_lab_1: {what}")].is_object(),
            "{what}: {m}"
        );
    }

    // A Twist upward (after a zero one, which releases the deadman) moved the machine, and
    // the e-stop topic latched its e-stop.
    let moved = report["boom_moved_rad"].as_f64().unwrap();
    assert!(moved.abs() > 0.02, "the boom moved {moved} rad");
    assert_eq!(report["safety_after_estop"]["message"], "E-STOP latched");
    assert_eq!(report["safety_after_estop"]["level"], 2);

    let summary = d.interrupt();
    let ros = &summary["ros2"];
    assert!(ros["inputs"].as_u64().unwrap() > 50, "{ros}");
    assert_eq!(summary["bad_inputs"], 0, "every ROS input was a valid one");
    assert!(ros["published"].as_u64().unwrap() > 100, "{ros}");
}

#[test]
fn three_daemons_on_one_domain_are_all_seen_by_one_subscriber() {
    let _one = support::one_at_a_time();
    let Some(python) = support::python_with("cyclonedds.domain", "cyclonedds") else {
        return;
    };
    let dir = support::scratch("ros2-three");
    // Three debug-built daemons share two cores: each runs at 100 Hz.
    let daemons: Vec<Daemon> = ["m1", "m2", "m3"]
        .iter()
        .map(|ns| {
            daemon(
                &dir,
                ns,
                &format!(
                    "[control]\nrate_hz = 100.0\n[ros2]\nenabled = true\ndomain_id = 62\nnamespace = \"{ns}\"\n"
                ),
            )
        })
        .collect();
    for d in &daemons {
        d.wait_running(0.5);
    }
    let report = peer(
        &python,
        &[
            "--domain",
            "62",
            "--namespaces",
            "m1,m2,m3",
            "--seconds",
            "1",
        ],
    );
    for ns in ["m1", "m2", "m3"] {
        let m = &report["machines"][ns];
        assert!(
            m["joint_names"].as_array().is_some_and(|n| !n.is_empty()),
            "{ns}: {m}"
        );
        assert!(
            m["frames"]
                .as_array()
                .unwrap()
                .iter()
                .any(|f| f == &format!("{ns}/real/upper_tip")),
            "{ns}: {m}"
        );
    }
}
