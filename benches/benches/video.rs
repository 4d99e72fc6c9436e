//! Video benchmarks: group `video` with `encode_640x480` (one site-camera frame to H.264, a P
//! frame of a moving picture), `decode_key_and_p_640x480` (a key frame and the P frame after it back to RGB), `packetize`
//! (one access unit to RTP datagrams), `receive` (the datagrams back to an access unit),
//! `silhouette_640x480` (the robot's parts rasterized through the site camera) and
//! `overlay_error_640x480` (that outline matched against a picture's edges).
//! A camera at 15 frames/s has 66.7 ms for each frame.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use video::codec::{EncoderSettings, H264Decoder, H264Encoder};
use video::stream::{PAYLOAD_TYPE, RtpReceiver, RtpSender};

const W: u32 = 640;
const H: u32 = 480;

fn video(c: &mut Criterion) {
    let settings = EncoderSettings::for_rate(15.0);
    let Ok(mut enc) = H264Encoder::new(W, H, &settings) else {
        return;
    };
    let frames: Vec<Vec<u8>> = (0..16)
        .map(|k| vcr_tests::moving_picture(W, H, k))
        .collect();
    // A key frame, then P frames, as a stream runs.
    let mut units = Vec::new();
    for f in &frames {
        if let Ok(Some(au)) = enc.encode(f, false) {
            units.push(au.annexb);
        }
    }
    let mut g = c.benchmark_group("video");
    let mut k = 0usize;
    g.bench_function("encode_640x480", |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            black_box(enc.encode(&frames[k], false).ok())
        });
    });
    g.bench_function("decode_key_and_p_640x480", |b| {
        b.iter_batched(
            || H264Decoder::new().ok(),
            |dec| {
                let mut dec = dec?;
                // The key frame and the P frame after it: a P frame needs its reference.
                let _ = dec.decode(&units[0]);
                black_box(dec.decode(&units[1]).ok())
            },
            criterion::BatchSize::SmallInput,
        );
    });
    let mut tx = RtpSender::new(1);
    g.bench_function("packetize", |b| {
        b.iter(|| black_box(tx.packetize(&units[1], 0).ok()));
    });
    let packets = RtpSender::new(2)
        .packetize(&units[1], 0)
        .unwrap_or_default();
    g.bench_function("receive", |b| {
        b.iter_batched(
            || RtpReceiver::new(PAYLOAD_TYPE),
            |mut rx| {
                for p in &packets {
                    let _ = black_box(rx.push(p));
                }
            },
            criterion::BatchSize::SmallInput,
        );
    });
    overlay(&mut g);
    g.finish();
}

/// The overlay measurement's two steps on the site camera, the robot at home.
fn overlay(g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>) {
    use optics::overlay::{overlay_error, robot_triangles, silhouette};
    let (Ok(robot), Ok(meshes)) = (kinematics::Robot::builtin(), assets::Meshes::load(None)) else {
        return;
    };
    let camera = optics::camera::default_cameras().remove(0);
    let q = robot.home();
    let camera_from_base = camera.base_from_camera(q.swing_rad).inverse();
    let triangles = robot_triangles(&robot, |n| meshes.get(n), &q, &camera_from_base);
    g.bench_function("silhouette_640x480", |b| {
        b.iter(|| black_box(silhouette(&camera.intrinsics, &triangles)));
    });
    let s = silhouette(&camera.intrinsics, &triangles);
    let picture = vcr_tests::moving_picture(W, H, 0);
    g.bench_function("overlay_error_640x480", |b| {
        b.iter(|| black_box(overlay_error(&s, &picture, W, H)));
    });
}

criterion_group!(benches, video);
criterion_main!(benches);
