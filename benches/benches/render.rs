//! Renderer benchmarks: group `render` with `frame_1280x720_msaa4` and `frame_640x360` (4×
//! MSAA), each a whole frame: upload of the poses, shadow and main passes, readback.
//! Runs on whatever adapter wgpu finds (lavapipe in CI; a GPU where there is one).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, Vector3};
use render::{FrameSpec, Renderer};

fn render(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let parts = collision::parts::generate(robot.description());
    let mut renderer =
        match Renderer::new(|n| parts.iter().find(|p| p.name == n).map(|p| p.mesh.clone())) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("render benchmarks skipped: {e}");
                return;
            }
        };
    eprintln!("render benchmarks on {:?}", renderer.adapter_info());
    let m = MachineJoints {
        swing_rad: 0.1,
        boom_rad: 0.4,
        arm_rad: -1.7,
        wrist_pitch_rad: -0.3,
        opening_rad: 0.4,
    };
    let mut ghost = robot.chain_angles(&m);
    ghost[0] -= 0.2;
    let base = FrameSpec {
        width: 1280,
        height: 720,
        msaa_samples: 4,
        camera: render::CameraName::Operator,
        joints_rad: robot.chain_angles(&m),
        opening_rad: m.opening_rad,
        ghost: Some((ghost, 0.5)),
        bricks: vec![Isometry3::new(
            Vector3::new(1.1, 0.0, 0.2),
            Vector3::y() * 0.4,
        )],
    };
    let small = FrameSpec {
        width: 640,
        height: 360,
        ..base.clone()
    };
    let mut g = c.benchmark_group("render");
    g.sample_size(20);
    let mut k = 0.0_f64;
    for (name, spec) in [("frame_1280x720_msaa4", base), ("frame_640x360", small)] {
        let mut spec = spec;
        g.bench_function(name, |b| {
            b.iter(|| {
                // A different pose each frame, as in the live display.
                k += 1e-3;
                spec.joints_rad[0] = 0.1 + k.sin() * 0.2;
                render::render_frame(&mut renderer, &robot, black_box(&spec)).map(|i| i.rgba.len())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
