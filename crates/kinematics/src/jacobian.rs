//! The geometric Jacobian of the upper fingertip, analytic, for resolved-rate teleoperation.
//!
//! Joint 1 turns about the base's Y axis through frame 1's origin; joints 2..5 all turn about
//! z1 = 0R1·(0, 0, 1) = (sin θ1, 0, cos θ1) through their own frame's origin (eq. 2 rotates about
//! +z1, eqs. 3–5 about −z_k = +z1). Column k is [z_k × (p_tip − o_k); z_k].

use nalgebra::{Matrix6x5, Vector3};

use crate::Pose;

/// 6×5 geometric Jacobian of frame 5's origin w.r.t. θ1..θ5, rows (v_x, v_y, v_z, ω_x, ω_y,
/// ω_z) in the base frame, from the chain frames 0T1..0T5.
pub fn upper_tip(frames: &[Pose; 5]) -> Matrix6x5<f64> {
    let tip = frames[4].translation.vector;
    let z1 = frames[0].rotation.matrix().column(2).into_owned();
    let mut j = Matrix6x5::zeros();
    for (k, frame) in frames.iter().enumerate() {
        let axis = if k == 0 { Vector3::y() } else { z1 };
        let v = axis.cross(&(tip - frame.translation.vector));
        j.fixed_view_mut::<3, 1>(0, k).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, k).copy_from(&axis);
    }
    j
}

/// The same Jacobian w.r.t. the machine joints (swing, boom, arm, wrist pitch, opening): θ4
/// moves with ψ one for one and with ω by 1/(1+g); θ5 is a constant, so it has no column.
pub fn upper_tip_machine(frames: &[Pose; 5], gear_ratio: f64) -> Matrix6x5<f64> {
    let chain = upper_tip(frames);
    let mut j = chain;
    let theta4 = chain.column(3).into_owned();
    j.set_column(4, &(theta4 / (1.0 + gear_ratio)));
    j
}
