//! Recordings read back with the mcap crate, channel by channel; a killed daemon's file; paths
//! that cannot be recorded to; `vcrd replay`.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use foxglove::messages::{FrameTransforms, JointStates, Log, SceneUpdate};
use record::replay::Recording;
use record::{CommandMsg, ContactsMsg, JointStatesTopic, TelemetryMsg, parse_hex, topics};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vcrd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn vcrd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(args)
        .output()
        .unwrap()
}

/// A four-second simulated session with this configuration, recorded to `file`; its run
/// summary.
fn record_session(dir: &Path, file: &Path, config_text: &str) -> serde_json::Value {
    run_session(dir, file, config_text, &["--no-video", "--duration", "4"])
}

/// A simulated session with this configuration and `args`, recorded to `file`; its summary.
fn run_session(dir: &Path, file: &Path, config_text: &str, args: &[&str]) -> serde_json::Value {
    let _one = support::one_at_a_time();
    let config = dir.join("vcrd.toml");
    std::fs::write(&config, config_text).unwrap();
    let mut all = vec!["run", "--sim", "--no-live", "--config"];
    all.extend([config.to_str().unwrap(), "--record", file.to_str().unwrap()]);
    all.extend_from_slice(args);
    let out = vcrd(&all);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_session_is_recorded_on_every_channel_with_complete_schemas() {
    let dir = scratch("record");
    let file = dir.join("session.mcap");
    let run = record_session(
        &dir,
        &file,
        "[scene]\nbricks = [[0.9, 0.0, 0.3, 0.2]]\n[site]\nbrick_offsets = []\n",
    );
    let bytes = std::fs::read(&file).unwrap();

    // The mcap crate's own reader: a summary with chunk indexes, zstd chunks, every message.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    assert!(!summary.chunk_indexes.is_empty());
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    let stats = summary.stats.as_ref().expect("statistics");
    let mut streamed = 0u64;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        m.unwrap();
        streamed += 1;
    }
    assert_eq!(streamed, stats.message_count);

    let rec = Recording::from_bytes(&bytes).unwrap();
    assert!(rec.complete && rec.truncated.is_none());
    // Every channel has its schema: protobuf ones a descriptor set, JSON ones a JSON Schema.
    for c in rec.channels.values() {
        assert!(!c.schema.is_empty(), "{} has no schema", c.topic);
        match c.message_encoding.as_str() {
            "protobuf" => assert_eq!(c.schema_encoding, "protobuf", "{}", c.topic),
            "json" => {
                assert_eq!(c.schema_encoding, "jsonschema", "{}", c.topic);
                let s: serde_json::Value = serde_json::from_slice(&c.schema).unwrap();
                assert!(s["properties"].is_object(), "{}: {s}", c.topic);
            }
            other => panic!("{}: encoding {other}", c.topic),
        }
    }
    let schema_of = |topic: &str| {
        rec.channels
            .values()
            .find(|c| c.topic == topic)
            .map(|c| c.schema_name.clone())
            .unwrap_or_else(|| panic!("no channel {topic}"))
    };
    assert_eq!(schema_of(topics::TF), "foxglove.FrameTransforms");
    assert_eq!(schema_of(topics::SCENE_ROBOT), "foxglove.SceneUpdate");
    assert_eq!(schema_of(topics::LOG), "foxglove.Log");
    for j in JointStatesTopic::ALL {
        assert_eq!(schema_of(j.topic()), "foxglove.JointStates");
    }

    // Frames: both robots under their prefixes, every link, unit quaternions.
    let tf = rec.protobuf::<FrameTransforms>(topics::TF);
    assert!(tf.len() > 100, "{} transforms messages", tf.len());
    let children: std::collections::BTreeSet<String> = tf
        .iter()
        .flat_map(|(_, m)| m.transforms.iter().map(|t| t.child_frame_id.clone()))
        .collect();
    for prefix in ["predicted", "real", "truth"] {
        for link in [
            "base_link",
            "swing",
            "boom",
            "arm",
            "upper_tip",
            "lower_tip",
        ] {
            assert!(
                children.contains(&format!("{prefix}/{link}")),
                "{prefix}/{link}"
            );
        }
    }
    for (_, m) in &tf {
        for t in &m.transforms {
            let q = t.rotation.unwrap();
            let n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
            assert!((n - 1.0).abs() < 1e-9);
        }
    }

    // Joint states of all four robots, at the state rate (50 Hz) or the telemetry rate.
    for j in JointStatesTopic::ALL {
        let s = rec.joints(j);
        assert!(s.len() > 80, "{:?}: {}", j, s.len());
    }
    let raw = rec.protobuf::<JointStates>(JointStatesTopic::Predicted.topic());
    // They carry the URDF's joints (the recording's own robot_description, read by urdf-rs):
    // every joint but the mimic ones, so a URDF layer animates the model from them alone.
    let names: std::collections::BTreeSet<&str> =
        raw[0].1.joints.iter().map(|j| j.name.as_str()).collect();
    let description = rec.json::<record::RobotDescriptionMsg>(topics::ROBOT_DESCRIPTION);
    let urdf = urdf_rs::read_from_string(&description[0].1.data).unwrap();
    let driven: std::collections::BTreeSet<&str> = urdf
        .joints
        .iter()
        .filter(|j| j.mimic.is_none() && j.joint_type != urdf_rs::JointType::Fixed)
        .map(|j| j.name.as_str())
        .collect();
    assert_eq!(names, driven);

    // Every command sent, raw and decoded, and they agree.
    let commands = rec.json::<CommandMsg>(topics::COMMAND);
    assert_eq!(
        commands.len() as u64,
        run["commands_sent"].as_u64().unwrap()
    );
    assert_eq!(run["recording"]["dropped"], 0);
    for (_, c) in commands.iter().step_by(97) {
        let frame = parse_hex(&c.frame_hex).unwrap();
        let body = &frame[..frame.len() - 1]; // without the 0x00 delimiter
        match wire::framing::decode_frame(body).unwrap() {
            wire::Message::Command(d) => {
                assert_eq!(d.seq, c.command.seq);
                assert_eq!(d, c.command);
            }
            other => panic!("{other:?}"),
        }
    }
    let telemetry = rec.json::<TelemetryMsg>(topics::TELEMETRY);
    assert_eq!(
        telemetry.len() as u64,
        run["telemetry_received"].as_u64().unwrap()
    );
    assert!(telemetry.len() > 100, "{} telemetry", telemetry.len());
    for (_, t) in telemetry.iter().step_by(31) {
        let frame = parse_hex(&t.frame_hex).unwrap();
        match wire::framing::decode_frame(&frame[..frame.len() - 1]).unwrap() {
            wire::Message::Telemetry(d) => assert_eq!(d, t.telemetry),
            other => panic!("{other:?}"),
        }
    }

    // The scene: the robot's meshes (STL that reads back), the brick and the work surface.
    let robot_scene = rec.protobuf::<SceneUpdate>(topics::SCENE_ROBOT);
    let models: Vec<_> = robot_scene[0]
        .1
        .entities
        .iter()
        .flat_map(|e| e.models.iter())
        .collect();
    assert_eq!(models.len(), 18, "nine parts, twice");
    for m in &models {
        assert_eq!(m.media_type, "model/stl");
        collision::TriMesh::from_stl("recorded", &m.data).unwrap();
    }
    let world = rec.protobuf::<SceneUpdate>(topics::SCENE_WORLD);
    let last = &world.last().unwrap().1;
    let w = last.entities.iter().find(|e| e.id == "world").unwrap();
    assert_eq!(w.cubes.len(), 2, "one brick and the surface");
    assert!(
        last.entities
            .iter()
            .any(|e| e.id == "predicted/cylinders" && e.cylinders.len() == 8)
    );
    let contacts = rec.json::<ContactsMsg>(topics::CONTACTS);
    assert_eq!(contacts.last().unwrap().1.bricks_m.len(), 1);

    // Logs (the status lines), operator input, safety, loop and link statistics.
    let logs = rec.protobuf::<Log>(topics::LOG);
    assert!(
        logs.iter()
            .any(|(_, l)| l.message.contains("prediction error"))
    );
    for topic in [
        topics::OPERATOR,
        topics::SAFETY,
        topics::LOOP,
        topics::LINK_STATS,
        topics::RECORDER,
    ] {
        assert!(rec.on_topic(topic).count() >= 1, "{topic}");
    }
    let link_stats = rec.json::<serde_json::Value>(topics::LINK_STATS);
    assert_eq!(
        link_stats.last().unwrap().1["received"],
        run["telemetry_received"]
    );

    // The URDF, as an attachment and on /robot_description; the config and robot as metadata.
    let (_, urdf) = rec
        .attachments
        .iter()
        .find(|(n, _)| n == "robot.urdf")
        .unwrap();
    urdf_rs::read_from_string(std::str::from_utf8(urdf).unwrap()).unwrap();
    assert_eq!(rec.on_topic(topics::ROBOT_DESCRIPTION).count(), 1);
    let meta = &rec.metadata["vcr"];
    assert!(meta["config"].contains("[safety]"));
    rec.robot().unwrap();

    // The replay summary agrees, and scores the prediction against the truth.
    let out = vcrd(&["replay", file.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["complete"], true);
    assert!((s["duration_s"].as_f64().unwrap() - 4.0).abs() < 1.0, "{s}");
    assert_eq!(s["recorder_dropped"], 0);
    let predicted = s["prediction_error"]["rms_mm"].as_f64().unwrap();
    let delayed = s["delayed_error"]["rms_mm"].as_f64().unwrap();
    assert!(predicted < 20.0 && delayed > 2.0 * predicted, "{s}");
    let text = vcrd(&["replay", file.to_str().unwrap()]);
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(text.contains("/link/command") && text.contains("prediction error"));

    // And it renders the predictive display from it, where the machine can render.
    if !vcr_tests::graphics() {
        let _ = std::fs::remove_dir_all(&dir);
        return;
    }
    let frames = dir.join("frames");
    let out = vcrd(&[
        "replay",
        file.to_str().unwrap(),
        "--render",
        frames.to_str().unwrap(),
        "--fps",
        "1",
        "--width",
        "160",
        "--height",
        "90",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pngs = std::fs::read_dir(&frames).unwrap().count();
    assert!((3..=5).contains(&pngs), "{pngs} frames");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_daemon_leaves_a_file_readable_to_the_last_second() {
    let dir = scratch("kill9");
    let file = dir.join("killed.mcap");
    let _one = support::one_at_a_time();
    let mut d = support::Daemon::recording(&file);
    // Kill it once more than two seconds of the session are on disk, read back by the reader
    // as it is: the event the test is about, however slowly this machine runs.
    let deadline = std::time::Instant::now() + support::HANG_GUARD;
    loop {
        assert!(
            std::time::Instant::now() < deadline,
            "the recording never reached 2 s on disk"
        );
        let on_disk = std::fs::read(&file)
            .ok()
            .and_then(|b| Recording::from_bytes(&b).ok())
            .and_then(|r| r.time_range_ns())
            .map_or(0.0, |(t0, t1)| (t1 - t0) as f64 * 1e-9);
        if on_disk > 2.5 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    d.child.kill().unwrap(); // SIGKILL: no chance to close the file
    d.child.wait().unwrap();
    let rec = Recording::read(&file).unwrap();
    assert!(
        !rec.complete,
        "a killed daemon cannot have written the footer"
    );
    let (t0, t1) = rec.time_range_ns().unwrap();
    let span_s = (t1 - t0) as f64 * 1e-9;
    // Started within about a second; flushed every second: at least 2 s of the 4.5 s remain.
    assert!(span_s > 2.0, "only {span_s:.2} s readable");
    assert!(rec.on_topic(topics::COMMAND).count() > 300);
    let out = vcrd(&["replay", file.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["complete"], false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn paths_that_cannot_be_recorded_to_are_refused_before_anything_moves() {
    let dir = scratch("badpath");
    let existing = dir.join("taken.mcap");
    std::fs::write(&existing, b"someone's data").unwrap();
    let blocked = dir.join("a-file");
    std::fs::write(&blocked, b"").unwrap();
    for (path, why) in [
        (existing.clone(), "cannot record to"),
        (blocked.join("x.mcap"), "recording folder"),
    ] {
        let out = vcrd(&[
            "run",
            "--sim",
            "--no-video",
            "--duration",
            "1",
            "--no-live",
            "--record",
            path.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(why), "{err}");
        assert!(out.stdout.is_empty());
    }
    // Nothing was overwritten.
    assert_eq!(std::fs::read(&existing).unwrap(), b"someone's data");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_that_is_not_mcap_is_refused_clearly() {
    let dir = scratch("notmcap");
    let f = dir.join("x.mcap");
    std::fs::write(&f, b"hello").unwrap();
    let out = vcrd(&["replay", f.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not an MCAP file"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_rendered_predictive_display_is_recorded_as_compressed_images() {
    if !vcr_tests::graphics() {
        return;
    }
    let dir = scratch("image");
    let file = dir.join("image.mcap");
    record_session(&dir, &file, "[live]\nimage_hz = 4.0\n");
    let rec = Recording::read(&file).unwrap();
    let images = rec.protobuf::<foxglove::messages::CompressedImage>(topics::IMAGE);
    // Four a second once the robot is anchored, fewer where the software renderer is slow.
    assert!(images.len() >= 3, "{} images", images.len());
    for (_, i) in &images {
        assert_eq!(i.format, "png");
        assert!(i.data.starts_with(b"\x89PNG\r\n\x1a\n"));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Over a link that loses 5 % of packets, the site camera's repairs rebuild lost packets at
/// the station (without them each such loss drops frames until a key frame), and nothing they
/// carry is refused.
#[test]
fn over_a_lossy_link_the_cameras_repairs_rebuild_lost_packets() {
    if !vcr_tests::graphics() {
        return;
    }
    let dir = scratch("video-repairs");
    let file = dir.join("video.mcap");
    let run = run_session(&dir, &file, "[sim]\nloss = 0.05\n", &["--duration", "8"]);
    let site = &run["video"][0];
    let repair = &site["repair"];
    assert!(repair["recovered"].as_u64().unwrap() > 0, "{site}");
    assert_eq!(repair["refused"], 0, "{site}");
    assert_eq!(site["unauthenticated"], 0, "{site}");
    let sent = &site["sim"];
    assert!(
        sent["repairs"].as_u64().unwrap() >= repair["repairs"].as_u64().unwrap(),
        "{site}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_site_cameras_are_recorded_as_video_that_ffmpeg_decodes() {
    if !vcr_tests::graphics() || !vcr_tests::ffmpeg() {
        return;
    }
    use foxglove::messages::{CameraCalibration, CompressedVideo};
    let dir = scratch("video");
    let file = dir.join("video.mcap");
    // No loss: every picture that is sent arrives, so the count is the simulator's.
    let run = run_session(&dir, &file, "[sim]\nloss = 0.0\n", &["--duration", "5"]);
    let site = &run["video"][0];
    assert_eq!(site["name"], "site");
    let pictures = site["pictures"].as_u64().unwrap();
    assert!(pictures >= 5, "{site}");
    assert_eq!(site["unauthenticated"], 0, "{site}");

    let rec = Recording::from_bytes(&std::fs::read(&file).unwrap()).unwrap();
    let video = rec.protobuf::<CompressedVideo>(&topics::camera_video("site"));
    let calibration = rec.protobuf::<CameraCalibration>(&topics::camera_calibration("site"));
    assert!(
        video.len() as u64 >= pictures,
        "{} pictures recorded",
        video.len()
    );
    assert!(
        video
            .iter()
            .all(|(_, v)| v.format == "h264" && v.frame_id == "camera/site")
    );
    let c = &calibration
        .first()
        .expect("a calibration with the first key frame")
        .1;
    assert_eq!(
        (c.width, c.height, c.frame_id.as_str()),
        (640, 480, "camera/site")
    );
    assert!(
        (c.k[0] - 457.0).abs() < 1.0
            && (c.k[2] - 320.0).abs() < 1e-9
            && (c.k[5] - 240.0).abs() < 1e-9,
        "{:?}",
        c.k
    );
    let tf = rec.protobuf::<FrameTransforms>(topics::TF);
    assert!(tf.iter().any(|(_, m)| {
        m.transforms
            .iter()
            .any(|t| t.child_frame_id == "camera/cab" && t.parent_frame_id == "real/swing")
    }));
    // Rate control probed for room: its padding came to the receivers on the cameras' probe
    // streams (authenticated, counted for the feedback, not played), none of it made up.
    let padding_sent = run["sim_link"]["rate_control"]["probes"]["packets"]
        .as_u64()
        .unwrap_or_else(|| panic!("no probes in {}", run["sim_link"]));
    let padding_received: u64 = run["video"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["probes"].as_u64().unwrap())
        .sum();
    assert!(
        padding_received > 0 && padding_received <= padding_sent,
        "{padding_received} probe packets received of {padding_sent}"
    );
    // The uplink as rate control saw it, once a status report: its room, its queue and each
    // camera's aim, the cameras by name.
    let uplink = rec.json::<control::records::UplinkRate>(topics::UPLINK);
    assert!(uplink.len() >= 3, "{} uplink messages", uplink.len());
    assert!(uplink.iter().all(|(_, u)| {
        u.estimate_kbit_s > 0.0
            && u.queue_ms >= 0.0
            && u.cameras
                .iter()
                .map(|c| c.camera.as_str())
                .eq(["site", "cab"])
            && u.cameras.iter().all(|c| c.kbit_s > 0.0)
    }));
    // The depth image's share beside the cameras' (it joins as its sensor starts, after the
    // cameras).
    assert!(
        uplink[1..].iter().all(|(_, u)| u
            .depth
            .as_ref()
            .is_some_and(|d| d.kbit_s > 0.0 && d.image_share > 0.0)),
        "{uplink:?}"
    );

    // An independent decoder takes the recorded pictures as one H.264 stream.
    let stream: Vec<u8> = video.iter().flat_map(|(_, v)| v.data.to_vec()).collect();
    let h264 = dir.join("site.h264");
    std::fs::write(&h264, &stream).unwrap();
    let decoded = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-f", "h264", "-i"])
        .arg(&h264)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .unwrap();
    assert!(
        decoded.status.success(),
        "{}",
        String::from_utf8_lossy(&decoded.stderr)
    );
    let frames = decoded.stdout.len() / (640 * 480 * 3);
    assert_eq!(decoded.stdout.len() % (640 * 480 * 3), 0);
    assert!(
        frames as u64 >= pictures,
        "ffmpeg decoded {frames} of {pictures}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
