//! Cameras by name and the projection matrices (right-handed, Y up, depth in [0, 1] as wgpu
//! wants it).

use nalgebra::{Matrix4, Point3, Vector3};

/// A named view of the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraName {
    /// Behind and above the machine, looking out over the work area: the operator's view.
    Operator,
    /// From the machine's left (+z), square to the swing plane at swing 0.
    Side,
    /// Straight down.
    Top,
    /// Around the work area at a yaw and pitch (degrees) and distance (m).
    Orbit {
        yaw_deg: f64,
        pitch_deg: f64,
        distance_m: f64,
    },
    /// Close to the gripper from the side, to show the fingers and the cylinder rods.
    Gripper,
}

impl std::str::FromStr for CameraName {
    type Err = String;

    /// `operator`, `side`, `top`, `gripper` or `orbit[:YAW,PITCH[,DISTANCE]]` (degrees, metres).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (name, args) = s.split_once(':').unwrap_or((s, ""));
        match name {
            "operator" => Ok(Self::Operator),
            "side" => Ok(Self::Side),
            "top" => Ok(Self::Top),
            "gripper" => Ok(Self::Gripper),
            "orbit" => {
                let nums: Vec<f64> = if args.is_empty() {
                    vec![35.0, 25.0]
                } else {
                    args.split(',')
                        .map(|a| {
                            a.trim()
                                .parse::<f64>()
                                .map_err(|_| format!("`{a}` is not a number"))
                        })
                        .collect::<Result<_, _>>()?
                };
                if !(2..=3).contains(&nums.len()) || nums.iter().any(|v| !v.is_finite()) {
                    return Err("orbit takes YAW,PITCH[,DISTANCE] as finite numbers".into());
                }
                let distance_m = nums.get(2).copied().unwrap_or(3.6);
                if distance_m <= 0.0 {
                    return Err("orbit distance must be positive".into());
                }
                Ok(Self::Orbit {
                    yaw_deg: nums[0],
                    pitch_deg: nums[1].clamp(-89.0, 89.0),
                    distance_m,
                })
            }
            _ => Err(format!(
                "unknown camera `{name}`: operator, side, top, gripper or orbit:YAW,PITCH[,DIST]"
            )),
        }
    }
}

/// Eye, target and up of a camera; `gripper_m` is where the gripper is, for the close-up.
#[derive(Clone, Copy, Debug)]
pub struct CameraView {
    pub eye: Point3<f64>,
    pub target: Point3<f64>,
    pub up: Vector3<f64>,
    pub fov_y_rad: f64,
    /// The image's width over its height where it is a camera's (drawn at that aspect in the
    /// middle of the target); None: the target's.
    pub aspect: Option<f64>,
    /// Draw the renderer's backdrop (a camera's picture) behind the scene.
    pub backdrop: bool,
}

impl CameraView {
    /// The view of a pinhole camera whose optical frame (z along the view, x right and y down
    /// on the image, as ROS has it) is `base_from_optical`, with this vertical field of view:
    /// what a site camera of known pose and intrinsics sees, with the principal point at the
    /// image's centre.
    pub fn from_optical(base_from_optical: &nalgebra::Isometry3<f64>, fov_y_rad: f64) -> Self {
        let eye = Point3::from(base_from_optical.translation.vector);
        let forward = base_from_optical.rotation * Vector3::z();
        let up = -(base_from_optical.rotation * Vector3::y());
        Self {
            eye,
            target: eye + forward,
            up,
            fov_y_rad,
            aspect: None,
            backdrop: false,
        }
    }
}

/// The work area the fixed cameras look at.
const WORK_CENTER: [f64; 3] = [0.75, 0.45, 0.0];

impl CameraName {
    pub fn view(self, gripper_m: Point3<f64>) -> CameraView {
        let center = Point3::from(WORK_CENTER);
        let fov = 45f64.to_radians();
        let (eye, target, up) = match self {
            Self::Operator => (
                Point3::new(-1.9, 1.9, 1.1),
                Point3::new(1.0, 0.3, 0.0),
                Vector3::y(),
            ),
            Self::Side => (Point3::new(0.75, 0.7, 4.0), center, Vector3::y()),
            Self::Top => (
                Point3::new(0.75, 4.6, 0.0),
                Point3::new(0.75, 0.0, 0.0),
                -Vector3::z(),
            ),
            Self::Orbit {
                yaw_deg,
                pitch_deg,
                distance_m,
            } => {
                let (yaw, pitch) = (yaw_deg.to_radians(), pitch_deg.to_radians());
                let dir = Vector3::new(
                    pitch.cos() * yaw.sin(),
                    pitch.sin(),
                    pitch.cos() * yaw.cos(),
                );
                (center + dir * distance_m, center, Vector3::y())
            }
            Self::Gripper => (
                gripper_m + Vector3::new(0.15, 0.1, 0.95),
                gripper_m,
                Vector3::y(),
            ),
        };
        CameraView {
            eye,
            target,
            up,
            fov_y_rad: fov,
            aspect: None,
            backdrop: false,
        }
    }
}

/// Right-handed perspective projection with depth mapped to [0, 1].
pub fn perspective(fov_y_rad: f64, aspect: f64, near: f64, far: f64) -> Matrix4<f64> {
    let f = 1.0 / (0.5 * fov_y_rad).tan();
    let r = far / (near - far);
    #[rustfmt::skip]
    let m = Matrix4::new(
        f / aspect, 0.0, 0.0,  0.0,
        0.0,        f,   0.0,  0.0,
        0.0,        0.0, r,    r * near,
        0.0,        0.0, -1.0, 0.0,
    );
    m
}

/// Right-handed orthographic projection of a box, depth mapped to [0, 1].
pub fn orthographic(half_width: f64, half_height: f64, near: f64, far: f64) -> Matrix4<f64> {
    let r = 1.0 / (near - far);
    #[rustfmt::skip]
    let m = Matrix4::new(
        1.0 / half_width, 0.0,               0.0, 0.0,
        0.0,              1.0 / half_height, 0.0, 0.0,
        0.0,              0.0,               r,   r * near,
        0.0,              0.0,               0.0, 1.0,
    );
    m
}

impl CameraView {
    pub fn view_proj(&self, aspect: f64) -> Matrix4<f64> {
        perspective(self.fov_y_rad, aspect, 0.05, 30.0)
            * Matrix4::look_at_rh(&self.eye, &self.target, &self.up)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_optical_frame_projects_as_its_pinhole_does() {
        // A camera 3 m out, looking back and down; a point in its view lands where the pinhole
        // model puts it (square pixels, principal point at the centre).
        let (w, h) = (640.0, 480.0);
        let fov_y = 0.9f64;
        let f = 0.5 * h / (0.5 * fov_y).tan();
        let eye = Point3::new(3.0, 1.5, 2.0);
        let z = (Point3::new(0.5, 0.2, 0.0) - eye).normalize();
        let x = z.cross(&Vector3::y()).normalize();
        let y = z.cross(&x);
        let r = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
        let base_from_optical = nalgebra::Isometry3::from_parts(
            eye.coords.into(),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r),
        );
        let view = CameraView::from_optical(&base_from_optical, fov_y);
        let m = view.view_proj(w / h);
        for p_optical in [
            Point3::new(0.0, 0.0, 3.0),
            Point3::new(0.4, -0.2, 2.5),
            Point3::new(-0.7, 0.5, 4.0),
        ] {
            let p = base_from_optical * p_optical;
            let c = m * p.to_homogeneous();
            let (nx, ny) = (c.x / c.w, c.y / c.w);
            let (u, v) = ((nx + 1.0) * 0.5 * w, (1.0 - ny) * 0.5 * h);
            let (pu, pv) = (
                f * p_optical.x / p_optical.z + 0.5 * w,
                f * p_optical.y / p_optical.z + 0.5 * h,
            );
            assert!(
                (u - pu).abs() < 1e-9 && (v - pv).abs() < 1e-9,
                "{u},{v} vs {pu},{pv}"
            );
        }
    }

    #[test]
    fn names_parse_and_bad_ones_say_why() {
        assert_eq!("side".parse::<CameraName>(), Ok(CameraName::Side));
        assert_eq!(
            "orbit:10,20,3".parse::<CameraName>(),
            Ok(CameraName::Orbit {
                yaw_deg: 10.0,
                pitch_deg: 20.0,
                distance_m: 3.0
            })
        );
        assert!("orbit:10".parse::<CameraName>().is_err());
        assert!("orbit:a,b".parse::<CameraName>().is_err());
        assert!(
            "fisheye"
                .parse::<CameraName>()
                .unwrap_err()
                .contains("operator")
        );
    }

    #[test]
    fn projection_maps_near_and_far_to_zero_and_one() {
        let p = perspective(1.0, 1.5, 0.1, 10.0);
        let at = |z: f64| {
            let v = p * nalgebra::Vector4::new(0.0, 0.0, -z, 1.0);
            v.z / v.w
        };
        assert!(at(0.1).abs() < 1e-12 && (at(10.0) - 1.0).abs() < 1e-12);
        let o = orthographic(1.0, 1.0, 0.5, 5.0);
        assert!((o * nalgebra::Vector4::new(0.0, 0.0, -0.5, 1.0)).z.abs() < 1e-12);
        assert!(((o * nalgebra::Vector4::new(0.0, 0.0, -5.0, 1.0)).z - 1.0).abs() < 1e-12);
    }
}
