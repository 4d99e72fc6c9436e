//! The control tick allocates nothing once warm: telemetry in, input in, tick, command out.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use collision::Scene;
use kinematics::Robot;
use rand::SeedableRng as _;
use vcrd::control::ControlCore;
use vcrd::hydraulics::Params;
use vcrd::operator::demo;
use vcrd::safety::SafetyConfig;
use vcrd::sim::SimRobot;

/// Counts allocations made by the current thread.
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

#[test]
fn a_control_tick_allocates_nothing_once_warm() {
    let robot = Robot::builtin().unwrap();
    let scene = Scene::generated(&robot).unwrap();
    let mut sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
    let mut core = ControlCore::new(robot, scene, SafetyConfig::default(), 250_000, sim.state);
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
                sim.on_message(link::Message::Command(c), t);
                commands += 1;
            }
        }
        t
    };
    // Warm: anchored, moving, every buffer at its working size.
    let t = run(&mut core, &mut sim, 0, 5000);
    let before = ALLOCATIONS.with(Cell::get);
    run(&mut core, &mut sim, t, 2000);
    let during = ALLOCATIONS.with(Cell::get) - before;
    assert!(
        commands > 6000,
        "the ticks must have commanded the robot: {commands}"
    );
    assert_eq!(
        during, 0,
        "allocations in 2000 warm ticks (simulator included)"
    );
}
