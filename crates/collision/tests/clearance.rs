//! Ground and self clearances for the guard.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use collision::Scene;
use kinematics::ik::{IkTarget, solve};
use kinematics::{MachineJoints, Robot};
use nalgebra::Vector3;

fn down_at(r: &Robot, x: f64, y: f64) -> MachineJoints {
    solve(
        r,
        &IkTarget {
            position_m: Vector3::new(x, y, 0.0),
            pitch_rad: Some(-core::f64::consts::FRAC_PI_2),
            opening_rad: Some(0.3),
        },
    )
    .unwrap()
    .machine
}

fn clearances(scene: &mut Scene, r: &Robot, m: &MachineJoints) -> collision::Clearances {
    scene.update(&r.frames_at(m), m.opening_rad).clearances
}

#[test]
fn ground_clearance_shrinks_to_zero_as_the_gripper_goes_down() {
    let r = Robot::builtin().unwrap();
    let mut scene = Scene::generated(&r).unwrap();
    let mut last = f64::INFINITY;
    for k in 0..30 {
        let y = 0.25 - 0.01 * f64::from(k);
        let c = clearances(&mut scene, &r, &down_at(&r, 1.2, y));
        assert!(
            c.gripper_surface_m <= last + 1e-12,
            "not shrinking at y = {y}"
        );
        last = c.gripper_surface_m;
        if y < -0.001 {
            assert!(
                c.gripper_surface_m < 1e-9,
                "fingertip below the floor at y = {y}: {c:?}"
            );
        } else {
            // The fingertip frame is on the blade's axis at its end: the end face is there.
            assert!(
                (c.gripper_surface_m - y).abs() < 0.003,
                "y = {y}: {}",
                c.gripper_surface_m
            );
        }
    }
}

#[test]
fn curling_the_gripper_towards_the_arm_closes_the_self_clearance() {
    let r = Robot::builtin().unwrap();
    let mut scene = Scene::generated(&r).unwrap();
    let mut m = down_at(&r, 1.2, 0.3);
    let lim = r.limits()[3];
    m.wrist_pitch_rad = lim.upper;
    let open = clearances(&mut scene, &r, &m).gripper_arm_m;
    m.wrist_pitch_rad = lim.lower;
    let curled = clearances(&mut scene, &r, &m).gripper_arm_m;
    assert!(curled < open, "{curled} vs {open}");
    // Swinging the gripper into the boom: boom steep, arm folded fully.
    let mut folded = m;
    folded.boom_rad = r.limits()[1].upper;
    folded.arm_rad = r.limits()[2].lower;
    let c = clearances(&mut scene, &r, &folded);
    assert!(c.gripper_boom_m < clearances(&mut scene, &r, &m).gripper_boom_m);
    assert!(c.min_m() <= c.gripper_boom_m);
}
