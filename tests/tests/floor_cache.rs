//! The floor kept between frames of a still view gives the pictures drawing it in full gives:
//! the robot moving over it (its shadow moving, the brick's staying), a renderer that keeps
//! the floor and one that draws it every frame show the same pixels, frame after frame, from
//! the operator's camera and from a low one whose shadows reach far.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, Point3, Vector3};
use render::camera::CameraView;
use render::{CameraName, Renderer};

fn items(robot: &Robot, swing_rad: f64, boom_rad: f64) -> Vec<render::content::Item> {
    let m = MachineJoints {
        swing_rad,
        boom_rad,
        arm_rad: -1.6,
        wrist_pitch_rad: -0.3,
        opening_rad: 0.4,
    };
    let mut out = Vec::new();
    let brick = Isometry3::new(Vector3::new(1.1, 0.0, 0.2), Vector3::y() * 0.4);
    render::content::world_items(&[brick], &mut out);
    let q = robot.chain_angles(&m);
    render::content::robot_items(robot, &q, m.opening_rad, false, &mut out);
    let mut ghost = q;
    ghost[0] -= 0.15;
    render::content::robot_items(robot, &ghost, m.opening_rad, true, &mut out);
    out
}

/// Pixels whose channels differ by more than one step (an sRGB round trip may move one).
fn differing(a: &render::Image, b: &render::Image) -> usize {
    a.rgba
        .chunks_exact(4)
        .zip(b.rgba.chunks_exact(4))
        .filter(|(p, q)| p.iter().zip(q.iter()).any(|(x, y)| x.abs_diff(*y) > 1))
        .count()
}

fn compare(view: &CameraView, name: &str) {
    let robot = Robot::builtin().unwrap();
    let meshes = assets::Meshes::load(None).unwrap();
    let mut kept = Renderer::new(|n| meshes.get(n).cloned()).unwrap();
    let mut full = Renderer::new(|n| meshes.get(n).cloned()).unwrap();
    full.set_floor_cache(false);
    let (w, h) = (640, 360);
    let mut previous: Option<render::Image> = None;
    for k in 0..6 {
        let t = f64::from(k);
        let scene = items(&robot, -0.6 + 0.25 * t, 0.2 + 0.08 * t);
        let a = kept.render(&scene, view, w, h, 1).unwrap();
        let b = full.render(&scene, view, w, h, 1).unwrap();
        let n = differing(&a, &b);
        assert_eq!(
            n, 0,
            "{name}, frame {k}: {n} pixels differ from the floor drawn in full"
        );
        if let Some(p) = &previous {
            // The robot and its shadow moved: the test judges frames that changed.
            assert!(differing(p, &a) > 2000, "{name}, frame {k}: nothing moved");
        }
        previous = Some(a);
    }
}

#[test]
fn the_kept_floor_shows_what_drawing_it_shows() {
    if !vcr_tests::graphics() {
        return;
    }
    compare(
        &CameraName::Operator.view(Point3::new(0.9, 0.3, 0.0)),
        "operator",
    );
    let mut low = CameraName::Operator.view(Point3::new(0.9, 0.3, 0.0));
    low.eye = Point3::new(3.5, 0.6, 2.5);
    compare(&low, "low camera");
}
