//! The tool subcommands as a user runs them: JSON out, one-line errors, documented exit codes.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::process::{Command, Output};

/// Runs `vcrd` to the end, one process at a time: a software render beside a 500 Hz daemon
/// would starve it.
fn vcrd(args: &[&str]) -> Output {
    let _one = support::one_at_a_time();
    Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(args)
        .output()
        .expect("vcrd runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

fn one_line_error(out: &Output, code: i32) -> String {
    assert_eq!(out.status.code(), Some(code), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.starts_with("error"), "{err}");
    err
}

#[test]
fn fk_prints_the_documented_fields() {
    let v = json(&vcrd(&["fk", "--joints", "0,20,-90,-10,0", "--deg"]));
    assert_eq!(v["joint_names"].as_array().unwrap().len(), 5);
    assert_eq!(v["joint_names"][0], "swing_joint");
    assert_eq!(v["joints_rad"].as_array().unwrap().len(), 5);
    assert!((v["joints_rad"][1].as_f64().unwrap() - 20f64.to_radians()).abs() < 1e-12);
    assert_eq!(v["offsets_m"].as_array().unwrap().len(), 5);
    for key in ["T05", "lower_tip"] {
        let m = v[key].as_array().unwrap();
        assert_eq!(m.len(), 4);
        assert_eq!(m[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    }
    for frame in [
        "base_link",
        "swing",
        "boom",
        "arm",
        "upper_gripper",
        "upper_tip",
        "fixed_plate",
        "lower_gripper",
        "lower_tip",
    ] {
        assert!(v["frames"][frame].is_array(), "frame {frame}");
    }
    assert_eq!(v["frames"]["upper_tip"], v["T05"]);
    let cylinders = v["cylinders"].as_array().unwrap();
    assert_eq!(cylinders.len(), 4);
    for c in cylinders {
        assert!(
            c["length_m"].is_f64() && c["stroke_m"].is_f64() && c["within_limits"].is_boolean()
        );
    }
    assert_eq!(v["within_limits"], true);
}

#[test]
fn fk_reports_limits_without_enforcing_them() {
    let v = json(&vcrd(&["fk", "--joints", "0,3,3,3,3"]));
    assert_eq!(v["within_limits"], false);
    assert!(v["T05"][0][3].is_f64());
}

#[test]
fn ik_round_trips_through_fk() {
    let v = json(&vcrd(&[
        "ik",
        "--target",
        "1.2,0.3,0.4",
        "--pitch",
        "-80",
        "--deg",
    ]));
    assert_eq!(v["reachable"], true);
    let joints: Vec<String> = v["joints_rad"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j.to_string())
        .collect();
    let opening = v["machine"]["opening_rad"].to_string();
    let fk = json(&vcrd(&[
        "fk",
        "--joints",
        &joints.join(","),
        "--opening",
        &opening,
    ]));
    for (row, want) in [0.0_f64, 0.0, 0.0]
        .iter()
        .enumerate()
        .map(|(r, _)| (r, [1.2, 0.3, 0.4][r]))
    {
        assert!((fk["T05"][row][3].as_f64().unwrap() - want).abs() < 1e-9);
    }
    assert_eq!(v["strokes_m"].as_array().unwrap().len(), 4);
}

#[test]
fn ik_unreachable_is_an_answer_with_a_reason() {
    let v = json(&vcrd(&["ik", "--target", "9,0,0"]));
    assert_eq!(v["reachable"], false);
    assert!(v["reason"].as_str().unwrap().contains("out of reach"));
    assert!(v["joints_rad"].is_null());
}

#[test]
fn bad_input_is_one_line_and_the_right_status() {
    one_line_error(&vcrd(&["fk", "--joints", "0,1,2,3"]), 2);
    one_line_error(&vcrd(&["fk", "--joints", "0,1,2,3,x"]), 2);
    one_line_error(&vcrd(&["fk", "--joints", "0,1,NaN,3,4"]), 2);
    one_line_error(&vcrd(&["ik", "--target", "1,2"]), 2);
    one_line_error(&vcrd(&["fk"]), 2);
    let plant = one_line_error(&vcrd(&["eval-predictor", "--plant", "hydraulic"]), 2);
    assert!(plant.contains("nominal or detailed"), "{plant}");
    let missing = one_line_error(
        &vcrd(&["fk", "--joints", "0,0,0,0,0", "--robot", "/no/such.toml"]),
        1,
    );
    assert!(missing.contains("/no/such.toml"), "{missing}");
    let dir = std::env::temp_dir().join(format!("vcrd-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        kinematics::robot::BUILTIN_DESCRIPTION.replace("stroke_m = 0.330", "stroke_m = nan"),
    )
    .unwrap();
    let err = one_line_error(&vcrd(&["urdf", "--robot", bad.to_str().unwrap()]), 1);
    assert!(err.contains("cylinders.boom.stroke_m"), "{err}");
}

#[test]
fn urdf_is_xml_with_the_chain_joints() {
    let out = vcrd(&["urdf"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.starts_with("<robot"));
    for j in kinematics::CHAIN_JOINT_NAMES {
        assert!(text.contains(&format!("name=\"{j}\"")), "{j}");
    }
}

#[test]
fn contacts_reports_a_grasp_of_a_brick_between_the_fingers() {
    // Gripper pointing down over a brick turned across the closing direction.
    let ik = json(&vcrd(&[
        "ik",
        "--target",
        "1.2,0.05,0",
        "--pitch",
        "-90",
        "--opening",
        "20",
        "--deg",
    ]));
    let joints: Vec<String> = ik["joints_rad"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j.to_string())
        .collect();
    let joints = joints.join(",");
    let free = json(&vcrd(&[
        "contacts",
        &format!("--joints={joints}"),
        "--opening",
        "0.35",
        "--brick",
        "3,0,0,0",
    ]));
    assert_eq!(free["grasp_state"], "free");
    assert!(free["contacts"].as_array().unwrap().is_empty());
    assert!(free["min_clearance_m"].as_f64().unwrap() > 0.0);
    // The brick midway between the fingertips.
    let fk = json(&vcrd(&[
        "fk",
        &format!("--joints={joints}"),
        "--opening",
        "0.35",
    ]));
    let mid: Vec<f64> = (0..3)
        .map(|r| {
            0.5 * (fk["T05"][r][3].as_f64().unwrap() + fk["lower_tip"][r][3].as_f64().unwrap())
        })
        .collect();
    let brick = format!("{},0,{},1.5708", mid[0], mid[2]);
    // Close with the fixed plate held still: θ4 = ψ + ω/2 changes with the opening ω.
    let theta: Vec<f64> = ik["joints_rad"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j.as_f64().unwrap())
        .collect();
    let psi = ik["machine"]["wrist_pitch_rad"].as_f64().unwrap();
    let mut grasped = None;
    for k in 0..60 {
        let opening = 0.6 - 0.01 * f64::from(k);
        let mut t = theta.clone();
        t[3] = psi + 0.5 * opening;
        let t: Vec<String> = t.iter().map(f64::to_string).collect();
        let v = json(&vcrd(&[
            "contacts",
            &format!("--joints={}", t.join(",")),
            "--opening",
            &opening.to_string(),
            "--brick",
            &brick,
        ]));
        if v["grasp_state"] == "grasped" {
            let bodies: Vec<&str> = v["contacts"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c["bodies"][0].as_str().unwrap())
                .collect();
            assert!(
                bodies.contains(&"upper_gripper") && bodies.contains(&"lower_gripper"),
                "{bodies:?}"
            );
            grasped = Some(opening);
            break;
        }
    }
    assert!(grasped.is_some(), "no opening grasped the brick");
    one_line_error(
        &vcrd(&[
            "contacts",
            &format!("--joints={joints}"),
            "--brick",
            "1,0,0",
        ]),
        2,
    );
    one_line_error(
        &vcrd(&[
            "contacts",
            &format!("--joints={joints}"),
            "--meshes",
            "/no/dir",
        ]),
        1,
    );
}

#[test]
fn render_writes_a_png_of_the_requested_size() {
    if !vcr_tests::graphics() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("vcrd-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("frame.png");
    let run = vcrd(&[
        "render",
        "--joints",
        "0,25,-100,-5,0",
        "--deg",
        "--ghost-joints",
        "-20,20,-100,-5,0",
        "--brick",
        "1.1,0,0.3,30",
        "--camera",
        "orbit:30,25",
        "--width",
        "320",
        "--height",
        "200",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let png = std::fs::read(&out).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // IHDR: width and height, big-endian, at bytes 16..24.
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 320);
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 200);
    let last_line = |o: &Output| {
        String::from_utf8_lossy(&o.stderr)
            .lines()
            .last()
            .unwrap_or_default()
            .to_owned()
    };
    let bad = vcrd(&[
        "render",
        "--joints",
        "0,0,0,0,0",
        "--out",
        "/tmp/x.png",
        "--camera",
        "fish",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(last_line(&bad).contains("unknown camera"));
    let unwritable = vcrd(&[
        "render",
        "--joints",
        "0,0,0,0,0",
        "--width",
        "64",
        "--height",
        "64",
        "--out",
        "/no/such/dir/f.png",
    ]);
    assert_eq!(unwritable.status.code(), Some(1));
    assert!(last_line(&unwritable).contains("/no/such/dir/f.png"));
}

#[test]
fn eval_predictor_beats_the_delayed_view_by_ten_at_250_ms() {
    let out = vcrd(&[
        "eval-predictor",
        "--json",
        "--duration",
        "8",
        "--delays-ms",
        "0,250",
    ]);
    let v = json(&out);
    let rows = v.as_array().unwrap();
    // Each delay with the identification on, then off.
    assert_eq!(rows.len(), 4);
    let at = &rows[1];
    assert_eq!(at["one_way_delay_ms"], 250.0);
    assert_eq!(at["adaptive"], true);
    assert_eq!(at["plant"], "nominal");
    for key in [
        "predicted_rms_mm",
        "predicted_p99_mm",
        "predicted_max_mm",
        "delayed_rms_mm",
    ] {
        assert!(at[key].is_f64(), "{key}");
    }
    let predicted = at["predicted_rms_mm"].as_f64().unwrap();
    let delayed = at["delayed_rms_mm"].as_f64().unwrap();
    assert!(predicted < 10.0, "predicted RMS {predicted} mm");
    assert!(delayed > 10.0 * predicted, "{delayed} vs {predicted}");
}

#[test]
fn run_sim_drives_the_simulated_robot_and_reports() {
    let _one = support::one_at_a_time();
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "run",
            "--sim",
            "--no-video",
            "--duration",
            "4",
            "--no-record",
            "--live-port",
            "0",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("t ")).collect();
    assert!(lines.len() >= 3, "status lines: {stderr}");
    let last = lines.last().unwrap();
    for part in [
        "loop",
        "delay up",
        "prediction error",
        "telemetry",
        "grasp",
        "safety",
    ] {
        assert!(last.contains(part), "{part} missing from: {last}");
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // What a run does, not how fast this machine let it: 4 s at 500 Hz is 2000 ticks and
    // 400 telemetry messages on an idle machine; a debug build on two busy cores gets a third
    // of that. The loop ran, commanded the machine on most ticks, and heard back from it.
    let ticks = v["ticks"].as_u64().unwrap();
    assert!(ticks > 500, "{v}");
    assert!(v["telemetry_received"].as_u64().unwrap() > 100, "{v}");
    assert!(v["commands_sent"].as_u64().unwrap() > ticks / 2, "{v}");
    let err = v["prediction_error_mm"][0].as_f64().unwrap();
    assert!(err < 30.0, "prediction error {err} mm");
}

#[test]
fn run_stops_cleanly_on_sigint() {
    let dir = std::env::temp_dir().join(format!("vcrd-sigint-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let file = dir.join("run.mcap");
    let _one = support::one_at_a_time();
    let mut d = support::Daemon::recording(&file);
    // Two seconds of the daemon's own clock with the link up, however slowly they pass here.
    d.wait_running(2.0);
    let kill = Command::new("kill")
        .args(["-INT", &d.child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = d.child.wait().unwrap();
    let mut stdout = Vec::new();
    std::io::Read::read_to_end(&mut d.child.stdout.take().unwrap(), &mut stdout).unwrap();
    assert!(status.success(), "the daemon failed after SIGINT");
    let out = Output {
        status,
        stdout,
        stderr: Vec::new(),
    };
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["ticks"].as_u64().unwrap() > 500);
    // The recording was closed properly: its summary and footer are there.
    let rec = record::replay::Recording::read(&file).unwrap();
    assert!(rec.complete && rec.truncated.is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_simulated_robot_that_powers_off_is_reported_in_words_and_the_machine_held() {
    let dir = std::env::temp_dir().join(format!("vcrd-poweroff-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("vcrd.toml");
    std::fs::write(&config, "[sim]\npower_off_after_s = 2.0\n").unwrap();
    let _one = support::one_at_a_time();
    let d = support::Daemon::with_config(&config);
    d.wait_running(1.0);
    d.wait_for("the loss in words", |l| {
        l.contains("error: the simulated robot stopped: it powered off; the machine is lost")
            .then_some(())
    });
    d.wait_for("a status line saying so", |l| {
        (l.starts_with("t ") && l.contains("link alarm") && l.contains("machine lost: "))
            .then_some(())
    });
    let v = d.interrupt();
    assert_eq!(
        v["robot_lost"],
        "the simulated robot stopped: it powered off"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_config_defaults_print_and_bad_configs_fail_clearly() {
    let out = vcrd(&["run", "--print-default-config"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("[safety]") && text.contains("stale_input_ms"));
    let dir = std::env::temp_dir().join(format!("vcrd-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[control]\nrate_hz = 0.0\n").unwrap();
    let err = one_line_error(
        &vcrd(&["run", "--config", bad.to_str().unwrap(), "--duration", "1"]),
        1,
    );
    assert!(err.contains("rate_hz"), "{err}");
    std::fs::write(&bad, "[input.gamepad]\ndeadman = \"Elbow\"\n").unwrap();
    let err = one_line_error(
        &vcrd(&["run", "--config", bad.to_str().unwrap(), "--duration", "1"]),
        1,
    );
    assert!(err.contains("Elbow"), "{err}");
    one_line_error(&vcrd(&["run", "--config", "/no/such.toml"]), 1);
}

#[test]
fn check_config_names_the_bad_key_or_file_as_run_does_and_changes_nothing() {
    let dir = std::env::temp_dir().join(format!("vcrd-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.toml");
    std::fs::write(&good, "[record]\ndir = \"recs\"\n").unwrap();
    let out = vcrd(&["check-config", good.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains(": ok"));
    let plain_file = dir.join("plain");
    std::fs::write(&plain_file, "").unwrap();
    let cases = [
        ("[control]\nrate_hx = 500.0\n".to_owned(), "rate_hx"),
        ("[control]\nrate_hz = \"fast\"\n".to_owned(), "rate_hz"),
        (
            "[safety]\ndisplay_timeout_ms = -5.0\n".to_owned(),
            "safety.display_timeout_ms",
        ),
        (
            "robot = \"/no/such/robot.toml\"\n".to_owned(),
            "/no/such/robot.toml",
        ),
        (
            format!(
                "[record]\ndir = {:?}\n",
                plain_file.join("recs").display().to_string()
            ),
            "record.dir",
        ),
        (
            "[input]\nkind = \"script\"\nscript = \"/no/such.toml\"\n".to_owned(),
            "input.script",
        ),
    ];
    for (text, names) in cases {
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, &text).unwrap();
        let checked = one_line_error(&vcrd(&["check-config", bad.to_str().unwrap()]), 1);
        assert!(checked.contains(names), "{text}: {checked}");
        let ran = one_line_error(
            &vcrd(&[
                "run",
                "--sim",
                "--no-video",
                "--no-live",
                "--config",
                bad.to_str().unwrap(),
                "--duration",
                "1",
            ]),
            1,
        );
        assert!(ran.contains(names), "{text}: run said {ran}");
    }
    assert!(!dir.join("recs").exists(), "nothing was written");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A fresh server without a Vulkan driver or a display (here: the Vulkan loader pointed at no
/// driver, GL not tried, no DISPLAY): the README's first command runs on without what renders,
/// says so in one line with what to install, and its summary names what it left out.
#[test]
fn run_sim_without_graphics_goes_on_without_what_renders_and_says_so_once() {
    let _one = support::one_at_a_time();
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "run",
            "--sim",
            "--duration",
            "3",
            "--no-record",
            "--live-port",
            "0",
        ])
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_ICD_FILENAMES", "/nonexistent/no_driver.json")
        .env("VK_DRIVER_FILES", "/nonexistent/no_driver.json")
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let said: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("graphics adapter"))
        .collect();
    assert_eq!(said.len(), 1, "{stderr}");
    assert!(said[0].contains("running without"), "{stderr}");
    assert!(said[0].contains("mesa-vulkan-drivers"), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let left_out: Vec<&str> = v["left_out"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s.as_str())
        .collect();
    for what in [
        "the simulated cameras",
        "the simulated depth sensor",
        "the window",
    ] {
        assert!(
            left_out.iter().any(|l| l.starts_with(what)),
            "{what} not in {left_out:?}"
        );
    }
    assert!(v["video"].is_null(), "{v}");
    // The machine was driven all the same.
    assert!(v["telemetry_received"].as_u64().unwrap() > 100, "{v}");
}
