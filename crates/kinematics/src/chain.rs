//! The paper's chain exactly as printed: the matrices A1..A5 of eqs. (1)–(5) and their product.
//!
//! This is the authority every faster path is tested against. Frames follow the paper: the base
//! frame X0Y0Z0 is Y-up (OpenGL screen convention), `offsets[i]` is (X_i, Y_i, Z_i), the joint
//! point of frame i expressed in frame i−1.

use nalgebra::{Matrix4, Vector3};

/// Number of joints in the chain.
pub const JOINT_COUNT: usize = 5;

/// The five chain angles θ1..θ5 in radians.
pub type JointAngles = [f64; JOINT_COUNT];

/// The five joint-point offsets (X_i, Y_i, Z_i) in metres.
pub type Offsets = [Vector3<f64>; JOINT_COUNT];

/// Eq. (1): the swing about the base's vertical Y axis.
pub fn a1(theta_rad: f64, offset_m: &Vector3<f64>) -> Matrix4<f64> {
    let (s, c) = theta_rad.sin_cos();
    #[rustfmt::skip]
    let m = Matrix4::new(
        c,   0.0, s,   offset_m.x,
        0.0, 1.0, 0.0, offset_m.y,
        -s,  0.0, c,   offset_m.z,
        0.0, 0.0, 0.0, 1.0,
    );
    m
}

/// Eq. (2): the boom about its foot pin.
pub fn a2(theta_rad: f64, offset_m: &Vector3<f64>) -> Matrix4<f64> {
    let (s, c) = theta_rad.sin_cos();
    #[rustfmt::skip]
    let m = Matrix4::new(
        -c,  -s,  0.0,  offset_m.x,
        -s,  c,   0.0,  offset_m.y,
        0.0, 0.0, -1.0, offset_m.z,
        0.0, 0.0, 0.0,  1.0,
    );
    m
}

/// Eq. (3): the arm about the boom-tip pin (the printed matrix lacks its last row, 0 0 0 1).
pub fn a3(theta_rad: f64, offset_m: &Vector3<f64>) -> Matrix4<f64> {
    let (s, c) = theta_rad.sin_cos();
    #[rustfmt::skip]
    let m = Matrix4::new(
        -s,  c,   0.0, offset_m.x,
        -c,  -s,  0.0, offset_m.y,
        0.0, 0.0, 1.0, offset_m.z,
        0.0, 0.0, 0.0, 1.0,
    );
    m
}

/// Eqs. (4) and (5) share one form: a rotation by −θ about the local Z axis.
fn rot_z_neg(theta_rad: f64, offset_m: &Vector3<f64>) -> Matrix4<f64> {
    let (s, c) = theta_rad.sin_cos();
    #[rustfmt::skip]
    let m = Matrix4::new(
        c,   s,   0.0, offset_m.x,
        -s,  c,   0.0, offset_m.y,
        0.0, 0.0, 1.0, offset_m.z,
        0.0, 0.0, 0.0, 1.0,
    );
    m
}

/// Eq. (4): the upper gripper about its hinge at the arm tip.
pub fn a4(theta_rad: f64, offset_m: &Vector3<f64>) -> Matrix4<f64> {
    rot_z_neg(theta_rad, offset_m)
}

/// Eq. (5): the upper fingertip frame.
pub fn a5(theta_rad: f64, offset_m: &Vector3<f64>) -> Matrix4<f64> {
    rot_z_neg(theta_rad, offset_m)
}

/// The local transforms A1..A5 at the given angles.
pub fn local_transforms(joints_rad: &JointAngles, offsets_m: &Offsets) -> [Matrix4<f64>; 5] {
    [
        a1(joints_rad[0], &offsets_m[0]),
        a2(joints_rad[1], &offsets_m[1]),
        a3(joints_rad[2], &offsets_m[2]),
        a4(joints_rad[3], &offsets_m[3]),
        a5(joints_rad[4], &offsets_m[4]),
    ]
}

/// Eq. (6): 0T5 = A1·A2·A3·A4·A5 by plain matrix products — the reference and the benchmark
/// baseline.
pub fn base_from_upper_tip_product(joints_rad: &JointAngles, offsets_m: &Offsets) -> Matrix4<f64> {
    let [m1, m2, m3, m4, m5] = local_transforms(joints_rad, offsets_m);
    m1 * m2 * m3 * m4 * m5
}

/// Every frame 0T1..0T5 by plain matrix products.
pub fn all_frames_product(joints_rad: &JointAngles, offsets_m: &Offsets) -> [Matrix4<f64>; 5] {
    let local = local_transforms(joints_rad, offsets_m);
    let mut out = local;
    for i in 1..JOINT_COUNT {
        out[i] = out[i - 1] * local[i];
    }
    out
}
