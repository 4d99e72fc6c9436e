//! Daemon benchmarks: group `daemon` with `tick` — one control tick with predictor, safety and
//! collision guard and no IO, on a core fed by an in-process simulated robot.

use std::hint::black_box;

use collision::Scene;
use criterion::{Criterion, criterion_group, criterion_main};
use kinematics::Robot;
use rand::SeedableRng as _;
use vcrd::control::ControlCore;
use vcrd::hydraulics::Params;
use vcrd::operator::demo;
use vcrd::safety::SafetyConfig;
use vcrd::sim::SimRobot;

fn daemon(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let Ok(scene) = Scene::generated(&robot) else {
        return;
    };
    let mut sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
    let mut core = ControlCore::new(robot, scene, SafetyConfig::default(), 250_000, sim.state);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let mut t = 0u64;
    // Warm up: anchored, moving.
    for _ in 0..2000 {
        t += 2000;
        sim.step(t);
        sim.step(t + 1000);
        if t.is_multiple_of(10_000) {
            let tel = sim.telemetry(t, &mut rng);
            core.on_telemetry(t, &tel);
        }
        core.on_input(t, demo(t as f64 * 1e-6));
        if let Some(cmd) = core.tick(t).command {
            sim.on_message(link::Message::Command(cmd), t);
        }
    }
    let mut g = c.benchmark_group("daemon");
    g.bench_function("tick", |b| {
        b.iter(|| {
            t += 2000;
            core.on_input(t, demo(t as f64 * 1e-6));
            black_box(core.tick(t))
        })
    });
    g.finish();
}

criterion_group!(benches, daemon);
criterion_main!(benches);
