//! The virtual world registered to the site: `vcrd run --sim` on a site whose bricks lie off
//! the configured places, with a brick the configuration does not know and changes during the
//! run; the world the daemon ends with against the simulator's truth, each change named within
//! a second, the recording read back with the mcap crate. And a real sensor's side on
//! `depth.listen`: its world taken, bad datagrams named, the world kept and marked stale when
//! it stops.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::net::UdpSocket;
use std::process::Command;

use depth::fit::pose_error;
use foxglove::messages::{PointCloud, SceneUpdate};
use record::replay::Recording;
use record::{WorldMsg, topics};

/// Brick 1 lies 42 mm and 3° off its configured place; brick 2 moves at 6 s; brick 3, which
/// only the site has, goes at 9 s. The machine holds still (a moving one hides bricks from the
/// sensor for a while, which would measure the demo's motion, not the registration).
const SITE: &str = r#"
[input]
kind = "script"
script = "SCRIPT"

[scene]
bricks = [[1.2, 0.0, 0.0, 1.5708], [0.9, 0.0, -0.6, 0.5]]

[site]
brick_offsets = [[0.04, 0.0, -0.015, 0.05]]
unknown_bricks = [[0.7, 0.0, -1.0, 0.3]]
changes = [{ at_s = 6.0, brick = 2, to = [0.95, 0.0, -0.55, 0.6] }, { at_s = 9.0, brick = 3 }]
"#;

fn change_at(changes: &[serde_json::Value], starts: &str) -> Option<f64> {
    changes
        .iter()
        .find(|c| c[1].as_str().unwrap().starts_with(starts))
        .map(|c| c[0].as_f64().unwrap())
}

/// `vcrd run --sim` with `config` and `args`, without a display: its summary.
fn sim_run(config: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "run",
            "--sim",
            "--no-live",
            "--config",
            config.to_str().unwrap(),
        ])
        .args(args)
        .env_remove("DISPLAY")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_world_follows_a_site_that_differs_from_its_configuration() {
    let _one = support::one_at_a_time();
    let dir = support::scratch("world-follow");
    let (config, file) = (dir.join("vcrd.toml"), dir.join("world.mcap"));
    let script = dir.join("still.toml");
    std::fs::write(
        &script,
        "[[step]]\nat_s = 0.0\nrates = [0.0, 0.0, 0.0, 0.0, 0.0]\ndeadman = false\n\n\
         [[step]]\nat_s = 60.0\nrates = [0.0, 0.0, 0.0, 0.0, 0.0]\ndeadman = false\n",
    )
    .unwrap();
    std::fs::write(&config, SITE.replace("SCRIPT", script.to_str().unwrap())).unwrap();
    let run = sim_run(
        &config,
        &[
            "--no-video",
            "--duration",
            "11",
            "--record",
            file.to_str().unwrap(),
        ],
    );
    let world = &run["world"];
    let changes = world["changes"].as_array().unwrap();
    println!("changes: {changes:?}\nsensor: {}", world["sensor"]);
    assert!(
        change_at(changes, "brick 1 moved 4").is_some_and(|t| t < 3.0),
        "{changes:?}"
    );
    assert!(
        change_at(changes, "brick 3 added").is_some_and(|t| t < 3.0),
        "{changes:?}"
    );
    // Each scheduled change named within a second of it: the link's 250 ms, a frame's wait
    // (200 ms at most) and the registration.
    let moved = change_at(changes, "brick 2 moved").expect("brick 2's move");
    let removed = change_at(changes, "brick 3 removed").expect("brick 3's removal");
    println!(
        "shown {:.2} s and {:.2} s after the change",
        moved - 6.0,
        removed - 9.0
    );
    assert!(
        (6.0..7.0).contains(&moved) && (9.0..10.0).contains(&removed),
        "{changes:?}"
    );
    assert_eq!(changes.len(), 4, "no change but the site's: {changes:?}");
    // The world at the end against the simulator's truth.
    let truth = [[1.24, 0.0, -0.015, 1.6208], [0.95, 0.0, -0.55, 0.6]];
    let objects = world["objects"].as_array().unwrap();
    for (o, t) in objects.iter().zip(&truth) {
        assert_eq!(o["state"], "registered", "{o}");
        let pose: [f64; 4] = serde_json::from_value(o["pose"].clone()).unwrap();
        let (d, turn) = pose_error(&pose, t);
        println!(
            "brick {}: {:.1} mm, {:.2}° from the truth",
            o["id"],
            d * 1e3,
            turn.to_degrees()
        );
        assert!(d < 0.005 && turn < 1f64.to_radians(), "{o}");
    }
    assert_eq!(objects[2]["state"], "removed");
    assert_eq!(world["stale"], false);
    assert!(
        run["cpu_percent"]["vcr-depth-sim"].as_f64().is_some(),
        "{}",
        run["cpu_percent"]
    );

    let rec = Recording::from_bytes(&std::fs::read(&file).unwrap()).unwrap();
    let clouds = rec.protobuf::<PointCloud>(topics::DEPTH_POINTS);
    assert!(clouds.len() > 10, "{} clouds", clouds.len());
    let c = &clouds.last().unwrap().1;
    assert_eq!(
        (c.point_stride, c.frame_id.as_str(), c.fields.len()),
        (12, "real/base_link", 3)
    );
    assert!(c.data.len() / 12 > 2000, "{} points", c.data.len() / 12);
    let scenes = rec.protobuf::<SceneUpdate>(topics::WORLD_OBJECTS);
    let last = &scenes.last().unwrap().1;
    let registered = last.entities.iter().find(|e| e.id == "registered").unwrap();
    assert_eq!(registered.cubes.len(), 2, "bricks 1 and 2 at the end");
    let figures = rec.json::<WorldMsg>(topics::WORLD_REGISTRATION);
    assert!(
        figures
            .iter()
            .any(|(_, m)| m.changes.iter().any(|c| c.starts_with("brick 2 moved")))
    );
    // The truth of every brick is in the recording beside the registered world.
    let truth = rec.json::<record::TruthBrickMsg>(topics::TRUTH_BRICK);
    assert_eq!(
        truth.last().unwrap().1.bricks.len(),
        2,
        "brick 3 gone from the site"
    );
}

#[test]
fn a_real_sensors_world_is_taken_bad_datagrams_named_and_a_silent_sensor_leaves_it_stale() {
    let _one = support::one_at_a_time();
    let dir = support::scratch("world-listen");
    let config = dir.join("vcrd.toml");
    let port = vcr_tests::free_udp_port();
    std::fs::write(
        &config,
        format!(
            "[scene]\nbricks = [[1.2, 0.0, 0.0, 1.5]]\n[site]\nbrick_offsets = []\n[depth]\nlisten = \"127.0.0.1:{port}\"\n"
        ),
    )
    .unwrap();
    let daemon = support::Daemon::sim_with_config(&config, &["--duration", "5"]);
    daemon.wait_running(1.0);
    let sensor = UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = ("127.0.0.1", port);
    // The sensor's side: brick 1 found 30 mm off, then nonsense.
    let mut world =
        depth::world::WorldModel::configured(&[[1.2, 0.0, 0.0, 1.5]], Default::default());
    let mut obs = depth::register::Observation::default();
    let fit = depth::fit::BrickFit {
        pose: [1.23, 0.0, 0.0, 1.5],
        residual_m: 0.002,
        inliers: 500,
        iterations: 3,
    };
    obs.known
        .push((1, depth::register::Sighting::Fitted { fit }));
    // Two frames that agree: a move.
    let mut changes = world.apply(&obs);
    changes.extend(world.apply(&obs));
    let m = depth::message::WorldMessage::of(&world, 1, 0, &changes, Default::default());
    sensor.send_to(&depth::message::encode(&m), to).unwrap();
    sensor.send_to(b"VCRW\x01 cut short", to).unwrap();
    sensor.send_to(&[0u8; 40], to).unwrap();
    let run = daemon.finished();
    let w = &run["world"];
    println!("{w}");
    assert_eq!(w["messages"], 1, "{w}");
    assert_eq!(w["rejected"], 2, "{w}");
    assert!(w["last_error"].as_str().unwrap().contains("depth"), "{w}");
    assert_eq!(w["stale"], true, "{w}");
    assert_eq!(w["changes"][0][1], "brick 1 moved 30 mm");
    let pose: [f64; 4] = serde_json::from_value(w["objects"][0]["pose"].clone()).unwrap();
    assert!(
        (pose[0] - 1.23).abs() < 1e-3,
        "the last good world kept: {pose:?}"
    );
}

/// Where the uplink's estimate is narrow, the depth image takes its part of it with the
/// cameras: its datagrams are numbered with theirs and reported by the station, it sends the
/// share of its images its part carries, and every frame's world message still goes.
#[test]
fn under_a_narrow_estimate_the_depth_sends_fewer_images_and_every_world_message() {
    if !vcr_tests::graphics() {
        return;
    }
    let _one = support::one_at_a_time();
    let dir = support::scratch("world-rate");
    let config = dir.join("vcrd.toml");
    // At most 400 kbit/s for two cameras and the depth, whose images need about 300.
    std::fs::write(
        &config,
        "[video.rate_control]\nstart_kbit_s = 400.0\nmin_kbit_s = 150.0\nmax_kbit_s = 400.0\n",
    )
    .unwrap();
    let run = sim_run(&config, &["--no-record", "--no-window", "--duration", "6"]);
    let world = &run["world"];
    let sensor = &world["sensor"];
    let frames = sensor["frames"].as_u64().unwrap();
    let skipped = sensor["images_skipped"].as_u64().unwrap();
    println!("world {world}");
    assert!(frames >= 15, "{sensor}");
    // Its third of 400 kbit/s carries under half of what the images need.
    assert!(
        skipped * 3 >= frames && skipped < frames,
        "{skipped} of {frames} images skipped"
    );
    assert!(
        world["messages"].as_u64().unwrap() * 10 >= frames * 8,
        "a world message with every frame: {world}"
    );
    // The images that went were numbered, arrived authenticated and were reported.
    assert!(world["numbered"].as_u64().unwrap() > 0, "{world}");
    assert_eq!(world["rejected"], 0, "{world}");
    let rate = &run["sim_link"]["rate_control"];
    assert!(rate["stats"]["acked"].as_u64().unwrap() > 0, "{rate}");
    let trace = rate["trace"].as_array().unwrap();
    let last = trace.last().unwrap();
    assert!(
        last["depth_image_share"].as_f64().unwrap() < 0.7
            && last["depth_kbit_s"].as_f64().unwrap() > 100.0,
        "{last}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
