//! Renderer benchmarks: group `render` with `frame_1280x720_msaa4` and `frame_640x360` (4×
//! MSAA), each a whole headless frame: upload of the poses, shadow and main passes, readback;
//! and the window's scene as it draws it — into a BGRA sRGB texture like a surface's, waited
//! for but not read back — with and without MSAA and shadows, with the floor kept between
//! frames (the default) and drawn in full (`_floor_drawn`), and its gripper close-up; and
//! `window_frame_1280x720`, the window's whole frame offscreen (scene, close-up, HUD) as the
//! window draws it, with the MSAA it picks for the adapter; and the scene over a camera's
//! picture (`over_video_1280x720_shaded` against `_outline`: the overlays as solids and as
//! edges, MSAA and shadows off as the window has them there in software).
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
    window_scene(&mut g, &mut renderer, &robot, &spec_for_window(&robot, &m));
    window_frame(&mut g, &robot, &m);
    over_video(&mut g, &mut renderer, &robot, &m);
    g.finish();
}

/// The window's whole frame, offscreen.
fn window_frame(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    robot: &Robot,
    m: &MachineJoints,
) {
    let options = window::WindowConfig::default().options(
        "bench".into(),
        control::safety::SafetyConfig::default(),
        None,
    );
    let mut display = match window::Offscreen::new(robot.clone(), options) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("window frame benchmark skipped: {e}");
            return;
        }
    };
    let mut tick = control::records::TickRecord {
        virtual_q: Some(*m),
        predicted_q: Some(*m),
        real_q: Some(*m),
        uplink_ms: Some(250.0),
        downlink_ms: Some(250.0),
        clearances: collision::Clearances::FAR,
        ..Default::default()
    };
    let status = window::hud::HudStatus::default();
    let mut k = 0u64;
    g.bench_function("window_frame_1280x720", |b| {
        b.iter(|| {
            k += 1;
            tick.t_us = k * 16_667;
            display.draw(black_box(&tick), &status)
        })
    });
}

/// The scene over a camera's picture, shaded and outlined.
fn over_video(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    renderer: &mut Renderer,
    robot: &Robot,
    m: &MachineJoints,
) {
    let (w, h) = (1280, 720);
    let mut view = render::CameraName::Operator.view(nalgebra::Point3::new(0.9, 0.3, 0.0));
    let picture = match renderer.render(&spec_for_window(robot, m), &view, w, h, 1) {
        Ok(p) => p,
        Err(e) => return eprintln!("over-video benchmark skipped: {e}"),
    };
    if renderer.set_backdrop(&picture.rgb(), w, h).is_err() {
        return;
    }
    view.backdrop = true;
    view.aspect = Some(f64::from(w) / f64::from(h));
    let tick = control::records::TickRecord {
        virtual_q: Some(*m),
        predicted_q: Some(*m),
        real_q: Some(*m),
        clearances: collision::Clearances::FAR,
        ..Default::default()
    };
    renderer.set_shadows(false);
    let safety = control::safety::SafetyConfig::default();
    for (name, overlay) in [
        ("over_video_1280x720_shaded", window::OverlayStyle::Shaded),
        ("over_video_1280x720_outline", window::OverlayStyle::Outline),
    ] {
        let toggles = window::scene::Toggles {
            overlay,
            ..Default::default()
        };
        let mut items = Vec::new();
        window::scene::items(robot, &tick, None, toggles, &safety, true, &mut items);
        scene_bench(g, name, renderer, (&items, &view), (w, h, 1));
    }
    renderer.set_shadows(true);
    renderer.clear_backdrop();
}

fn spec_for_window(robot: &Robot, m: &MachineJoints) -> Vec<render::content::Item> {
    let mut items = Vec::new();
    render::content::world_items(
        &[Isometry3::new(
            Vector3::new(1.1, 0.0, 0.2),
            Vector3::y() * 0.4,
        )],
        &mut items,
    );
    let q = robot.chain_angles(m);
    render::content::robot_items(robot, &q, m.opening_rad, false, &mut items);
    render::content::robot_items(robot, &q, m.opening_rad, true, &mut items);
    render::content::robot_items(robot, &q, m.opening_rad, true, &mut items);
    items
}

/// The window's scene: what each of its costs is, on this adapter.
fn window_scene(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    renderer: &mut Renderer,
    robot: &Robot,
    items: &[render::content::Item],
) {
    let view = render::CameraName::Operator.view(nalgebra::Point3::new(0.9, 0.3, 0.0));
    let close = render::CameraName::Gripper.view(nalgebra::Point3::new(0.9, 0.3, 0.0));
    let _ = robot;
    for (name, (w, h), samples, shadows, camera) in [
        ("window_scene_1280x720_msaa4", (1280, 720), 4, true, view),
        ("window_scene_1280x720_msaa1", (1280, 720), 1, true, view),
        (
            "window_scene_1280x720_msaa1_no_shadows",
            (1280, 720),
            1,
            false,
            view,
        ),
        ("window_close_up_320x240_msaa4", (320, 240), 4, true, close),
    ] {
        renderer.set_shadows(shadows);
        scene_bench(g, name, renderer, (items, &camera), (w, h, samples));
    }
    renderer.set_shadows(true);
    // The same scene with the floor drawn in full every frame, as before it was kept.
    renderer.set_floor_cache(false);
    scene_bench(
        g,
        "window_scene_1280x720_msaa1_floor_drawn",
        renderer,
        (items, &view),
        (1280, 720, 1),
    );
    renderer.set_floor_cache(true);
}

/// One bench: `items` from `view` into a BGRA sRGB target of `w`×`h` like a window surface's,
/// with `samples`, waited for but not read back.
fn scene_bench(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    renderer: &mut Renderer,
    (items, view): (&[render::content::Item], &render::camera::CameraView),
    (w, h, samples): (u32, u32, u32),
) {
    use render::wgpu;
    let format = wgpu::TextureFormat::Bgra8UnormSrgb;
    let texture = renderer.device().create_texture(&wgpu::TextureDescriptor {
        label: Some("bench target"),
        size: wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        // As a window's surface where it can be copied into (the kept floor needs it).
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let target_view = texture.create_view(&Default::default());
    g.bench_function(name, |b| {
        b.iter(|| {
            let mut encoder = renderer
                .device()
                .create_command_encoder(&Default::default());
            let target = render::ColorTarget {
                view: &target_view,
                format,
                width: w,
                height: h,
            };
            let r = renderer.encode(&mut encoder, black_box(items), view, target, samples);
            renderer.queue().submit([encoder.finish()]);
            let _ = renderer.device().poll(wgpu::PollType::wait_indefinitely());
            r
        })
    });
}

criterion_group!(benches, render);
criterion_main!(benches);
