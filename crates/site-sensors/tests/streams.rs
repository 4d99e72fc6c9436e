//! The simulated cameras end to end on loopback: rendered frames come back through RTP and the
//! decoder close to what was rendered, within the bitrate, stamped with the truth's time and no
//! earlier than the link's delay; with a key every packet is SRTP under the camera's key and
//! opens only with it, once.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::net::UdpSocket;
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use kinematics::Robot;
use optics::camera::default_cameras;
use site_sensors::{CameraOptions, Rendered, SiteCameras, SiteSample};
use video::codec::{H264Decoder, psnr_db};
use video::srtp::SrtpReceiver;
use video::stream::RtpReceiver;
use wire::auth::Key;
use wire::conditioner::Impairment;

/// The machine swinging and lifting slowly, on a clock that starts at 1 s.
fn moving_site(robot: &Robot) -> impl Fn() -> Option<SiteSample> + Send + 'static {
    let start = Instant::now();
    let home = robot.home();
    move || {
        let t = start.elapsed().as_secs_f64();
        let mut joints = home;
        joints.swing_rad += 0.3 * (0.8 * t).sin();
        joints.boom_rad += 0.1 * (0.5 * t).sin();
        Some(SiteSample {
            t_us: 1_000_000 + (t * 1e6) as u64,
            joints,
            bricks: vec![[0.9, 0.0, 0.0, 0.2]],
            grasped: false,
        })
    }
}

struct Received {
    /// Capture time → PSNR against the frame rendered then.
    psnr_db: Vec<f64>,
    bytes: u64,
    first_arrival: Option<Instant>,
}

fn receive(
    socket: &UdpSocket,
    frames: usize,
    mut srtp: Option<SrtpReceiver>,
    rendered: &std::sync::mpsc::Receiver<Rendered>,
    camera: usize,
) -> Received {
    socket
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut rx = RtpReceiver::new(96);
    let mut decoder = H264Decoder::new().unwrap();
    let mut truth: HashMap<u64, Rendered> = HashMap::new();
    let mut out = Received {
        psnr_db: Vec::new(),
        bytes: 0,
        first_arrival: None,
    };
    let mut buf = vec![0u8; 2048];
    while out.psnr_db.len() < frames {
        let n = socket.recv(&mut buf).expect("a packet within 30 s");
        out.first_arrival.get_or_insert_with(Instant::now);
        out.bytes += n as u64;
        let datagram = match &mut srtp {
            Some(o) => o
                .unprotect(&buf[..n])
                .expect("protected with the camera's key"),
            None => buf[..n].to_vec(),
        };
        let Some(frame) = rx.push(&datagram).unwrap() else {
            continue;
        };
        let Some(picture) = decoder.decode(&frame.annexb).unwrap() else {
            continue;
        };
        let at = frame
            .capture_us
            .expect("the capture time travels with the frame");
        while !truth.contains_key(&at) {
            let r = rendered.recv_timeout(Duration::from_secs(30)).unwrap();
            if r.camera == camera {
                truth.insert(r.capture_us, r);
            }
        }
        out.psnr_db
            .push(psnr_db(&picture.rgb, &truth[&at].rgb).expect("the same size"));
    }
    out
}

fn options(peers: Vec<std::net::SocketAddr>, key: Option<Key>) -> CameraOptions {
    let mut cameras = default_cameras();
    cameras.truncate(peers.len());
    CameraOptions {
        cameras,
        peers,
        key,
        impairment: Impairment::delay(150.0),
        radio: None,
        seed: 3,
        bitrate_bps: 800_000,
        temporal_layers: 2,
        rate_control: None,
        fec: None,
        nack: None,
        msaa_samples: 4,
        tap: None,
    }
}

#[test]
fn rendered_frames_come_back_close_within_the_bitrate_after_the_delay() {
    if !vcr_tests::graphics() {
        return;
    }
    let robot = Robot::builtin().unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let (tap, rendered) = sync_channel(256);
    let o = CameraOptions {
        tap: Some(tap),
        ..options(vec![socket.local_addr().unwrap()], None)
    };
    let started = Instant::now();
    let cams = SiteCameras::start(robot.clone(), o, moving_site(&robot)).unwrap();
    let got = receive(&socket, 30, None, &rendered, 0);
    let stats = cams.stop();
    let elapsed = got.first_arrival.unwrap() - started;
    assert!(
        elapsed >= Duration::from_millis(150),
        "the first packet came {elapsed:?} after the start, inside the link's delay"
    );
    let worst = got.psnr_db.iter().copied().fold(f64::INFINITY, f64::min);
    let frames = got.psnr_db.len() as f64;
    let kbit_s = got.bytes as f64 * 8.0 / (frames / 15.0) / 1e3;
    eprintln!(
        "{} frames, worst PSNR {worst:.1} dB, {kbit_s:.0} kbit/s, {:?}",
        got.psnr_db.len(),
        stats[0]
    );
    assert!(worst >= 35.0, "worst PSNR {worst:.1} dB");
    assert!(kbit_s <= 1000.0, "{kbit_s:.0} kbit/s");
}

#[test]
fn with_a_key_every_packet_is_srtp_under_the_cameras_key_and_opens_only_with_it() {
    if !vcr_tests::graphics() {
        return;
    }
    let robot = Robot::builtin().unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let key = Key::generate().unwrap();
    let (tap, rendered) = sync_channel(256);
    let o = CameraOptions {
        tap: Some(tap),
        impairment: Impairment::default(),
        ..options(vec![socket.local_addr().unwrap()], Some(key.clone()))
    };
    let name = o.cameras[0].name.clone();
    let cams = SiteCameras::start(robot.clone(), o, moving_site(&robot)).unwrap();
    let keys = site_sensors::camera_keys(&key, &name).unwrap();
    let got = receive(
        &socket,
        5,
        Some(SrtpReceiver::new(&keys).unwrap()),
        &rendered,
        0,
    );
    assert_eq!(got.psnr_db.len(), 5);
    let mut buf = [0u8; 2048];
    let n = socket.recv(&mut buf).unwrap();
    let packet = &buf[..n];
    // Another link's key, or another camera's under this one, opens none of it.
    let stranger = site_sensors::camera_keys(&Key::generate().unwrap(), &name).unwrap();
    assert!(
        SrtpReceiver::new(&stranger)
            .unwrap()
            .unprotect(packet)
            .is_err()
    );
    let cab = site_sensors::camera_keys(&key, "cab").unwrap();
    assert!(SrtpReceiver::new(&cab).unwrap().unprotect(packet).is_err());
    let mut right = SrtpReceiver::new(&keys).unwrap();
    let n = socket.recv(&mut buf).unwrap();
    right.unprotect(&buf[..n]).unwrap();
    assert!(right.unprotect(&buf[..n]).is_err(), "a replayed packet");
    cams.stop();
}

#[test]
fn a_stream_beyond_loopback_without_a_key_refuses_to_start() {
    let robot = Robot::builtin().unwrap();
    let o = options(vec!["192.0.2.7:5004".parse().unwrap()], None);
    let err = SiteCameras::start(robot.clone(), o, moving_site(&robot)).unwrap_err();
    assert!(err.to_string().contains("beyond loopback"), "{err}");
}

#[test]
fn a_picture_loss_indication_brings_a_key_frame_before_the_periodic_one() {
    if !vcr_tests::graphics() {
        return;
    }
    let robot = Robot::builtin().unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let o = CameraOptions {
        impairment: Impairment::default(),
        ..options(vec![socket.local_addr().unwrap()], None)
    };
    let cams = SiteCameras::start(robot.clone(), o, moving_site(&robot)).unwrap();
    let mut rx = RtpReceiver::new(96);
    let mut buf = vec![0u8; 2048];
    // Frames in order of arrival, and whether each was a key frame.
    let mut keys = Vec::new();
    let mut asked_at = None;
    while keys.len() < 14 {
        let (n, from) = socket.recv_from(&mut buf).unwrap();
        let Some(frame) = rx.push(&buf[..n]).unwrap() else {
            continue;
        };
        keys.push(frame.key);
        if keys.len() == 2 {
            // As a receiver does after a loss: ask for a key frame.
            let pli = video::stream::picture_loss_indication(1, rx.ssrc().unwrap());
            socket.send_to(&pli, from).unwrap();
            asked_at = Some(keys.len());
        }
        if asked_at.is_some() && keys.len() > 2 && frame.key {
            break;
        }
    }
    let stats = cams.stop();
    let first_key_after = keys.iter().skip(2).position(|k| *k).map(|p| p + 2);
    assert!(keys[0], "the stream starts with a key frame: {keys:?}");
    // The periodic key frame is the 16th (one a second at 15 frames/s).
    assert!(
        first_key_after.is_some_and(|k| k < 10),
        "no key frame soon after the request: {keys:?}"
    );
    assert_eq!(stats[0].key_requests, 1, "{:?}", stats[0]);
}
