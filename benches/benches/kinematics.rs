//! Kinematics benchmarks: groups `fk`, `cylinder`, `ik` and `jacobian`.
//!
//! `fk/matrix_product` (the plain product of eqs. 1–5 with the standard `sin_cos`) is the
//! baseline the others are quoted against. Inputs cycle through 1024 pseudo-random poses inside
//! the working ranges so that nothing is constant-folded. `fk/batch_1024` runs the SIMD path
//! picked at run time and names it (`fk/batch_1024/avx512`); `fk/batch_1024_on/*` runs every
//! path this CPU has, one beside the other.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use kinematics::chain::base_from_upper_tip_product;
use kinematics::closed_form::{
    JointBatch, PoseBatch, SimdPath, all_frames, base_from_upper_tip, base_from_upper_tip_batch,
    base_from_upper_tip_batch_on,
};
use kinematics::ik::{IkTarget, solve};
use kinematics::{MachineJoints, Robot};

const POSES: usize = 1024;

/// Deterministic poses spread over the working ranges (a Weyl sequence, no RNG dependency).
fn poses(robot: &Robot) -> Vec<MachineJoints> {
    let l = robot.limits();
    let steps = [
        0.618_033_988_7,
        0.414_213_562_4,
        0.732_050_807_6,
        0.236_067_977_5,
        0.645_751_311_1,
    ];
    (0..POSES)
        .map(|i| {
            MachineJoints::from_array(core::array::from_fn(|k| {
                let u = ((i as f64 + 0.5) * steps[k]).fract();
                l[k].lower + u * (l[k].upper - l[k].lower)
            }))
        })
        .collect()
}

fn fk(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let off = *robot.offsets_m();
    let chain: Vec<_> = poses(&robot)
        .iter()
        .map(|m| robot.chain_angles(m))
        .collect();
    let mut g = c.benchmark_group("fk");
    let mut i = 0;
    g.bench_function("matrix_product", |b| {
        b.iter(|| {
            i = (i + 1) % POSES;
            base_from_upper_tip_product(black_box(&chain[i]), black_box(&off))
        })
    });
    g.bench_function("closed_form", |b| {
        b.iter(|| {
            i = (i + 1) % POSES;
            base_from_upper_tip(black_box(&chain[i]), black_box(&off))
        })
    });
    g.bench_function("all_frames", |b| {
        b.iter(|| {
            i = (i + 1) % POSES;
            all_frames(black_box(&chain[i]), black_box(&off))
        })
    });
    let mut batch = JointBatch::default();
    for p in &chain {
        batch.push(p);
    }
    let mut out = PoseBatch::default();
    g.throughput(Throughput::Elements(POSES as u64));
    g.bench_function(format!("batch_1024/{}", SimdPath::detected().name()), |b| {
        b.iter(|| base_from_upper_tip_batch(black_box(&batch), black_box(&off), &mut out))
    });
    for path in SimdPath::available() {
        g.bench_function(format!("batch_1024_on/{}", path.name()), |b| {
            b.iter(|| {
                base_from_upper_tip_batch_on(path, black_box(&batch), black_box(&off), &mut out)
            })
        });
    }
    g.finish();
}

fn cylinder(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let machine = poses(&robot);
    let actuators: Vec<_> = machine
        .iter()
        .filter_map(|m| robot.actuators(m).ok())
        .collect();
    let mut g = c.benchmark_group("cylinder");
    let mut i = 0;
    g.bench_function("stroke_from_angle", |b| {
        b.iter(|| {
            i = (i + 1) % machine.len();
            robot.actuators(black_box(&machine[i]))
        })
    });
    g.bench_function("angle_from_stroke", |b| {
        b.iter(|| {
            i = (i + 1) % actuators.len();
            robot.joints_from_actuators(black_box(&actuators[i]))
        })
    });
    g.finish();
}

fn ik(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let off = *robot.offsets_m();
    let targets: Vec<IkTarget> = poses(&robot)
        .iter()
        .map(|m| IkTarget {
            position_m: base_from_upper_tip(&robot.chain_angles(m), &off)
                .translation
                .vector,
            pitch_rad: Some(m.boom_rad + m.arm_rad + m.wrist_pitch_rad),
            opening_rad: Some(m.opening_rad),
        })
        .collect();
    let mut g = c.benchmark_group("ik");
    let mut i = 0;
    g.bench_function("closed_form", |b| {
        b.iter(|| {
            i = (i + 1) % POSES;
            solve(black_box(&robot), black_box(&targets[i]))
        })
    });
    g.finish();
}

fn jacobian(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let frames: Vec<_> = poses(&robot)
        .iter()
        .map(|m| robot.frames_at(m).chain)
        .collect();
    let mut g = c.benchmark_group("jacobian");
    let mut i = 0;
    g.bench_function("upper_tip_machine", |b| {
        b.iter(|| {
            i = (i + 1) % POSES;
            kinematics::jacobian::upper_tip_machine(black_box(&frames[i]), robot.gear_ratio())
        })
    });
    g.finish();
}

criterion_group!(benches, fk, cylinder, ik, jacobian);
criterion_main!(benches);
