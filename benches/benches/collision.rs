//! Collision benchmarks: group `collision` with `gripper_brick` (one finger-piece–brick contact
//! query) and `scene_tick` (the whole per-tick update with the robot and 10 bricks).

use std::hint::black_box;

use collision::Scene;
use collision::shapes::{PartShape, to_parry};
use criterion::{Criterion, criterion_group, criterion_main};
use kinematics::ik::{IkTarget, solve};
use kinematics::{MachineJoints, Robot};
use nalgebra::Vector3;
use parry3d_f64::math::Vector;
use parry3d_f64::query;
use parry3d_f64::shape::Cuboid;

fn setup() -> Option<(Robot, MachineJoints)> {
    let robot = Robot::builtin().ok()?;
    let target = IkTarget {
        position_m: Vector3::new(1.2, 0.06, 0.0),
        pitch_rad: Some(-core::f64::consts::FRAC_PI_2),
        opening_rad: Some(0.3),
    };
    let m = solve(&robot, &target).ok()?.machine;
    Some((robot, m))
}

fn collision(c: &mut Criterion) {
    let Some((robot, m)) = setup() else { return };
    let parts = collision::parts::generate(robot.description());
    let Some(upper) = parts.iter().find(|p| p.name == "upper_gripper") else {
        return;
    };
    let Ok(finger) = PartShape::from_mesh("upper_gripper", &upper.mesh) else {
        return;
    };
    let frames = robot.frames_at(&m);
    let finger_pose = to_parry(&frames.chain[3]);
    let tip = frames.chain[4].translation.vector;
    let h = Vector3::from(robot.description().parts.brick_size_m) * 0.5;
    let brick = Cuboid::new(Vector::new(h.x, h.y, h.z));
    let brick_pose = parry3d_f64::math::Pose::translation(tip.x - h.z, h.y, tip.z);
    let pad = &finger.pieces[1].shape;

    let mut g = c.benchmark_group("collision");
    g.bench_function("gripper_brick", |b| {
        b.iter(|| {
            query::contact(
                black_box(&brick_pose),
                &brick,
                black_box(&finger_pose),
                pad,
                0.01,
            )
        })
    });

    let Ok(mut scene) = Scene::generated(&robot) else {
        return;
    };
    for k in 0..10 {
        let a = f64::from(k) * 0.6;
        scene.add_brick([1.25 * a.cos(), 0.0, 1.25 * a.sin()], a);
    }
    // Sweep the opening so the grasp logic runs its closing branch every tick.
    let mut opening = m.opening_rad;
    g.bench_function("scene_tick", |b| {
        b.iter(|| {
            opening = if opening < 0.1 { 0.4 } else { opening - 1e-3 };
            let f = robot.frames(black_box(&robot.chain_angles(&m)), opening);
            scene.update(black_box(&f), opening).contacts.len()
        })
    });
    g.finish();
}

criterion_group!(benches, collision);
criterion_main!(benches);
