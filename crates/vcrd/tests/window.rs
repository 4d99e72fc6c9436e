//! The operator's window, end to end under Xvfb with lavapipe: a run driven by a script whose
//! last presented frame matches the golden image and what an independent X client grabs from
//! the screen; the E-STOP key, pressed through XTEST, latching the e-stop against the
//! simulated robot; a recording played in the window; and the scripted run on a Wayland
//! compositor (Weston, headless) matching the same reference.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use support::{Daemon, Frozen, Weston, Xvfb, one_at_a_time, python_with, thread_named};

/// Mean FLIP between the run's last frame and its reference, and between it and the X screen.
/// Set by measurement: runs of this scripted motion differ in the HUD's live numbers (delays,
/// loop timing, frame rate) and by a little in where the motion stopped, measured at 0.0006 to
/// 0.0062 against the reference in four runs (0.012 to 0.014 before the translucent robots
/// stopped z-fighting with the solid one at rest); 0.03 leaves room for that, while a frame of
/// another camera, a blank window or a scene without its robot differs in most of its pixels.
/// The reference is blessed again (`VCR_BLESS=1` on this test) whenever the window's content
/// changes: a HUD row added since it was blessed took a run past the threshold.
const RUN_FLIP: f32 = 0.03;
/// The X screen against the window's last frame where both show the video (pictures seconds
/// apart: see the test).
const VIDEO_RUN_FLIP: f32 = 0.12;

fn client() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/clients/x_client.py")
}

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn x_client(python: &str, display: &str, args: &[&str]) {
    let ok = Command::new(python)
        .arg(client())
        .args(args)
        .env("DISPLAY", display)
        .status()
        .unwrap()
        .success();
    assert!(ok, "x_client.py {args:?} failed");
}

fn png(path: &Path) -> render::Image {
    render::Image::from_png(&std::fs::read(path).unwrap()).unwrap()
}

/// `vcrd run --sim` with no live view and no recording, and `extra` arguments, on `display`.
fn sim_run(extra: &[&str], display: Option<&str>) -> Daemon {
    let mut args = vec!["run", "--sim", "--no-video", "--no-live", "--no-record"];
    args.extend_from_slice(extra);
    Daemon::start_on(&args, display)
}

/// The runs with video compare pictures across runs, so each encodes at its configured rate:
/// a busy machine's late feedback would otherwise lower one run's bitrate and blur its
/// pictures (rate control has its own checks, in `congestion` and the link report).
const FIXED_BITRATE: &str = "[video.rate_control]\nenabled = false\n";

/// The scripted run, six seconds (ten with video) on the display `env` names, its configuration (the script,
/// a link without jitter or loss, no bricks, the side camera; with `video`, the site camera's
/// video and the overlays drawn over it as it says) and last frame in `dir`: the daemon, and
/// where its screenshot will be.
fn scripted_run(dir: &Path, env: &[(&str, String)], video: Option<&str>) -> (Daemon, PathBuf) {
    let config = dir.join("run.toml");
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/window_script.toml");
    std::fs::write(
        &config,
        format!(
            "[input]\nkind = \"script\"\nscript = {script:?}\n[sim]\njitter_ms = 0.0\nloss = 0.0\n[scene]\nbricks = []\n[window]\ncamera = \"side\"\noverlay = \"{}\"\n{FIXED_BITRATE}",
            video.unwrap_or("outline")
        ),
    )
    .unwrap();
    let shot = dir.join("last.png");
    let mut args = vec!["run", "--sim", "--no-live", "--no-record"];
    if video.is_none() {
        args.push("--no-video");
    }
    args.extend([
        "--config",
        config.to_str().unwrap(),
        "--duration",
        if video.is_some() { "10" } else { "6" },
        "--screenshot",
        shot.to_str().unwrap(),
    ]);
    (Daemon::start_with_env(&args, env), shot)
}

fn setup() -> Option<(Xvfb, String)> {
    let python = python_with("Xlib", "python-xlib")?;
    Some((Xvfb::start(1280, 720)?, python))
}

/// The scripted run on Xvfb (with the site's video where `video`), the X screen grabbed once
/// the machine has followed the script (it has moved and let go by 2.5 s, the machine has
/// followed by 4.5 s): its summary, the window's last frame and the grab; None without Xvfb.
fn scripted_run_grabbed(
    name: &str,
    video: Option<&str>,
) -> Option<(serde_json::Value, PathBuf, PathBuf)> {
    let (x, python) = setup()?;
    let dir = tempfile_dir(name);
    let (daemon, shot) = scripted_run(&dir, &[("DISPLAY", x.display.clone())], video);
    if video.is_some() {
        wait_for_the_pictures_at_rest(&daemon);
    } else {
        daemon.wait_running(4.5);
    }
    let grab = dir.join("grab.png");
    x_client(&python, &x.display, &["grab", grab.to_str().unwrap()]);
    Some((daemon.finished(), shot, grab))
}

/// Waits for a status line that shows every camera's latest picture taken after the machine
/// came to rest (by 3.5 s on the daemon's clock: the script lets go at 2.5 s, the command takes
/// 250 ms to arrive), however long a busy machine takes to render and send it.
fn wait_for_the_pictures_at_rest(daemon: &Daemon) {
    daemon.wait_for(
        "a status line with every camera's picture taken at rest",
        |line| {
            let t = support::status_time_s(line)?;
            let ages = line.split("pictures' age ").nth(1)?.split(" | ").next()?;
            ages.split(", ")
                .all(|camera| {
                    camera
                        .rsplit_once(' ')
                        .and_then(|(rest, unit)| (unit == "s").then_some(rest))
                        .and_then(|rest| rest.rsplit_once(' '))
                        .and_then(|(_, age)| age.parse::<f64>().ok())
                        .is_some_and(|age| t - age >= 3.5)
                })
                .then_some(())
        },
    );
}

#[test]
fn the_window_shows_a_scripted_run_as_its_golden_image_and_the_x_screen_shows_the_same() {
    let _one = one_at_a_time();
    let Some((summary, shot, grab)) = scripted_run_grabbed("window_run", None) else {
        return;
    };
    let display = &summary["display"];
    assert!(
        display["frames_presented"].as_u64().unwrap() > 10,
        "{display}"
    );
    assert!(
        display["adapter"].as_str().unwrap().contains("llvmpipe"),
        "{display}"
    );
    for key in ["frame_time_ms", "input_to_photon_ms"] {
        let v = display[key].as_array().unwrap();
        assert!(
            v.len() == 3 && v.iter().all(|x| x.as_f64().is_some_and(|x| x > 0.0)),
            "{key}: {display}"
        );
    }
    let last = png(&shot);
    let mean = vcr_tests::golden::compare(&golden_dir(), "window_run", &last, RUN_FLIP)
        .unwrap_or_else(|e| panic!("{e}"));
    let (seen, _) = vcr_tests::golden::flip(&last, &png(&grab)).unwrap();
    eprintln!("mean FLIP: golden {mean}, X screen {seen}");
    assert!(
        seen <= RUN_FLIP,
        "the X screen shows something else: mean FLIP {seen}"
    );
}

/// The scripted run with the site camera's video: the window opens on it, shows pictures (the
/// summary dates them from capture to display), and the X screen shows what the window drew,
/// which is not the model's own view of the same instant.
#[test]
fn the_x_screen_shows_the_site_cameras_video_under_the_robot() {
    let _one = one_at_a_time();
    let Some((summary, shot, grab)) = scripted_run_grabbed("window_video", Some("outline")) else {
        return;
    };
    let age = &summary["display"]["video_age_ms"];
    assert!(
        age.as_array().is_some_and(|a| a.len() == 3),
        "no picture was shown: {}",
        summary["display"]
    );
    let site = &summary["video"][0];
    assert_eq!(site["name"], "site");
    assert!(site["overlay"]["pictures"].as_u64().unwrap() > 0, "{site}");
    let (last, grabbed) = (png(&shot), png(&grab));
    let (seen, _) = vcr_tests::golden::flip(&last, &grabbed).unwrap();
    let model = png(&golden_dir().join("window_run.png"));
    let (unlike, _) = vcr_tests::golden::flip(&model, &grabbed).unwrap();
    eprintln!(
        "mean FLIP: X screen against the window's frame {seen}, against the model's view {unlike}"
    );
    // The grab and the last frame show pictures seconds apart: the machine at rest in both,
    // but each second's key frame quantizes the picture anew, so they differ by more than two
    // renders of one scene do. Still the grab is far nearer the window's frame than the model's
    // own view is.
    assert!(
        seen <= VIDEO_RUN_FLIP && seen < unlike / 2.0,
        "the X screen shows something else: {seen} (the model's view: {unlike})"
    );
    assert!(
        unlike > 4.0 * RUN_FLIP,
        "the video view looks like the model's: {unlike}"
    );
}

/// The machine's paint as the site camera's video shows it: orange-yellow, neither the grey
/// ground, the sky nor a brick's red-brown.
fn paint(p: &[u8]) -> bool {
    let [r, g, b] = [p[0], p[1], p[2]].map(f64::from);
    r > 110.0 && (0.45..0.9).contains(&(g / r)) && b < 0.4 * r
}

/// The share of the machine's pixels in `reference` (the video alone) that `shown` leaves
/// within a video's noise of them.
fn machine_left(reference: &render::Image, shown: &render::Image) -> (f64, usize) {
    let (mut machine, mut kept) = (0usize, 0usize);
    for (a, b) in reference
        .rgba
        .chunks_exact(4)
        .zip(shown.rgba.chunks_exact(4))
    {
        if paint(a) {
            machine += 1;
            kept += usize::from(a.iter().zip(b).take(3).all(|(x, y)| x.abs_diff(*y) <= 28));
        }
    }
    (kept as f64 / machine.max(1) as f64, machine)
}

/// The X screen of the scripted run with video, grabbed once the machine has come to rest
/// where the script leaves it: with no overlay (the video's machine, the reference), with the
/// outlines, and with the shaded overlays. The outlines leave most of the machine's pixels as
/// the video shows them; the shaded overlays do not (which shows the measure can fail).
#[test]
fn the_x_screen_shows_the_videos_machine_through_the_outlines() {
    let _one = one_at_a_time();
    let mut grabs = Vec::new();
    for overlay in ["none", "outline", "shaded"] {
        let Some((_, _, grab)) =
            scripted_run_grabbed(&format!("window_overlay_{overlay}"), Some(overlay))
        else {
            return;
        };
        grabs.push(png(&grab));
    }
    let (outline, machine) = machine_left(&grabs[0], &grabs[1]);
    let (shaded, _) = machine_left(&grabs[0], &grabs[2]);
    eprintln!(
        "the video's machine ({machine} px) left readable: outlines {:.1} %, shaded {:.1} %",
        100.0 * outline,
        100.0 * shaded
    );
    assert!(machine > 5_000, "the video shows no machine: {machine} px");
    assert!(
        outline >= 0.6,
        "the outlines hide the video's machine: {outline}"
    );
    assert!(
        shaded < outline,
        "shaded {shaded} against outlines {outline}"
    );
}

/// The same scripted run on a Wayland compositor (Weston, headless) instead of X: the window
/// opens there, says so, presents, and its last frame matches the same reference.
#[test]
fn on_wayland_the_window_shows_the_scripted_run_as_on_x() {
    let _one = one_at_a_time();
    let Some(weston) = Weston::start(1280, 720) else {
        return;
    };
    let (daemon, shot) = scripted_run(&tempfile_dir("window_wayland"), &weston.env(), None);
    let summary = daemon.finished();
    let display = &summary["display"];
    assert_eq!(display["backend"], "wayland", "{display}");
    assert!(
        display["frames_presented"].as_u64().unwrap() > 10,
        "{display}"
    );
    let mean = vcr_tests::golden::compare(&golden_dir(), "window_run", &png(&shot), RUN_FLIP)
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!("mean FLIP against the X run's reference: {mean}");
}

#[test]
fn the_estop_key_in_the_window_latches_the_estop_end_to_end() {
    let _one = one_at_a_time();
    let Some((x, python)) = setup() else { return };
    let daemon = sim_run(&[], Some(&x.display));
    daemon.wait_running(2.0);
    x_client(&python, &x.display, &["key", "Escape"]);
    daemon.wait_for("the e-stop latched", |l| {
        l.contains("E-STOP latched").then_some(())
    });
    let summary = daemon.interrupt();
    assert!(summary["display"]["frames_presented"].as_u64().unwrap() > 0);
}

/// A run driven from the window's keyboard on a fresh X screen, with Space (the deadman) and Q
/// (swing +) held by an independent X client once the run says the deadman is released, and
/// safety clear with them held (the first press after the start re-arms): the screen, the
/// daemon and the client, whose stdin closing releases the keys.
fn keys_held(name: &str) -> Option<(Xvfb, Daemon, std::process::Child)> {
    let (x, python) = setup()?;
    let dir = tempfile_dir(name);
    let config = dir.join("keys.toml");
    std::fs::write(&config, "[input]\nkind = \"keyboard\"\n").unwrap();
    let daemon = sim_run(&["--config", config.to_str().unwrap()], Some(&x.display));
    // No key held: the deadman is released and safety says so.
    daemon.wait_for("the deadman released", |l| {
        (l.starts_with("t ") && l.contains("telemetry") && l.contains("deadman")).then_some(())
    });
    let held = Command::new(&python)
        .arg(client())
        .args(["hold", "space", "q"])
        .env("DISPLAY", &x.display)
        .stdin(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    daemon.wait_for("safety clear with the keys held", |l| {
        (l.starts_with("t ") && l.contains("| safety clear")).then_some(())
    });
    Some((x, daemon, held))
}

#[test]
fn keys_held_in_the_window_drive_the_machine_only_while_the_deadman_key_is_held() {
    let _one = one_at_a_time();
    let Some((_x, daemon, mut held)) = keys_held("window_keys") else {
        return;
    };
    drop(held.stdin.take());
    assert!(held.wait().unwrap().success());
    daemon.wait_for("the deadman released again", |l| {
        (l.starts_with("t ") && l.contains("deadman")).then_some(())
    });
    let summary = daemon.interrupt();
    assert_eq!(summary["bad_inputs"], 0);
}

#[test]
fn a_window_that_stops_presenting_stops_the_machine_until_the_deadman_is_pressed_again() {
    let _one = one_at_a_time();
    let Some((_x, daemon, mut held)) = keys_held("window_frozen") else {
        return;
    };
    // The window's thread stops; its key sampler goes on sending the held keys, so only the
    // display is behind.
    let frozen = Frozen::thread(thread_named(daemon.child.id(), "vcr-window"));
    daemon.wait_for("the stop for the frozen display", |l| {
        (l.starts_with("t ") && l.contains("| safety operator's display frozen")).then_some(())
    });
    drop(frozen);
    // Drawing again with the deadman held through the stop: held until it is pressed again.
    daemon.wait_for("the call for a fresh press", |l| {
        (l.starts_with("t ") && l.contains("| safety held: release the deadman")).then_some(())
    });
    drop(held.stdin.take());
    assert!(held.wait().unwrap().success());
    let summary = daemon.interrupt();
    assert_eq!(summary["bad_inputs"], 0);
}

#[test]
fn a_window_opened_without_a_desktop_session_prints_no_error() {
    let _one = one_at_a_time();
    let Some((x, _python)) = setup() else { return };
    // As under a system service: an X display, no session's runtime directory.
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("XDG_RUNTIME_DIR")
        .env("DISPLAY", &x.display)
        .args([
            "run",
            "--sim",
            "--no-video",
            "--no-live",
            "--no-record",
            "--duration",
            "2",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let errors: Vec<&str> = stderr
        .lines()
        .filter(|l| l.to_lowercase().starts_with("error"))
        .collect();
    assert!(errors.is_empty(), "a clean start printed {errors:?}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        summary["display"]["frames_presented"].as_u64().unwrap() > 0,
        "the window opened: {summary}"
    );
}

#[test]
fn a_recording_plays_in_the_window() {
    let _one = one_at_a_time();
    let Some((x, _python)) = setup() else { return };
    let dir = tempfile_dir("window_replay");
    let file = dir.join("run.mcap");
    let recording = Daemon::recording(&file);
    recording.wait_running(3.0);
    recording.interrupt();
    let shot = dir.join("replay.png");
    let replay = Daemon::start_on(
        &[
            "replay",
            file.to_str().unwrap(),
            "--window",
            "--duration",
            "3",
            "--screenshot",
            shot.to_str().unwrap(),
        ],
        Some(&x.display),
    );
    let summary = replay.finished();
    assert!(
        summary["display"]["frames_presented"].as_u64().unwrap() > 5,
        "{summary}"
    );
    let image = png(&shot);
    assert_eq!((image.width, image.height), (1280, 720));
    // Not a blank frame: the robot and the HUD are drawn over the sky and the floor.
    let distinct: std::collections::BTreeSet<&[u8]> = image.rgba.chunks_exact(4).collect();
    assert!(distinct.len() > 500, "{} colours", distinct.len());
}

/// A recording with the site's video plays it in the window, each camera decoded to the
/// timeline's position.
#[test]
fn a_recording_with_video_plays_it_in_the_window() {
    let _one = one_at_a_time();
    let Some((x, _python)) = setup() else { return };
    let dir = tempfile_dir("window_replay_video");
    let file = dir.join("run.mcap");
    let config = dir.join("run.toml");
    std::fs::write(&config, "[sim]\nloss = 0.0\n").unwrap();
    let recording = Daemon::recording_with(&file, &["--config", config.to_str().unwrap()]);
    recording.wait_running(4.0);
    recording.interrupt();
    let replay = Daemon::start_on(
        &[
            "replay",
            file.to_str().unwrap(),
            "--window",
            "--duration",
            "5",
        ],
        Some(&x.display),
    );
    let summary = replay.finished();
    let cameras = summary["video"].as_array().unwrap();
    let names: Vec<&str> = cameras.iter().filter_map(|c| c["name"].as_str()).collect();
    assert_eq!(names, ["cab", "site"], "{summary}");
    // Judged against what was recorded (read with the mcap crate), not against what a busy
    // machine's simulated cameras managed to render: every picture of the recording's first
    // three seconds is played in five (it once stalled in its first second, at 3 or 4).
    let recorded = recorded_pictures(&file, 3_000_000_000);
    for c in cameras {
        let name = c["name"].as_str().unwrap();
        let early = recorded[name];
        assert!(early >= 2, "{name}: {early} pictures recorded in 3 s");
        let played = c["pictures"].as_u64().unwrap();
        eprintln!("{name}: {played} pictures played, {early} recorded in the first 3 s");
        assert!(
            played >= early,
            "{name}: {played} played of {early}: {summary}"
        );
    }
}

/// Each camera's pictures in a recording's first `within_ns` of video, by camera name.
fn recorded_pictures(file: &Path, within_ns: u64) -> std::collections::BTreeMap<String, u64> {
    let bytes = std::fs::read(file).unwrap();
    let mut times: Vec<(String, u64)> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = &m.channel.topic;
        if let Some(name) = topic
            .strip_prefix("/camera/")
            .and_then(|t| t.strip_suffix("/video"))
        {
            times.push((name.to_owned(), m.log_time));
        }
    }
    let start = times.iter().map(|(_, t)| *t).min().unwrap_or(0);
    let mut out = std::collections::BTreeMap::new();
    for (name, t) in times {
        *out.entry(name).or_insert(0) += u64::from(t - start <= within_ns);
    }
    out
}

#[test]
fn without_a_display_the_run_says_so_once_and_goes_on_headless_unless_it_needs_the_window() {
    let _one = one_at_a_time();
    let daemon = sim_run(&["--duration", "2"], None);
    let mut said = 0;
    let summary = {
        // Every line until the run ends by itself.
        while let Ok(line) = daemon.lines.recv_timeout(support::HANG_GUARD) {
            said += usize::from(line.starts_with("window: no display"));
        }
        daemon.finished()
    };
    assert_eq!(said, 1, "the missing display is said once");
    assert!(summary["display"].is_null());
    assert!(summary["ticks"].as_u64().unwrap() > 0, "it ran headless");
    // A run that needs the window fails clearly instead, and writes nothing.
    let dir = tempfile_dir("window_none");
    let shot = dir.join("never.png");
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .args([
            "run",
            "--sim",
            "--no-video",
            "--no-live",
            "--no-record",
            "--duration",
            "1",
        ])
        .args(["--screenshot", shot.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("the window: no display"), "{err}");
    assert!(!shot.exists());
}

fn tempfile_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vcr-test-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
