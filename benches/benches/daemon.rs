//! Daemon benchmarks: group `daemon` with `tick` — one control tick with predictor, safety and
//! collision guard and no IO, on a core fed by an in-process simulated robot; `record_send` —
//! what recording costs the control thread per tick (one state record into the queue); and
//! `record_second` — the recorder thread's work for one second of a 500 Hz session (500
//! commands, 100 telemetry frames, 100 inputs, 50 states) into a zstd MCAP in memory.

use std::hint::black_box;

use collision::Scene;
use control::operator::demo;
use control::safety::SafetyConfig;
use control::tick::ControlCore;
use criterion::{Criterion, criterion_group, criterion_main};
use kinematics::Robot;
use plant::Params;
use rand::SeedableRng as _;
use robot_sim::SimRobot;

fn daemon(c: &mut Criterion) {
    let Ok(robot) = Robot::builtin() else { return };
    let Ok(scene) = Scene::generated(&robot) else {
        return;
    };
    let mut sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
    let mut core = ControlCore::new(robot, scene, SafetyConfig::default(), 250_000, *sim.state());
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
            sim.on_message(wire::Message::Command(cmd), t);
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
    let q = robot_home();
    let tick = control::records::Record::Tick(control::records::TickRecord {
        t_us: 1,
        virtual_q: Some(q),
        predicted_q: Some(q),
        real_q: Some(q),
        brick_count: 1,
        ..control::records::TickRecord::default()
    });
    if let Ok(recorder) = recorder(1 << 16) {
        g.bench_function("record_send", |b| {
            b.iter(|| recorder.sender.send(black_box(tick.clone())))
        });
        recorder.finish();
    }
    g.bench_function("record_second", |b| {
        b.iter_custom(|seconds| {
            let per_second = 750;
            let Ok(recorder) = recorder(seconds as usize * per_second + 16) else {
                return std::time::Duration::ZERO;
            };
            let start = std::time::Instant::now();
            for s in 0..seconds {
                for k in 0..500u64 {
                    let t_us = s * 1_000_000 + k * 2000;
                    let command = wire::protocol::Command {
                        seq: k as u32,
                        send_time_us: t_us,
                        ..wire::protocol::Command::default()
                    };
                    let m = wire::Message::Command(command);
                    recorder.sender.send(control::records::Record::Command {
                        t_us,
                        command,
                        frame: control::records::RawFrame::of(&m),
                    });
                    if k % 5 == 0 {
                        let telemetry = wire::protocol::Telemetry {
                            seq: k as u32,
                            ..wire::protocol::Telemetry::default()
                        };
                        let m = wire::Message::Telemetry(telemetry);
                        recorder.sender.send(control::records::Record::Telemetry {
                            t_us,
                            telemetry,
                            frame: control::records::RawFrame::of(&m),
                        });
                        recorder.sender.send(control::records::Record::Input {
                            t_us,
                            input: demo(t_us as f64 * 1e-6),
                        });
                    }
                    if k % 10 == 0 {
                        let mut t = tick.clone();
                        if let control::records::Record::Tick(r) = &mut t {
                            r.t_us = t_us;
                        }
                        recorder.sender.send(t);
                    }
                }
            }
            let summary = recorder.finish();
            black_box(summary.messages);
            start.elapsed()
        })
    });
    g.finish();
}

fn robot_home() -> kinematics::MachineJoints {
    Robot::builtin().map(|r| r.home()).unwrap_or_default()
}

/// A recorder writing zstd MCAP into memory, no live server.
fn recorder(queue_len: usize) -> anyhow::Result<record::Recorder> {
    let robot = Robot::builtin()?;
    let options = record::RecorderOptions {
        path: None,
        queue_len,
        flush_interval_s: 1.0,
        urdf: kinematics::urdf::robot_urdf_string(&robot)?,
        config_toml: String::new(),
        robot_toml: String::new(),
        machine: None,
        epoch_ns: 1,
        latest: None,
    };
    let target: Box<dyn record::RecordTarget> = Box::new(std::io::Cursor::new(Vec::<u8>::new()));
    Ok(record::Recorder::start_with(robot, options, Some(target))?)
}

criterion_group!(benches, daemon);
criterion_main!(benches);
