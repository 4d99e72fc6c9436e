//! vcr's camera streams against an independent implementation, ffmpeg: it receives vcr's RTP
//! through the SDP vcr writes and decodes it (frame count, size, PSNR against the frames
//! sent), and it sends a stream as an IP camera would, which vcr receives and decodes. Skipped
//! where ffmpeg is missing, unless `VCR_REQUIRE_CLIENTS` is set (CI sets it).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::net::UdpSocket;
use std::time::Duration;

use video::codec::{EncoderSettings, H264Decoder, H264Encoder};
use video::sdp::StreamDescription;
use video::stream::{PAYLOAD_TYPE, RtpReceiver, RtpSender};

#[test]
fn ffmpeg_receives_and_decodes_vcrs_stream_through_its_sdp() {
    if !vcr_tests::ffmpeg() {
        return;
    }
    let (w, h, frames) = (640u32, 480u32, 30usize);
    let dir = std::env::temp_dir().join(format!("vcr-video-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = vcr_tests::free_udp_port();
    let sdp = StreamDescription::of_camera("vcr site camera", ([127, 0, 0, 1], port).into());
    let sdp_path = dir.join("camera.sdp");
    std::fs::write(&sdp_path, sdp.write()).unwrap();
    let child = vcr_tests::ffmpeg_receive(&sdp_path, frames).unwrap();
    vcr_tests::wait_until_udp_bound("127.0.0.1", port);
    let mut enc = H264Encoder::new(w, h, &EncoderSettings::for_rate(15.0)).unwrap();
    let mut tx = RtpSender::new(0x5eed);
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut sent = Vec::new();
    let mut bytes = 0;
    // One frame more than ffmpeg is asked for: it closes a frame when the next begins.
    for k in 0..=frames as u32 {
        let rgb = vcr_tests::moving_picture(w, h, k);
        let Some(au) = enc.encode(&rgb, false).unwrap() else {
            continue;
        };
        for p in tx.packetize(&au.annexb, u64::from(k) * 66_667).unwrap() {
            bytes += p.len();
            socket.send_to(&p, ("127.0.0.1", port)).unwrap();
            // A paced sender, as a camera is: loopback's buffers are not a jitter buffer.
            std::thread::sleep(Duration::from_micros(300));
        }
        sent.push(rgb);
    }
    let out = vcr_tests::ffmpeg_output(child).unwrap();
    let worst = vcr_tests::psnr_of_frames(&out, frames, (w, h), &sent)
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    let kbit_s = bytes as f64 * 8.0 / (sent.len() as f64 / 15.0) / 1e3;
    eprintln!(
        "ffmpeg decoded {frames} frames of {w}×{h}: worst PSNR {worst:.1} dB, {kbit_s:.0} kbit/s at 15 frames/s"
    );
    assert!(worst >= 35.0, "worst PSNR {worst:.1} dB");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn vcr_receives_and_decodes_a_stream_ffmpeg_sends_as_an_ip_camera() {
    if !vcr_tests::ffmpeg() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("vcr-camera-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let port = socket.local_addr().unwrap().port();
    let sdp_path = dir.join("camera.sdp");
    let mut child = vcr_tests::ffmpeg_camera(port, 45, Some(&sdp_path)).unwrap();
    let mut rx = RtpReceiver::new(PAYLOAD_TYPE);
    let mut dec = H264Decoder::new().unwrap();
    let mut decoded = Vec::new();
    let mut buf = [0u8; 2048];
    while let Ok(n) = socket.recv(&mut buf) {
        if let Ok(Some(frame)) = rx.push(&buf[..n])
            && let Ok(Some(pic)) = dec.decode(&frame.annexb)
        {
            decoded.push((pic.width, pic.height));
        }
        if decoded.len() >= 44 {
            break;
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success());
    // The SDP ffmpeg wrote describes what vcr received.
    let d = StreamDescription::parse(&std::fs::read_to_string(&sdp_path).unwrap()).unwrap();
    assert_eq!(
        (d.port, d.payload_type, d.packetization_mode),
        (port, 96, 1)
    );
    eprintln!(
        "vcr decoded {} frames from ffmpeg: {:?}",
        decoded.len(),
        rx.stats
    );
    assert!(
        decoded.len() >= 44,
        "{} frames, {:?}",
        decoded.len(),
        rx.stats
    );
    assert!(decoded.iter().all(|s| *s == (320, 240)));
    assert_eq!(rx.stats.lost, 0);
    let _ = std::fs::remove_dir_all(&dir);
}
