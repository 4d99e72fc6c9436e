//! The analytic Jacobian against finite differences of the closed form.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kinematics::closed_form::all_frames;
use kinematics::jacobian;
use nalgebra::{Vector3, Vector6};
use proptest::prelude::*;

proptest! {
    #[test]
    fn matches_finite_differences(
        j in proptest::array::uniform5(-3.0f64..3.0),
        off in proptest::array::uniform5(proptest::array::uniform3(-1.5f64..1.5)),
    ) {
        let off = off.map(|v| Vector3::new(v[0], v[1], v[2]));
        let jac = jacobian::upper_tip(&all_frames(&j, &off));
        let h = 1e-6;
        for k in 0..5 {
            let mut jp = j;
            let mut jm = j;
            jp[k] += h;
            jm[k] -= h;
            let (fp, fm) = (all_frames(&jp, &off)[4], all_frames(&jm, &off)[4]);
            let v = (fp.translation.vector - fm.translation.vector) / (2.0 * h);
            // ω from the rotation's change: (R+ R−ᵀ − I)/(2h) is [ω]×.
            let dr = (fp.rotation.matrix() * fm.rotation.matrix().transpose()).map(|x| x / (2.0 * h));
            let w = Vector3::new(dr[(2, 1)], dr[(0, 2)], dr[(1, 0)]);
            let fd = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
            let col = jac.column(k);
            prop_assert!((col - fd).abs().max() < 1e-6, "column {k}: {col} vs {fd}");
        }
    }
}

#[test]
fn machine_jacobian_scales_the_opening_column() {
    let off = kinematics::Robot::builtin().unwrap().offsets_m().to_owned();
    let frames = all_frames(&[0.2, 0.3, -1.2, 0.1, 0.0], &off);
    let chain = jacobian::upper_tip(&frames);
    let machine = jacobian::upper_tip_machine(&frames, 1.0);
    assert_eq!(machine.column(3), chain.column(3));
    assert!((machine.column(4) * 2.0 - chain.column(3)).abs().max() < 1e-15);
}
