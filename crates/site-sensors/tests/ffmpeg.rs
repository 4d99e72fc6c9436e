//! The simulated cameras against independent receivers: ffmpeg, and GStreamer's `srtpdec`,
//! take a rendered camera's stream through the SDP vcr writes for it and decode it — as plain
//! RTP, and as SRTP with the key the SDP states (`a=crypto`); frame count, size and PSNR
//! against the frames the simulator rendered, with the cameras' repairs (payload type 127,
//! which the SDP does not name) passed over. Skipped without ffmpeg, GStreamer or a Vulkan
//! driver, unless `VCR_REQUIRE_CLIENTS` is set (CI sets it).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, sync_channel};
use std::time::Instant;

use base64::Engine as _;
use kinematics::Robot;
use optics::camera::default_cameras;
use site_sensors::{CameraOptions, Rendered, SiteCameras, SiteSample};
use wire::auth::Key;
use wire::conditioner::Impairment;

const FRAMES: usize = 30;

/// A free UDP port on loopback.
fn free_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.local_addr().unwrap().port()
}

/// The site camera rendering the machine swinging, sent to `peer` (SRTP with `key`), with
/// every rendered frame tapped: its first frame once `go` is set (the machine sends nothing
/// before), so that a receiver started from its SDP sees the stream from its first key frame.
fn site_camera(
    peer: SocketAddr,
    key: Option<Key>,
) -> (SiteCameras, Receiver<Rendered>, (u32, u32), Arc<AtomicBool>) {
    site_camera_over(peer, key, 100.0)
}

/// As [`site_camera`], its link `delay_ms` each way.
fn site_camera_over(
    peer: SocketAddr,
    key: Option<Key>,
    delay_ms: f64,
) -> (SiteCameras, Receiver<Rendered>, (u32, u32), Arc<AtomicBool>) {
    let robot = Robot::builtin().unwrap();
    let (tap, rendered) = sync_channel(1024);
    let camera = default_cameras().remove(0);
    let size = (camera.intrinsics.width_px, camera.intrinsics.height_px);
    let options = CameraOptions {
        cameras: vec![camera],
        peers: vec![peer],
        key,
        impairment: Impairment::delay(delay_ms),
        radio: None,
        seed: 1,
        bitrate_bps: 800_000,
        temporal_layers: 2,
        rate_control: None,
        // With the repairs vcr sends by default: a standard receiver passes them over.
        fec: Some(video::fec::FecConfig::default()),
        nack: Some(video::rtx::NackConfig::default()),
        // As the daemon's simulated cameras render by default.
        msaa_samples: 1,
        tap: Some(tap),
    };
    let start = Instant::now();
    let home = robot.home();
    let go = Arc::new(AtomicBool::new(false));
    let going = go.clone();
    let cams = SiteCameras::start(robot, options, move || {
        if !going.load(Ordering::SeqCst) {
            return None;
        }
        let t = start.elapsed().as_secs_f64();
        let mut joints = home;
        joints.swing_rad += 0.4 * (0.7 * t).sin();
        joints.arm_rad += 0.1 * t.sin();
        Some(SiteSample {
            t_us: (t * 1e6) as u64,
            joints,
            bricks: vec![[0.9, 0.0, 0.0, 0.3]],
            grasped: false,
        })
    })
    .unwrap();
    (cams, rendered, size, go)
}

/// The worst PSNR of the frames a receiver decoded (`out`, raw RGB) against the first
/// [`FRAMES`] sent.
fn worst_psnr(out: &[u8], rendered: &Receiver<Rendered>, size: (u32, u32)) -> f64 {
    let sent: Vec<Vec<u8>> = rendered
        .try_iter()
        .filter(|r| r.sent)
        .take(FRAMES)
        .map(|r| r.rgb.to_vec())
        .collect();
    let psnr = vcr_tests::psnr_of_frames(out, FRAMES, size, &sent);
    psnr.iter().copied().fold(f64::INFINITY, f64::min)
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vcr-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// ffmpeg receives the site camera (SRTP with `key`) through the SDP the cameras write.
fn ffmpeg_decodes_the_site_camera(key: Option<Key>) {
    if !vcr_tests::ffmpeg() || !vcr_tests::graphics() {
        return;
    }
    let dir = scratch(if key.is_some() {
        "camera-ffmpeg-srtp"
    } else {
        "camera-ffmpeg"
    });
    let port = free_port();
    // The SDP is the sender's (its SSRC and key): the cameras are made first, and send once
    // ffmpeg listens.
    let (cams, rendered, size, go) = site_camera(([127, 0, 0, 1], port).into(), key);
    let text = cams.sdp(0).unwrap();
    let sdp = dir.join("site.sdp");
    std::fs::write(&sdp, &text).unwrap();
    let child = vcr_tests::ffmpeg_receive(&sdp, FRAMES).unwrap();
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);
    go.store(true, Ordering::SeqCst);
    let out = vcr_tests::ffmpeg_output(child).unwrap();
    let stats = cams.stop();
    let worst = worst_psnr(&out, &rendered, size);
    eprintln!(
        "ffmpeg decoded {FRAMES} rendered frames of {}×{}: worst PSNR {worst:.1} dB; {:?}\n{text}",
        size.0, size.1, stats[0]
    );
    assert!(worst >= 35.0, "worst PSNR {worst:.1} dB");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ffmpeg_decodes_the_rendered_site_camera_through_vcrs_sdp() {
    ffmpeg_decodes_the_site_camera(None);
}

#[test]
fn ffmpeg_decodes_the_srtp_site_camera_with_the_key_vcrs_sdp_states() {
    ffmpeg_decodes_the_site_camera(Some(Key::generate().unwrap()));
}

/// A GStreamer pipeline receiving the SRTP stream an SDP describes — its port, payload type,
/// SSRC and key read from the SDP's lines here, not by vcr's parser — through `srtpdec`,
/// decoding it and writing its first `frames` pictures as raw RGB to `out`.
fn gstreamer_receive(sdp: &str, frames: usize, out: &Path) -> Child {
    let line = |prefix: &str| {
        sdp.lines()
            .find_map(|l| l.trim_end().strip_prefix(prefix).map(str::to_owned))
            .unwrap_or_else(|| panic!("no {prefix} line in\n{sdp}"))
    };
    let media = line("m=video ");
    let f: Vec<&str> = media.split_whitespace().collect();
    assert_eq!(f[1], "RTP/SAVP", "{sdp}");
    let (port, payload) = (f[0], f[2]);
    let crypto = line("a=crypto:");
    let f: Vec<&str> = crypto.split_whitespace().collect();
    assert_eq!(f[1], "AES_CM_128_HMAC_SHA1_80", "{sdp}");
    let material = base64::engine::general_purpose::STANDARD
        .decode(f[2].strip_prefix("inline:").unwrap())
        .unwrap();
    let hex: String = material.iter().map(|b| format!("{b:02x}")).collect();
    let ssrc = line("a=ssrc:");
    let ssrc = ssrc.split_whitespace().next().unwrap();
    let caps = format!(
        "application/x-srtp,media=video,clock-rate=90000,encoding-name=H264,payload={payload},\
         ssrc=(uint){ssrc},srtp-key=(buffer){hex},srtp-cipher=aes-128-icm,srtp-auth=hmac-sha1-80,\
         srtcp-cipher=aes-128-icm,srtcp-auth=hmac-sha1-80,roc=(uint)0"
    );
    Command::new("gst-launch-1.0")
        .arg("-q")
        .args(["udpsrc", &format!("port={port}"), "address=127.0.0.1"])
        .arg(format!("caps={caps}"))
        .args(["!", "srtpdec", "!", "rtph264depay", "!", "avdec_h264"])
        .args(["!", "videoconvert", "!", "video/x-raw,format=RGB"])
        .args(["!", "identity", &format!("eos-after={}", frames + 1)])
        .args(["!", "filesink"])
        .arg(format!("location={}", out.display()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn gstreamer_srtpdec_decodes_the_srtp_site_camera_through_vcrs_sdp() {
    if !vcr_tests::installed("gst-launch-1.0", "--version", "gstreamer1.0-tools")
        || !vcr_tests::graphics()
    {
        return;
    }
    let dir = scratch("camera-gstreamer");
    let port = free_port();
    let key = Key::generate().unwrap();
    let (cams, rendered, size, go) = site_camera(([127, 0, 0, 1], port).into(), Some(key));
    let text = cams.sdp(0).unwrap();
    let file = dir.join("frames.rgb");
    let child = gstreamer_receive(&text, FRAMES, &file);
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);
    go.store(true, Ordering::SeqCst);
    let output = child.wait_with_output().unwrap();
    let stats = cams.stop();
    assert!(
        output.status.success(),
        "gst-launch-1.0: {}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let out = std::fs::read(&file).unwrap();
    let worst = worst_psnr(&out, &rendered, size);
    eprintln!(
        "GStreamer's srtpdec: {FRAMES} frames decoded, worst PSNR {worst:.1} dB; {:?}",
        stats[0]
    );
    // GStreamer's own YUV to RGB conversion (videoconvert's, not the decoder's) costs a
    // couple of dB against the rendered frames; a wrong key or frame would read under 15.
    assert!(worst >= 30.0, "worst PSNR {worst:.1} dB");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Pictures the retransmissions' test takes: four seconds of the site camera, for losses
/// enough that each count it judges is far from none.
const RTX_FRAMES: usize = 60;

/// GStreamer's `rtpbin` receives the site camera through the SDP vcr writes, 5 % of its
/// packets dropped by `netsim`: its jitter buffer asks for them (RTCP NACKs to the cameras'
/// socket), the camera sends them again as RTX packets (RFC 4588), `rtprtxreceive` takes
/// them back to the media, and the pictures decode.
#[test]
fn gstreamer_asks_the_site_camera_for_lost_packets_and_gets_them_as_rtx() {
    if !vcr_tests::installed("gst-launch-1.0", "--version", "gstreamer1.0-tools")
        || !vcr_tests::graphics()
    {
        return;
    }
    let Some(python) = vcr_tests::python_with_gstreamer() else {
        return;
    };
    let dir = scratch("camera-gstreamer-rtx");
    let port = free_port();
    let (cams, rendered, size, go) = site_camera_over(([127, 0, 0, 1], port).into(), None, 10.0);
    let sdp = dir.join("site.sdp");
    std::fs::write(&sdp, cams.sdp(0).unwrap()).unwrap();
    let out = dir.join("frames.rgb");
    let child = Command::new(python)
        .arg(vcr_tests::gst_rtx_script())
        .args(["receive", sdp.to_str().unwrap()])
        .arg(cams.feedback_address().port().to_string())
        .arg(RTX_FRAMES.to_string())
        .arg(&out)
        .arg("0.05")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);
    go.store(true, Ordering::SeqCst);
    let output = child.wait_with_output().unwrap();
    let stats = cams.stop();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{}\n{stdout}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let counts: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let sent = stats[0].retransmissions;
    eprintln!("GStreamer: {counts}; the camera: {sent:?}");
    assert_eq!(counts["errors"], serde_json::json!([]), "{counts}");
    let n = |k: &str| counts[k].as_u64().unwrap_or(0);
    assert!(
        n("num-rtx-requests") > 0,
        "GStreamer asked for nothing: {counts}"
    );
    assert!(sent.nacks > 0 && sent.resent > 0, "{sent:?}");
    // Every packet asked for that the camera still kept was sent again (once: a number asked
    // for twice within 10 ms is answered once, counted as repeated; none was over the share,
    // as 5 % of the media is far below half), and GStreamer took them back to the media: not
    // all (netsim drops a twentieth of them too, and those sent as GStreamer stops never
    // arrive), and none it was not sent.
    assert_eq!(sent.throttled, 0, "{sent:?}");
    assert_eq!(
        sent.resent + sent.unknown + sent.repeated,
        sent.asked,
        "{sent:?}"
    );
    assert!(sent.unknown * 10 <= sent.asked, "{sent:?}");
    let taken = n("num-rtx-assoc-packets");
    assert!(
        taken > 0 && taken <= sent.resent,
        "retransmissions taken: {counts}, of {sent:?}"
    );
    assert!(
        n("rtx-success-count") > 0,
        "no retransmission in time: {counts}"
    );
    // A picture a loss still broke is concealed or passed over, so the decoded frames are
    // judged each against the rendered frame it is nearest, not by their order. (GStreamer's
    // session sends fewer NACKs than its jitter buffer asks for, so some losses stay lost
    // until the key frame its decoder's request brings: how many is GStreamer's part.)
    let decoded = std::fs::read(&out).unwrap();
    let sent: Vec<Vec<u8>> = rendered
        .try_iter()
        .filter(|r| r.sent)
        .map(|r| r.rgb.to_vec())
        .collect();
    let frame = (size.0 * size.1 * 3) as usize;
    assert_eq!(
        decoded.len(),
        RTX_FRAMES * frame,
        "{} bytes decoded",
        decoded.len()
    );
    let nearest: Vec<f64> = decoded
        .chunks_exact(frame)
        .map(|got| {
            sent.iter()
                .filter_map(|want| video::codec::psnr_db(got, want))
                .fold(0.0, f64::max)
        })
        .collect();
    let good = nearest.iter().filter(|p| **p >= 30.0).count();
    eprintln!(
        "{RTX_FRAMES} frames decoded, each against its nearest rendered frame: {nearest:.1?} dB"
    );
    assert!(
        good * 2 >= RTX_FRAMES,
        "{good} of {RTX_FRAMES} pictures at 30 dB or more"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
