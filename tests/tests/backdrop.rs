//! A camera's picture behind the scene: the robot drawn over the simulated camera's own
//! picture of it, from that camera's pose and intrinsics and at its aspect in the middle of a
//! wider target, lands on the robot in the picture; moved by two degrees of swing, it does not.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use kinematics::Robot;
use optics::camera::default_cameras;
use render::Renderer;
use render::content::robot_items;
use site_sensors::SiteSample;
use site_sensors::capture::{camera_view, render_view};

/// The share of the image area's pixels where the overlay differs from the picture (any
/// channel by more than 40 of 255).
fn mismatch(overlay: &render::Image, picture: &[u8], pw: u32, ph: u32) -> f64 {
    let [x0, y0, w, h] = render::image_area(
        Some(f64::from(pw) / f64::from(ph)),
        overlay.width,
        overlay.height,
    );
    let mut differ = 0u64;
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            let px = ((x - x0) * pw / w).min(pw - 1);
            let py = ((y - y0) * ph / h).min(ph - 1);
            let o = &overlay.rgba[((y * overlay.width + x) * 4) as usize..][..3];
            let p = &picture[((py * pw + px) * 3) as usize..][..3];
            if o.iter().zip(p).any(|(a, b)| a.abs_diff(*b) > 40) {
                differ += 1;
            }
        }
    }
    differ as f64 / f64::from(w * h)
}

#[test]
fn the_robot_drawn_over_its_camera_picture_lands_on_it() {
    if !vcr_tests::graphics() {
        return;
    }
    let robot = Robot::builtin().unwrap();
    let meshes = assets::Meshes::load(None).unwrap();
    let mut renderer = Renderer::new(|n| meshes.get(n).cloned()).unwrap();
    let camera = default_cameras().remove(0);
    let mut joints = robot.home();
    joints.swing_rad += 0.2;
    let site = SiteSample {
        t_us: 0,
        joints,
        bricks: vec![[0.9, 0.0, 0.0, 0.3]],
        grasped: false,
    };
    let (pw, ph) = (camera.intrinsics.width_px, camera.intrinsics.height_px);
    let picture = render_view(&mut renderer, &robot, &camera, &site, 4).unwrap();
    renderer.set_backdrop(&picture, pw, ph).unwrap();

    let overlay = |renderer: &mut Renderer, swing_error_rad: f64| {
        let mut q = joints;
        q.swing_rad += swing_error_rad;
        let mut items = Vec::new();
        robot_items(
            &robot,
            &robot.chain_angles(&q),
            q.opening_rad,
            false,
            &mut items,
        );
        let mut view = camera_view(&camera, joints.swing_rad);
        view.aspect = Some(f64::from(pw) / f64::from(ph));
        view.backdrop = true;
        renderer.render(&items, &view, 1280, 720, 4).unwrap()
    };
    let exact = mismatch(&overlay(&mut renderer, 0.0), &picture, pw, ph);
    let off = mismatch(&overlay(&mut renderer, 2f64.to_radians()), &picture, pw, ph);
    eprintln!(
        "overlay differs from the picture on {:.2} % of it exactly, {:.2} % two degrees off",
        exact * 100.0,
        off * 100.0
    );
    assert!(
        exact < 0.01,
        "{:.2} % differ with the exact pose",
        exact * 100.0
    );
    assert!(
        off > 3.0 * exact.max(0.002),
        "two degrees off: {:.2} %",
        off * 100.0
    );

    // Outside the image area the sky shows, not the picture.
    let o = overlay(&mut renderer, 0.0);
    let corner = &o.rgba[..3];
    let sky = renderer
        .render(&[], &camera_view(&camera, 0.0), 16, 16, 1)
        .unwrap();
    assert_eq!(corner, &sky.rgba[..3]);
}

#[test]
fn the_overlay_error_is_a_pixel_when_calibrated_and_the_predicted_size_when_not() {
    if !vcr_tests::graphics() {
        return;
    }
    use nalgebra::{Isometry3, UnitQuaternion, Vector3};
    use optics::overlay::{overlay_error, robot_triangles, silhouette};
    let robot = Robot::builtin().unwrap();
    let meshes = assets::Meshes::load(None).unwrap();
    let mut renderer = Renderer::new(|n| meshes.get(n).cloned()).unwrap();
    for camera in default_cameras() {
        let mut joints = robot.home();
        joints.swing_rad += 0.15;
        joints.boom_rad -= 0.1;
        let site = SiteSample {
            t_us: 0,
            joints,
            bricks: vec![[0.9, 0.0, 0.0, 0.3]],
            grasped: false,
        };
        let i = camera.intrinsics;
        let picture = render_view(&mut renderer, &robot, &camera, &site, 1).unwrap();
        let camera_from_base = camera.base_from_camera(joints.swing_rad).inverse();
        let measure = |camera_from_base: &Isometry3<f64>| {
            let t = robot_triangles(&robot, |n| meshes.get(n), &joints, camera_from_base);
            let s = silhouette(&i, &t);
            overlay_error(&s, &picture, i.width_px, i.height_px).unwrap()
        };
        let exact = measure(&camera_from_base);
        // The model's camera panned by one degree: the outline moves by f·tan(1°) across.
        let pan = 1f64.to_radians();
        let off = Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pan),
        ) * camera_from_base;
        let wrong = measure(&off);
        // What the camera model predicts: the image moves by f·tan(angle) across.
        let predicted = i.fx_px * pan.tan();
        eprintln!(
            "{}: {:.2} px calibrated (residual {:.2} px, {} outline px, {:.1} % unmatched); one degree off {:.2} px {:?}, predicted {predicted:.2} px",
            camera.name,
            exact.error_px,
            exact.residual_px,
            exact.outline_px,
            exact.unmatched * 100.0,
            wrong.error_px,
            wrong.shift_px
        );
        assert!(exact.error_px <= 1.5, "{}: {exact:?}", camera.name);
        assert!(
            (wrong.error_px - predicted).abs() <= 1.5,
            "{}: {:.2} px against {predicted:.2} predicted",
            camera.name,
            wrong.error_px
        );
    }
}
