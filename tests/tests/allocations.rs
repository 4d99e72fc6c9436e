//! What runs on the control thread every tick allocates nothing once warm: the collision
//! scene's update, and the whole control tick around it. One counting allocator serves both.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use collision::Scene;
use control::operator::demo;
use control::safety::SafetyConfig;
use control::tick::ControlCore;
use kinematics::Robot;
use kinematics::ik::{IkTarget, solve};
use nalgebra::Vector3;
use plant::Params;
use rand::SeedableRng as _;
use robot_sim::SimRobot;

/// Counts allocations made by the current thread (tests run in parallel threads).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; only counts calls. A counting
// allocator is the one way to prove the tick allocates nothing.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn a_scene_update_allocates_nothing_once_warm() {
    let r = Robot::builtin().unwrap();
    let mut scene = Scene::generated(&r).unwrap();
    for k in 0..10 {
        scene.add_brick(
            [1.0 + 0.05 * f64::from(k), 0.0, 0.0],
            core::f64::consts::FRAC_PI_2,
        );
    }
    let m = solve(
        &r,
        &IkTarget {
            position_m: Vector3::new(1.2, 0.05, 0.0),
            pitch_rad: Some(-core::f64::consts::FRAC_PI_2),
            opening_rad: Some(0.3),
        },
    )
    .unwrap()
    .machine;
    let run = |scene: &mut Scene| {
        let mut touched = 0;
        for k in 0..200 {
            let opening = 0.6 - 0.002 * f64::from(k);
            let f = r.frames(&r.chain_angles(&m), opening);
            touched += scene.update(&f, opening).contacts.len();
        }
        touched
    };
    // The first pass sizes the buffers (contact list, EPA's polytope); the second must reuse them.
    run(&mut scene);
    let before = allocations();
    let touched = run(&mut scene);
    let during = allocations() - before;
    assert!(
        touched > 0,
        "the ticks must have found contacts to mean anything"
    );
    assert_eq!(during, 0, "allocations during 200 warm ticks");
}

#[test]
fn a_control_tick_allocates_nothing_once_warm() {
    let robot = Robot::builtin().unwrap();
    let scene = Scene::generated(&robot).unwrap();
    let mut sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
    let mut core = ControlCore::new(robot, scene, SafetyConfig::default(), 250_000, *sim.state());
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let mut commands = 0;
    let mut run = |core: &mut ControlCore, sim: &mut SimRobot, from: u64, ticks: u64| {
        let mut t = from;
        for _ in 0..ticks {
            t += 2000;
            sim.step(t - 1000);
            sim.step(t);
            if t.is_multiple_of(10_000) {
                let tel = sim.telemetry(t, &mut rng);
                core.on_telemetry(t, &tel);
            }
            core.on_input(t, demo(t as f64 * 1e-6));
            if let Some(c) = core.tick(t).command {
                sim.on_message(wire::Message::Command(c), t);
                commands += 1;
            }
        }
        t
    };
    // Warm: anchored, moving, every buffer at its working size.
    let t = run(&mut core, &mut sim, 0, 5000);
    let before = allocations();
    run(&mut core, &mut sim, t, 2000);
    let during = allocations() - before;
    assert!(
        commands > 6000,
        "the ticks must have commanded the robot: {commands}"
    );
    assert_eq!(
        during, 0,
        "allocations in 2000 warm ticks (simulator included)"
    );
}
