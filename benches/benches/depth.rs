//! Depth benchmarks: group `depth` with `render_320x240` (the simulated sensor's frame: the
//! robot and two bricks through the z-buffer over the surface, the baseline), `noise_320x240`
//! (the stereo noise added), `robot_mask_320x240` (the robot's silhouette widened, as the
//! registration removes it), `register_320x240` (one frame registered against two bricks:
//! segmentation, clusters, ICP), `site_frame_320x240` (all that the sensor's side does per
//! frame: mask, registration, world update, message) and `encode_80x60` (the decimated depth
//! for display, compressed). At 5 Hz a frame has 200 ms.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use depth::image::{DepthImage, decimate, encode};
use depth::raster::SiteModel;
use depth::register::{RegisterParams, register, robot_mask};
use depth::sensor::DepthSensor;
use depth::site::SiteRegistration;
use depth::world::WorldModel;
use rand::SeedableRng as _;

fn depth(c: &mut Criterion) {
    let Ok(robot) = kinematics::Robot::builtin() else {
        return;
    };
    let q = robot.home();
    let model = SiteModel::generated(robot.clone());
    let sensor = DepthSensor::default();
    let configured = [[1.2, 0.0, 0.0, 1.57], [0.9, 0.0, -0.6, 0.5]];
    let site = [[1.24, 0.0, -0.015, 1.62], [0.9, 0.0, -0.6, 0.5]];
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let mut depth_m = model.depth(&sensor, &q, &site);
    sensor.measure(&mut depth_m, &mut rng);
    let image = DepthImage {
        width: 320,
        height: 240,
        capture_us: 0,
        depth_m,
    };
    let params = RegisterParams::for_model(&model);
    let mask = robot_mask(
        &sensor,
        &model.robot_triangles(&sensor, &q, &[]),
        params.robot_margin_px,
    );
    let world = WorldModel::configured(&configured, Default::default());
    let known = world.known(&[]);
    let mut g = c.benchmark_group("depth");
    g.bench_function("render_320x240", |b| {
        b.iter(|| black_box(model.depth(&sensor, &q, &site)));
    });
    g.bench_function("noise_320x240", |b| {
        b.iter(|| {
            let mut d = image.depth_m.clone();
            sensor.measure(&mut d, &mut rng);
            black_box(d)
        });
    });
    g.bench_function("robot_mask_320x240", |b| {
        b.iter(|| {
            black_box(robot_mask(
                &sensor,
                &model.robot_triangles(&sensor, &q, &[]),
                params.robot_margin_px,
            ))
        });
    });
    g.bench_function("register_320x240", |b| {
        b.iter(|| black_box(register(&sensor, &image, &mask, &known, &params).ok()));
    });
    let mut side = SiteRegistration::new(sensor.clone(), SiteModel::generated(robot), &configured);
    g.bench_function("site_frame_320x240", |b| {
        b.iter(|| black_box(side.frame(&image, &q, false)));
    });
    g.bench_function("encode_80x60", |b| {
        b.iter(|| black_box(encode(&decimate(&image, &sensor.intrinsics, 4).0)));
    });
    g.finish();
}

criterion_group!(benches, depth);
criterion_main!(benches);
