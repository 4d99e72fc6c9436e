//! `vcrd camera`: a real camera's stream as an engineer would check it — ffmpeg sends H.264 over
//! RTP as an IP camera does, `vcrd camera --sdp` receives and decodes it from the SDP that
//! describes it; a wrong SDP gets one line naming its line. Skipped where ffmpeg is missing,
//! unless `VCR_REQUIRE_CLIENTS` is set (CI sets it).

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::net::UdpSocket;
use std::process::{Command, Stdio};

/// Runs `vcrd` while ffmpeg, as an IP camera, sends `frames` to `port` once vcrd listens on
/// it at `host`; vcrd's JSON output once it has ended well.
fn beside_ip_camera(
    mut vcrd: Command,
    (host, port): (&str, u16),
    frames: u32,
) -> serde_json::Value {
    let vcrd = vcrd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    vcr_tests::wait_until_udp_bound(host, port);
    let mut camera = vcr_tests::ffmpeg_camera(port, frames, None).unwrap();
    let out = vcrd.wait_with_output().unwrap();
    let _ = camera.kill();
    let _ = camera.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A scratch folder named for `tag`, a free port on loopback, and there the SDP an engineer
/// writes for an IP camera sending H.264 to that port.
fn ip_camera(tag: &str) -> (std::path::PathBuf, u16, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("vcrd-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let sdp = dir.join("camera.sdp");
    std::fs::write(
        &sdp,
        format!(
            "v=0\r\no=- 0 0 IN IP4 127.0.0.1\r\ns=yard camera\r\nc=IN IP4 127.0.0.1\r\nt=0 0\r\n\
             m=video {port} RTP/AVP 96\r\na=rtpmap:96 H264/90000\r\n\
             a=fmtp:96 packetization-mode=1\r\n"
        ),
    )
    .unwrap();
    (dir, port, sdp)
}

#[test]
fn vcrd_camera_receives_and_decodes_an_ip_cameras_stream_from_its_sdp() {
    if !vcr_tests::ffmpeg() {
        return;
    }
    let _one = support::one_at_a_time();
    let (dir, port, sdp) = ip_camera("camera");
    let png = dir.join("last.png");
    let mut vcrd = Command::new(env!("CARGO_BIN_EXE_vcrd"));
    vcrd.args(["camera", "--frames", "20", "--timeout-s", "60", "--sdp"])
        .arg(&sdp)
        .arg("--png")
        .arg(&png);
    // Six seconds of camera, more than vcrd waits for.
    let v = beside_ip_camera(vcrd, ("0.0.0.0", port), 90);
    assert_eq!(v["frames_decoded"], 20, "{v}");
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(320), Some(240))
    );
    assert_eq!(v["stats"]["lost"], 0, "{v}");
    let image = render::Image::from_png(&std::fs::read(&png).unwrap()).unwrap();
    assert_eq!((image.width, image.height), (320, 240));
    let _ = std::fs::remove_dir_all(&dir);
}

/// An SRTP IP camera (ffmpeg's own SRTP, under `material`) sending to a free port; `vcrd
/// camera` reading the SDP ffmpeg wrote for it, `altered` as given; vcrd's JSON output, or
/// its error where it ended with one.
fn vcrd_beside_srtp_camera(
    tag: &str,
    material: &str,
    altered: impl Fn(String) -> String,
) -> Result<serde_json::Value, String> {
    let (dir, port, _) = ip_camera(tag);
    let written = dir.join("ffmpeg.sdp");
    // Seven seconds of camera, more than vcrd waits for.
    let mut camera = vcr_tests::ffmpeg_srtp_camera(port, 105, &written, material).unwrap();
    let text = loop {
        match std::fs::read_to_string(&written) {
            Ok(t) if t.contains("a=crypto") => break t,
            _ => std::thread::sleep(std::time::Duration::from_millis(20)),
        }
    };
    let sdp = dir.join("camera.sdp");
    std::fs::write(&sdp, altered(text)).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(["camera", "--frames", "20", "--timeout-s", "5", "--sdp"])
        .arg(&sdp)
        .output()
        .unwrap();
    let _ = camera.kill();
    let _ = camera.wait();
    let _ = std::fs::remove_dir_all(&dir);
    if out.status.success() {
        Ok(serde_json::from_slice(&out.stdout).unwrap())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

/// ffmpeg as an SRTP camera writes its key in its SDP (`a=crypto`); vcrd takes the camera
/// from that SDP and decodes it; with one byte of the key changed, it shows nothing and
/// says why.
#[test]
fn vcrd_camera_receives_an_srtp_cameras_stream_with_the_key_its_sdp_states() {
    if !vcr_tests::ffmpeg() {
        return;
    }
    let _one = support::one_at_a_time();
    let material = "S8v7FhmdjDrbp1rjXVnNI8hdm680Ng2pnabTRgrF";
    let v = vcrd_beside_srtp_camera("camera-srtp", material, |t| t).unwrap();
    assert_eq!(v["frames_decoded"], 20, "{v}");
    assert_eq!(v["refused"].as_array().map(Vec::len), Some(0), "{v}");
    let wrong = vcrd_beside_srtp_camera("camera-srtp-wrong", material, |t| {
        t.replace(material, &format!("T{}", &material[1..]))
    })
    .unwrap_err();
    assert_eq!(wrong.trim_end().lines().count(), 1, "{wrong}");
    assert!(
        wrong.contains("no picture") && wrong.contains("SRTP: failed to verify"),
        "{wrong}"
    );
}

#[test]
fn a_wrong_sdp_is_one_line_naming_its_line() {
    let dir = std::env::temp_dir().join(format!("vcrd-camera-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sdp = dir.join("camera.sdp");
    std::fs::write(
        &sdp,
        "v=0\nc=IN IP4 127.0.0.1\nm=video 5004 RTP/AVP 96\na=rtpmap:96 H264/8000\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args(["camera", "--sdp"])
        .arg(&sdp)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("line 4") && err.contains("90000"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `vcrd run --sim` with one real camera, `yard`, its SDP and calibration of `width`×`height`
/// while ffmpeg sends five seconds of 320×240 to it, until the daemon has logged `until` after
/// ffmpeg ended; the run's summary and its recording.
fn run_with_yard_camera(
    tag: &str,
    width: u32,
    height: u32,
    until: &str,
) -> (serde_json::Value, std::path::PathBuf, std::path::PathBuf) {
    let _one = support::one_at_a_time();
    let (dir, port, sdp) = ip_camera(tag);
    let config = dir.join("vcrd.toml");
    let (cx, cy) = (width / 2, height / 2);
    std::fs::write(
        &config,
        format!(
            "[[video.cameras]]\nname = \"yard\"\nrate_hz = 15.0\nsdp = {:?}\n\
             intrinsics = {{ width_px = {width}, height_px = {height}, fx_px = 230.0, fy_px = 230.0, cx_px = {cx}.0, cy_px = {cy}.0 }}\n\
             mount = {{ on = \"site\", eye_m = [2.6, 1.9, 1.6], target_m = [0.9, 0.2, -0.4] }}\n",
            sdp.display().to_string()
        ),
    )
    .unwrap();
    let recording = dir.join("yard.mcap");
    let vcrd = support::Daemon::start(&[
        "run",
        "--sim",
        "--no-live",
        "--config",
        config.to_str().unwrap(),
        "--record",
        recording.to_str().unwrap(),
    ]);
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);
    let mut camera = vcr_tests::ffmpeg_camera(port, 75, None).unwrap();
    assert!(camera.wait().unwrap().success(), "ffmpeg failed");
    vcrd.wait_for(until, |l| l.contains(until).then_some(()));
    (vcrd.interrupt(), sdp, recording)
}

#[test]
fn the_daemon_shows_and_records_a_real_camera_its_configuration_names() {
    if !vcr_tests::ffmpeg() {
        return;
    }
    let (v, sdp, recording) = run_with_yard_camera("ipcam", 320, 240, "the stream stopped");
    let yard = &v["video"][0];
    assert_eq!(yard["name"], "yard", "{v}");
    assert_eq!(yard["source"], sdp.display().to_string());
    assert!(yard["pictures"].as_u64().unwrap() >= 20, "{yard}");
    assert_eq!(yard["wrong_size"], 0, "{yard}");
    assert!(yard["sim"].is_null(), "no simulated camera: {yard}");
    // ffmpeg's stream ended before the run did: it is called stopped, once.
    assert_eq!(yard["stalls"], 1, "{yard}");
    assert!(
        yard["last_error"]
            .as_str()
            .unwrap()
            .starts_with("the stream stopped"),
        "{yard}"
    );
    let rec = record::replay::Recording::from_bytes(&std::fs::read(&recording).unwrap()).unwrap();
    let video =
        rec.protobuf::<foxglove::messages::CompressedVideo>(&record::topics::camera_video("yard"));
    assert!(video.len() >= 20, "{} pictures recorded", video.len());
    let _ = std::fs::remove_dir_all(recording.parent().unwrap());
}

#[test]
fn a_camera_that_sends_another_size_than_its_calibration_is_refused_and_named() {
    if !vcr_tests::ffmpeg() {
        return;
    }
    let (v, _, recording) =
        run_with_yard_camera("ipcam-size", 640, 480, "not the camera's 640×480");
    let yard = &v["video"][0];
    assert_eq!(yard["pictures"], 0, "{yard}");
    assert!(yard["wrong_size"].as_u64().unwrap() >= 20, "{yard}");
    let why = yard["last_error"].as_str().unwrap();
    assert!(why.contains("320×240") && why.contains("640×480"), "{why}");
    let _ = std::fs::remove_dir_all(recording.parent().unwrap());
}

/// GStreamer as a real camera that retransmits: `rtpbin` with `rtprtxsend`, `netsim`
/// dropping 5 % of what leaves it, its SDP offering rtx (`apt`) and NACK feedback. The daemon
/// shows it through that SDP, asks for the lost packets with NACKs to the socket the stream
/// comes from, and takes GStreamer's RTX packets back to the media.
#[test]
fn the_daemon_asks_a_gstreamer_camera_for_lost_packets_and_takes_its_retransmissions() {
    if !vcr_tests::installed("gst-launch-1.0", "--version", "gstreamer1.0-tools") {
        return;
    }
    let Some(python) = vcr_tests::python_with_gstreamer() else {
        return;
    };
    let _one = support::one_at_a_time();
    let (dir, port, sdp) = ip_camera("gstreamer-rtx");
    let mut camera = Command::new(python)
        .arg(vcr_tests::gst_rtx_script())
        .args(["send", "127.0.0.1", &port.to_string(), "12", "0.05"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(camera.stdout.take().unwrap());
    let mut first = String::new();
    std::io::BufRead::read_line(&mut out, &mut first).unwrap();
    let offered: serde_json::Value = serde_json::from_str(&first).unwrap();
    std::fs::write(&sdp, offered["sdp"].as_str().unwrap()).unwrap();
    let config = dir.join("vcrd.toml");
    std::fs::write(
        &config,
        format!(
            "[[video.cameras]]\nname = \"yard\"\nrate_hz = 15.0\nsdp = {:?}\n\
             intrinsics = {{ width_px = 320, height_px = 240, fx_px = 230.0, fy_px = 230.0, cx_px = 160.0, cy_px = 120.0 }}\n\
             mount = {{ on = \"site\", eye_m = [2.6, 1.9, 1.6], target_m = [0.9, 0.2, -0.4] }}\n",
            sdp.display().to_string()
        ),
    )
    .unwrap();
    let vcrd = support::Daemon::start(&[
        "run",
        "--sim",
        "--no-live",
        "--no-record",
        "--config",
        config.to_str().unwrap(),
    ]);
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);
    std::io::Write::write_all(camera.stdin.as_mut().unwrap(), b"go\n").unwrap();
    let mut last = String::new();
    std::io::BufRead::read_line(&mut out, &mut last).unwrap();
    assert!(
        camera.wait().unwrap().success(),
        "GStreamer's camera failed"
    );
    vcrd.wait_for("the stream stopped", |l| {
        l.contains("the stream stopped").then_some(())
    });
    let v = vcrd.interrupt();
    let sent: serde_json::Value = serde_json::from_str(&last).unwrap();
    let yard = &v["video"][0];
    eprintln!("GStreamer: {sent}\nthe daemon: {yard}");
    assert_eq!(sent["errors"], serde_json::json!([]), "{sent}");
    let n = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    let asked = &yard["nack"];
    assert!(n(&asked["nacks"]) > 0, "{yard}");
    assert!(
        n(&sent["num-rtx-requests"]) > 0,
        "GStreamer was asked nothing: {sent}"
    );
    assert!(
        n(&sent["num-rtx-packets"]) > 0,
        "GStreamer sent nothing again: {sent}"
    );
    // What GStreamer sent again came back as media (none of it refused), and the round trip
    // its answers measured is loopback's.
    assert!(n(&asked["retransmitted"]) > 0, "{yard}");
    assert!(
        n(&asked["retransmitted"]) <= n(&sent["num-rtx-packets"]),
        "{yard}"
    );
    assert!(
        asked["round_trip_ms"].as_f64().is_some_and(|r| r < 100.0),
        "{yard}"
    );
    assert_eq!(asked["suspended"], false, "{yard}");
    // Every gap closed (an answer netsim drops is asked for again) but at most one: about
    // nine of twelve seconds' 180 packets are dropped, and one in the camera's last moments
    // may find it gone before its answer (once in CI a run's single loss stayed lost).
    // Without the requests all nine stay lost.
    assert!(n(&asked["expired"]) <= 1, "{yard}");
    assert!(n(&yard["receiver"]["lost"]) <= 1, "{yard}");
    assert!(n(&yard["pictures"]) >= 150, "{yard}");
    let _ = std::fs::remove_dir_all(&dir);
}
