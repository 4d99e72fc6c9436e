//! A site camera as a recording gives it and takes it back: its calibration and its optical
//! frame in the real robot's `/tf` tree (under `real/base_link` where it is fixed at the site,
//! `real/swing` where it turns with the cab), so that Foxglove overlays the robot on its video
//! and `vcrd replay --window` shows the video from the same camera.

use control::records::CameraInfo;
use kinematics::Robot;
use kinematics::frames::Part;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use optics::camera::{Camera, Intrinsics, Mount};

const SITE_PARENT: &str = "real/base_link";

fn cab_parent() -> String {
    format!("real/{}", Part::Swing.link_name())
}

/// The swing link's frame in the base frame with the swing at 0.
fn base_from_swing_at_zero(robot: &Robot) -> Isometry3<f64> {
    let mut q = robot.home();
    q.swing_rad = 0.0;
    Part::Swing
        .base_from(&robot.frames_at(&q))
        .map_or_else(Isometry3::identity, |p| {
            Isometry3::from_parts(
                p.translation,
                UnitQuaternion::from_rotation_matrix(&p.rotation),
            )
        })
}

/// The camera's calibration and mount as the recording gives them.
pub fn camera_info(robot: &Robot, c: &Camera) -> CameraInfo {
    let (parent_frame, parent_from_camera) = match c.mount {
        Mount::Site { .. } => (SITE_PARENT.to_owned(), c.base_from_camera(0.0)),
        Mount::Cab { .. } => (
            cab_parent(),
            base_from_swing_at_zero(robot).inverse() * c.base_from_camera(0.0),
        ),
    };
    CameraInfo {
        width: c.intrinsics.width_px,
        height: c.intrinsics.height_px,
        k: c.intrinsics.k(),
        parent_frame,
        parent_from_camera,
    }
}

/// The camera a recording's calibration and frame describe; None for a frame it does not
/// hang from, or numbers a camera cannot have.
pub fn camera_from_info(
    robot: &Robot,
    name: &str,
    rate_hz: f64,
    info: &CameraInfo,
) -> Option<Camera> {
    let base_from_camera = if info.parent_frame == SITE_PARENT {
        info.parent_from_camera
    } else if info.parent_frame == cab_parent() {
        base_from_swing_at_zero(robot) * info.parent_from_camera
    } else {
        return None;
    };
    let eye = base_from_camera.translation.vector;
    let target = eye + base_from_camera.rotation * Vector3::z();
    let (eye_m, target_m) = ([eye.x, eye.y, eye.z], [target.x, target.y, target.z]);
    let mount = if info.parent_frame == SITE_PARENT {
        Mount::Site { eye_m, target_m }
    } else {
        Mount::Cab { eye_m, target_m }
    };
    let camera = Camera {
        name: name.to_owned(),
        intrinsics: Intrinsics::from_k(info.width, info.height, &info.k),
        mount,
        rate_hz,
        sdp: None,
    };
    camera.validate().ok().map(|()| camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_comes_back_from_what_the_recording_gives_of_it() {
        let robot = Robot::builtin().unwrap();
        for c in optics::camera::default_cameras() {
            let back =
                camera_from_info(&robot, &c.name, c.rate_hz, &camera_info(&robot, &c)).unwrap();
            assert_eq!(back.intrinsics, c.intrinsics);
            for swing in [0.0, 0.7] {
                let (a, b) = (c.base_from_camera(swing), back.base_from_camera(swing));
                assert!(
                    (a.translation.vector - b.translation.vector).norm() < 1e-9,
                    "{}",
                    c.name
                );
                assert!(a.rotation.angle_to(&b.rotation) < 1e-9, "{}", c.name);
            }
        }
        let mut odd = camera_info(&robot, &optics::camera::default_cameras()[0]);
        odd.parent_frame = "map".into();
        assert!(camera_from_info(&robot, "x", 15.0, &odd).is_none());
    }
}
