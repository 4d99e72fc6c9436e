//! The cameras a site has: pinhole intrinsics in the ROS optical convention (z forward, x
//! right, y down; `sensor_msgs/CameraInfo`'s K), a mount fixed at the site or on the swing
//! (the cab camera turns with it), and a frame rate; and the two a site is given by default.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A pinhole camera's image and focal geometry (pixels).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Intrinsics {
    /// Square pixels, the principal point at the centre, this horizontal field of view.
    pub fn from_horizontal_fov(width_px: u32, height_px: u32, fov_deg: f64) -> Self {
        let f = 0.5 * f64::from(width_px) / (0.5 * fov_deg.to_radians()).tan();
        Self {
            width_px,
            height_px,
            fx_px: f,
            fy_px: f,
            cx_px: 0.5 * f64::from(width_px),
            cy_px: 0.5 * f64::from(height_px),
        }
    }

    /// From a calibration's camera matrix `k` (row-major: fx, 0, cx; 0, fy, cy; 0, 0, 1), as
    /// `sensor_msgs/CameraInfo` and Foxglove's `CameraCalibration` carry it.
    pub fn from_k(width_px: u32, height_px: u32, k: &[f64; 9]) -> Self {
        Self {
            width_px,
            height_px,
            fx_px: k[0],
            fy_px: k[4],
            cx_px: k[2],
            cy_px: k[5],
        }
    }

    /// Where a point in the camera's optical frame lands on the image (pixels), if in front.
    pub fn project(&self, p: &Point3<f64>) -> Option<[f64; 2]> {
        (p.z > 1e-6).then(|| {
            [
                self.fx_px * p.x / p.z + self.cx_px,
                self.fy_px * p.y / p.z + self.cy_px,
            ]
        })
    }

    /// The vertical field of view (rad), as a renderer's perspective takes it.
    pub fn vertical_fov_rad(&self) -> f64 {
        2.0 * (0.5 * f64::from(self.height_px) / self.fy_px).atan()
    }

    /// K, row-major, as `sensor_msgs/CameraInfo` and `foxglove.CameraCalibration` carry it.
    pub fn k(&self) -> [f64; 9] {
        [
            self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0,
        ]
    }
}

/// Where a camera is fixed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "on")]
pub enum Mount {
    /// At the site: its optical frame in the robot's base frame.
    Site { eye_m: [f64; 3], target_m: [f64; 3] },
    /// On the cab: its optical frame in the swing's frame, turning with it.
    Cab { eye_m: [f64; 3], target_m: [f64; 3] },
}

/// One camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub name: String,
    pub intrinsics: Intrinsics,
    pub mount: Mount,
    pub rate_hz: f64,
    /// A real camera (an IP camera, an encoder): the SDP file that describes its stream.
    /// None: the simulated robot renders it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sdp: Option<String>,
}

/// The optical frame of a camera at `eye` looking at `target`, with the base frame's +y up:
/// z along the view, x to the right on the image, y down.
pub fn looking_at(eye: &[f64; 3], target: &[f64; 3]) -> Isometry3<f64> {
    let eye = Point3::from(*eye);
    let z = (Point3::from(*target) - eye).normalize();
    let x = z.cross(&Vector3::y()).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(eye.coords.into(), UnitQuaternion::from_rotation_matrix(&r))
}

impl Camera {
    /// The camera's optical frame in the base frame with the swing at `swing_rad` (about +y).
    pub fn base_from_camera(&self, swing_rad: f64) -> Isometry3<f64> {
        match self.mount {
            Mount::Site { eye_m, target_m } => looking_at(&eye_m, &target_m),
            Mount::Cab { eye_m, target_m } => {
                let swing = Isometry3::rotation(Vector3::y() * swing_rad);
                swing * looking_at(&eye_m, &target_m)
            }
        }
    }

    /// Where a base-frame point lands on this camera's image with the swing at `swing_rad`.
    pub fn project(&self, swing_rad: f64, p_base: &Point3<f64>) -> Option<[f64; 2]> {
        let p = self
            .base_from_camera(swing_rad)
            .inverse_transform_point(p_base);
        self.intrinsics.project(&p)
    }

    /// Checks the numbers; names the camera and the bad one.
    pub fn validate(&self) -> Result<(), String> {
        let i = &self.intrinsics;
        let ok = i.width_px >= 16
            && i.height_px >= 16
            && i.width_px <= 4096
            && i.height_px <= 4096
            && i.width_px.is_multiple_of(2)
            && i.height_px.is_multiple_of(2)
            && [i.fx_px, i.fy_px].iter().all(|f| f.is_finite() && *f > 0.0)
            && [i.cx_px, i.cy_px].iter().all(|c| c.is_finite());
        if !ok {
            return Err(format!(
                "camera {}: the image must be 16–4096 px each way, even, with positive focal lengths",
                self.name
            ));
        }
        if !(self.rate_hz.is_finite() && (0.1..=60.0).contains(&self.rate_hz)) {
            return Err(format!(
                "camera {}: rate_hz {} is outside [0.1, 60]",
                self.name, self.rate_hz
            ));
        }
        let (Mount::Site { eye_m, target_m } | Mount::Cab { eye_m, target_m }) = self.mount;
        let d = Vector3::from(target_m) - Vector3::from(eye_m);
        let vertical = d.norm() > 0.0 && d.normalize().cross(&Vector3::y()).norm() < 1e-6;
        if eye_m.iter().chain(&target_m).any(|v| !v.is_finite()) || d.norm() < 1e-3 || vertical {
            return Err(format!(
                "camera {}: eye and target must be finite, apart, and not straight above each other",
                self.name
            ));
        }
        Ok(())
    }
}

/// The cameras a site has unless configured: one fixed at the site looking over the work area
/// from the side at 15 frames a second, and one on the cab looking along the boom at 7.5
/// (software rendering on a small control PC draws both and the operator's window); 640×480.
pub fn default_cameras() -> Vec<Camera> {
    let intrinsics = Intrinsics::from_horizontal_fov(640, 480, 70.0);
    vec![
        Camera {
            name: "site".into(),
            intrinsics,
            mount: Mount::Site {
                eye_m: [2.6, 1.9, 1.6],
                target_m: [0.9, 0.2, -0.4],
            },
            rate_hz: 15.0,
            sdp: None,
        },
        Camera {
            name: "cab".into(),
            intrinsics,
            mount: Mount::Cab {
                eye_m: [-0.2, 1.4, 0.35],
                target_m: [1.3, 0.0, 0.0],
            },
            rate_hz: 7.5,
            sdp: None,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_target_lands_on_the_principal_point_and_right_is_right() {
        let cams = default_cameras();
        for c in &cams {
            c.validate().unwrap();
        }
        let site = &cams[0];
        let Mount::Site { target_m, .. } = site.mount else {
            panic!()
        };
        let [u, v] = site.project(0.0, &Point3::from(target_m)).unwrap();
        assert!(
            (u - 320.0).abs() < 1e-9 && (v - 240.0).abs() < 1e-9,
            "{u} {v}"
        );
        // Up in the world is up on the image (smaller v).
        let above = Point3::new(target_m[0], target_m[1] + 0.1, target_m[2]);
        assert!(site.project(0.0, &above).unwrap()[1] < 240.0);
        // Behind the camera: nowhere on the image.
        assert!(site.project(0.0, &Point3::new(10.0, 5.0, 10.0)).is_none());
    }

    #[test]
    fn the_cab_camera_turns_with_the_swing_and_the_site_camera_does_not() {
        let cams = default_cameras();
        let (site, cab) = (&cams[0], &cams[1]);
        let turn = 60f64.to_radians();
        assert_eq!(site.base_from_camera(0.0), site.base_from_camera(turn));
        // What the cab camera sees ahead at swing 0 it sees ahead at 60° when it turned too.
        let ahead = Point3::new(1.3, 0.0, 0.0);
        let turned = Isometry3::rotation(Vector3::y() * turn) * ahead;
        let a = cab.project(0.0, &ahead).unwrap();
        let b = cab.project(turn, &turned).unwrap();
        assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
    }

    #[test]
    fn a_bad_camera_is_named_with_what_is_wrong() {
        let mut c = default_cameras().remove(0);
        c.rate_hz = 0.0;
        assert!(c.validate().unwrap_err().contains("site"));
        let mut c = default_cameras().remove(0);
        c.intrinsics.width_px = 641;
        assert!(c.validate().unwrap_err().contains("even"));
        let mut c = default_cameras().remove(1);
        c.mount = Mount::Cab {
            eye_m: [0.0, 2.0, 0.0],
            target_m: [0.0, 0.0, 0.0],
        };
        assert!(c.validate().unwrap_err().contains("straight above"));
    }

    #[test]
    fn k_and_the_field_of_view_agree_with_the_focal_length() {
        let i = Intrinsics::from_horizontal_fov(640, 480, 90.0);
        assert!((i.fx_px - 320.0).abs() < 1e-9);
        assert!((i.k()[0] - i.fx_px).abs() < 1e-12);
        assert!((i.vertical_fov_rad() - 2.0 * (240.0f64 / 320.0).atan()).abs() < 1e-12);
    }
}
