//! The simulated cameras against an independent receiver: ffmpeg takes a rendered camera's
//! stream through the SDP vcr writes for it and decodes it; frame count, size and PSNR against
//! the frames the simulator rendered. Skipped without ffmpeg or a Vulkan driver, unless
//! `VCR_REQUIRE_CLIENTS` is set (CI sets it).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::UdpSocket;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use kinematics::Robot;
use optics::camera::default_cameras;
use site_sensors::{CameraOptions, SiteCameras, SiteSample};
use video::sdp::StreamDescription;
use wire::conditioner::Impairment;

#[test]
fn ffmpeg_decodes_the_rendered_site_camera_through_vcrs_sdp() {
    if !vcr_tests::ffmpeg() || !vcr_tests::graphics() {
        return;
    }
    let frames = 30;
    let dir = std::env::temp_dir().join(format!("vcr-camera-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap().port()
    };
    let peer = ([127, 0, 0, 1], port).into();
    let camera = default_cameras().remove(0);
    let sdp = dir.join("site.sdp");
    std::fs::write(
        &sdp,
        StreamDescription::of_camera(&camera.name, peer).write(),
    )
    .unwrap();
    let child = vcr_tests::ffmpeg_receive(&sdp, frames).unwrap();
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);

    let robot = Robot::builtin().unwrap();
    let (tap, rendered) = sync_channel(1024);
    let (w, h) = (camera.intrinsics.width_px, camera.intrinsics.height_px);
    let options = CameraOptions {
        cameras: vec![camera],
        peers: vec![peer],
        key: None,
        impairment: Impairment::delay(100.0),
        radio: None,
        seed: 1,
        bitrate_bps: 800_000,
        rate_control: None,
        // As the daemon's simulated cameras render by default.
        msaa_samples: 1,
        tap: Some(tap),
    };
    let start = Instant::now();
    let home = robot.home();
    let cams = SiteCameras::start(robot, options, move || {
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
    let out = vcr_tests::ffmpeg_output(child).unwrap();
    let stats = cams.stop();
    let sent: Vec<Vec<u8>> = rendered
        .try_iter()
        .filter(|r| r.sent)
        .take(frames)
        .map(|r| r.rgb.to_vec())
        .collect();
    let psnr = vcr_tests::psnr_of_frames(&out, frames, (w, h), &sent);
    let worst = psnr.iter().copied().fold(f64::INFINITY, f64::min);
    let kbit_s = stats[0].bytes as f64 * 8.0 / (stats[0].frames_rendered as f64 / 15.0) / 1e3;
    eprintln!(
        "ffmpeg decoded {frames} rendered frames of {w}×{h}: worst PSNR {worst:.1} dB, \
         {kbit_s:.0} kbit/s; {:?}",
        stats[0]
    );
    assert!(worst >= 35.0, "worst PSNR {worst:.1} dB: {psnr:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
