//! Grasp and release through scripted gripper motions, and a random sweep that never grasps
//! without two opposing contacts.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use collision::Scene;
use collision::scene::{GraspEvent, TOUCH_TOLERANCE_M};
use kinematics::ik::solve_grip_midpoint;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Point3, Vector3};
use parry3d_f64::math::Vector;
use parry3d_f64::query;

fn robot() -> Robot {
    Robot::builtin().unwrap()
}

/// Machine joints that put the midpoint between the fingertips at `mid` with the gripper
/// pointing down at the given opening.
fn gripper_at(r: &Robot, mid: Vector3<f64>, opening: f64) -> MachineJoints {
    solve_grip_midpoint(r, mid, -core::f64::consts::FRAC_PI_2, opening)
        .unwrap()
        .machine
}

fn tick(scene: &mut Scene, r: &Robot, m: &MachineJoints) -> Vec<GraspEvent> {
    let f = r.frames_at(m);
    scene.update(&f, m.opening_rad).events.clone()
}

/// Closes from `m.opening_rad` in 0.1° steps until something grasps or the fingers are shut.
fn close(scene: &mut Scene, r: &Robot, m: &mut MachineJoints) -> Option<usize> {
    while m.opening_rad > r.limits()[4].lower {
        m.opening_rad -= 0.1f64.to_radians();
        for e in tick(scene, r, m) {
            if let GraspEvent::Grasped { brick } = e {
                return Some(brick);
            }
        }
    }
    None
}

/// A brick 1.2 m straight ahead, closed on from 40° open until it is grasped.
fn grasp_straight_ahead(r: &Robot) -> (Scene, usize, MachineJoints) {
    let mut scene = Scene::generated(r).unwrap();
    // Width across the closing direction (the swing plane's x): yaw 90°.
    let b = scene.add_brick([1.2, 0.0, 0.0], core::f64::consts::FRAC_PI_2);
    let mut m = gripper_at(r, Vector3::new(1.2, 0.035, 0.0), 0.7);
    tick(&mut scene, r, &m);
    assert_eq!(close(&mut scene, r, &mut m), Some(b));
    (scene, b, m)
}

fn brick_height(r: &Robot) -> f64 {
    r.description().parts.brick_size_m[1]
}

#[test]
fn closing_on_a_brick_grasps_it_and_it_moves_with_the_gripper() {
    let r = robot();
    let (mut scene, b, mut m) = grasp_straight_ahead(&r);
    assert!(scene.bricks()[b].is_grasped());
    assert!(scene.opposing_grip(b));

    // Looking ahead at another pose neither moves the grasped brick nor releases it.
    let held = scene.bricks()[b].base_from_brick;
    let mut elsewhere = m;
    elsewhere.boom_rad += 0.3;
    elsewhere.opening_rad += 0.5;
    scene.clearances_at(&r.frames_at(&elsewhere));
    assert!(scene.bricks()[b].is_grasped());
    assert_eq!(scene.bricks()[b].base_from_brick, held);

    // Lift and swing: the brick keeps its pose relative to the fixed plate.
    let plate = |m: &MachineJoints| r.frames_at(m).base_from_fixed_plate;
    let rel0 =
        plate(&m).inverse() * Point3::from(scene.bricks()[b].base_from_brick.translation.vector);
    for _ in 0..100 {
        m.boom_rad += 0.002;
        m.swing_rad += 0.005;
        assert!(tick(&mut scene, &r, &m).is_empty());
    }
    let brick = scene.bricks()[b].base_from_brick.translation.vector;
    let rel1 = plate(&m).inverse() * Point3::from(brick);
    assert!((rel0 - rel1).norm() < 1e-9);
    assert!(brick.y > 0.1, "lifted: {brick}");

    // Opening releases it; it comes to rest upright on the work surface beneath.
    m.opening_rad += 2f64.to_radians();
    let events = tick(&mut scene, &r, &m);
    assert_eq!(
        events,
        [GraspEvent::Released {
            brick: b,
            tipped: false
        }]
    );
    let rest = scene.bricks()[b].base_from_brick;
    assert!(!scene.bricks()[b].is_grasped());
    assert!(
        rest.translation.vector.y.abs() < 1e-6,
        "on the floor: {}",
        rest.translation.vector
    );
    assert!((rest.rotation * Vector3::y()).y > 1.0 - 1e-9, "upright");
    assert!(
        (rest.translation.vector.xz() - brick.xz()).norm() < 0.02,
        "dropped straight down"
    );
}

#[test]
fn a_brick_pressed_into_the_surface_is_released_onto_it() {
    let r = robot();
    let (mut scene, b, m) = grasp_straight_ahead(&r);
    // Pushed 4 mm down into the surface while held, then let go.
    let f = r.frames_at(&m);
    let mid = 0.5 * (f.chain[4].translation.vector + f.base_from_lower_tip.translation.vector);
    let mut pressed = gripper_at(&r, mid - Vector3::new(0.0, 0.004, 0.0), m.opening_rad);
    tick(&mut scene, &r, &pressed);
    assert!(scene.bricks()[b].base_from_brick.translation.vector.y < -0.003);
    pressed.opening_rad += 2f64.to_radians();
    tick(&mut scene, &r, &pressed);
    let rest = scene.bricks()[b].base_from_brick.translation.vector;
    assert!(!scene.bricks()[b].is_grasped());
    assert!(rest.y.abs() < 1e-9, "on the surface, not in it: {rest}");
}

#[test]
fn released_over_another_brick_it_stacks_or_tips_off_the_edge() {
    let r = robot();
    let h = brick_height(&r);
    for (offset, tipped) in [(0.0, false), (0.16, true)] {
        let mut scene = Scene::generated(&r).unwrap();
        let picked = scene.add_brick([1.2, 0.0, 0.0], core::f64::consts::FRAC_PI_2);
        let below = scene.add_brick([1.2 + offset, 0.0, 0.5], 0.0);
        let mut m = gripper_at(&r, Vector3::new(1.2, 0.035, 0.0), 0.7);
        tick(&mut scene, &r, &m);
        assert_eq!(close(&mut scene, &r, &mut m), Some(picked));
        // Carry it over the other brick, 5 cm above its top.
        let opening = m.opening_rad;
        let target = Vector3::new(1.2, 0.035 + h + 0.05, 0.5);
        let mut dest = gripper_at(&r, target, opening);
        dest.opening_rad = opening;
        tick(&mut scene, &r, &dest);
        dest.opening_rad += 2f64.to_radians();
        let events = tick(&mut scene, &r, &dest);
        assert_eq!(
            events,
            [GraspEvent::Released {
                brick: picked,
                tipped
            }],
            "offset {offset}"
        );
        let rest = scene.bricks()[picked].base_from_brick.translation.vector;
        if tipped {
            assert!(rest.y.abs() < 0.06, "fell to the floor beside it: {rest}");
        } else {
            assert!(
                (rest.y - h).abs() < 1e-6,
                "stacked on brick {below}: {rest}"
            );
        }
    }
}

#[test]
fn one_finger_touch_and_passing_through_do_not_grasp() {
    let r = robot();
    // Only the upper finger can reach: the brick stands beyond it, away from the lower one.
    let mut scene = Scene::generated(&r).unwrap();
    let m0 = gripper_at(&r, Vector3::new(1.2, 0.035, 0.0), 0.7);
    let f = r.frames_at(&m0);
    let up = f.chain[4].translation.vector;
    let low = f.base_from_lower_tip.translation.vector;
    let away = (up - low).normalize();
    let spot = up + away * 0.06;
    scene.add_brick([spot.x, 0.0, spot.z], 0.0);
    let mut m = m0;
    tick(&mut scene, &r, &m);
    assert_eq!(close(&mut scene, &r, &mut m), None);

    // A closed gripper driven down through a brick never grasps it.
    let mut scene = Scene::generated(&r).unwrap();
    scene.add_brick([1.2, 0.0, 0.0], core::f64::consts::FRAC_PI_2);
    for k in 0..40 {
        let y = 0.25 - 0.005 * f64::from(k);
        let mut m = gripper_at(&r, Vector3::new(1.2, y, 0.0), 0.2);
        m.opening_rad = 0.2 - 1e-4 * f64::from(k);
        let events = tick(&mut scene, &r, &m);
        assert!(events.is_empty(), "at y = {y}: {events:?}");
    }
}

/// Independent of the scene's own contact list: both fingers' meshes within touching distance
/// of the brick, on opposite sides of its centre along one brick axis.
fn two_opposing_contacts(r: &Robot, scene: &Scene, brick: usize, m: &MachineJoints) -> bool {
    let f = r.frames_at(m);
    let parts = collision::parts::generate(r.description());
    let half = Vector3::from(r.description().parts.brick_size_m) * 0.5;
    let b = scene.bricks()[brick].base_from_brick;
    let center = b * nalgebra::Translation3::new(0.0, half.y, 0.0);
    let cuboid = parry3d_f64::shape::Cuboid::new(Vector::new(half.x, half.y, half.z));
    let cpose = collision::shapes::to_parry(&nalgebra::convert(center));
    let mut sides = Vec::new();
    for (name, pose) in [
        ("upper_gripper", f.chain[3]),
        ("lower_gripper", f.base_from_lower_gripper),
    ] {
        let mesh = &parts.iter().find(|p| p.name == name).unwrap().mesh;
        let pts: Vec<Vector> = mesh
            .positions
            .iter()
            .map(collision::shapes::to_vector)
            .collect();
        let tri = parry3d_f64::shape::TriMesh::new(pts, mesh.triangles.clone()).unwrap();
        let ppose = collision::shapes::to_parry(&pose);
        let Ok(Some(c)) = query::contact(&cpose, &cuboid, &ppose, &tri, TOUCH_TOLERANCE_M + 1e-6)
        else {
            return false;
        };
        let on_brick = c.point1;
        let local = center.inverse() * Point3::new(on_brick.x, on_brick.y, on_brick.z);
        sides.push(local.coords.component_div(&half));
    }
    let [u, l] = [sides[0], sides[1]];
    (0..3).any(|k| (u[k] > 0.99 && l[k] < -0.99) || (u[k] < -0.99 && l[k] > 0.99))
}

/// A sweep over pseudo-random brick poses and gripper approaches (offset, height, opening).
#[test]
fn random_sweeps_never_grasp_without_two_opposing_contacts() {
    let r = robot();
    // splitmix64: a fixed, reproducible sequence.
    let mut state = 0x9E37_79B9_7F4A_7C15_u64;
    let mut u = |lo: f64, hi: f64| {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        lo + (hi - lo) * ((z >> 11) as f64 / (1u64 << 53) as f64)
    };
    let (mut grasps, mut misses) = (0, 0);
    for k in 0..60 {
        // Half the approaches are square to the brick's width, half at any yaw.
        let yaw = if k % 2 == 0 {
            core::f64::consts::FRAC_PI_2 + u(-0.4, 0.4)
        } else {
            u(-3.2, 3.2)
        };
        let (bx, bz) = (u(1.15, 1.4), u(-0.1, 0.1));
        let (hy, open, dx) = (u(0.0, 0.04), u(0.5, 1.2), u(-0.03, 0.03));
        let mut scene = Scene::generated(&r).unwrap();
        let b = scene.add_brick([bx, 0.0, bz], yaw);
        let mut m = gripper_at(&r, Vector3::new(bx + dx, 0.03 + hy, bz), open);
        tick(&mut scene, &r, &m);
        match close(&mut scene, &r, &mut m) {
            Some(g) => {
                assert_eq!(g, b);
                assert!(
                    two_opposing_contacts(&r, &scene, b, &m),
                    "brick at ({bx}, {bz}) yaw {yaw}"
                );
                grasps += 1;
            }
            None => misses += 1,
        }
    }
    // The sweep must exercise both outcomes to mean anything.
    assert!(
        grasps >= 5 && misses >= 5,
        "{grasps} grasps, {misses} misses"
    );
}
