//! Eqs. (7)–(18) transcribed exactly as the paper prints them, to test them against eq. (6).
//!
//! The tests below are how the errata listed in the crate docs were found; they pin down that
//! exactly those entries are wrong and that the corrections make them right.

use super::tests::{arb_joints, arb_offsets};
use crate::chain::{JointAngles, Offsets, base_from_upper_tip_product};
use proptest::prelude::*;

/// The printed entries, by name.
struct Printed {
    entries: [(&'static str, f64); 12],
}

fn printed(j: &JointAngles, o: &Offsets, corrected: bool) -> Printed {
    let (s1, c1) = j[0].sin_cos();
    let (s2, c2) = j[1].sin_cos();
    let (s3, c3) = j[2].sin_cos();
    let (s4, c4) = j[3].sin_cos();
    let (s5, c5) = j[4].sin_cos();
    let [p1, p2, p3, p4, p5] = o;
    let (x1, y1, z1) = (p1.x, p1.y, p1.z);
    let (x2, y2, z2) = (p2.x, p2.y, p2.z);
    let (x3, y3, z3) = (p3.x, p3.y, p3.z);
    let (x4, y4, z4) = (p4.x, p4.y, p4.z);
    let (x5, y5, z5) = (p5.x, p5.y, p5.z);
    // Recurring brackets, spelled as printed.
    let a = s3 * c4 + c3 * s4;
    let b = c3 * c4 - s3 * s4;
    let c = s3 * s4 - c3 * c4;
    let d = c3 * s4 + s3 * c4;

    let px = x5 * (c1 * c2 * a + c1 * s2 * b) + y5 * (c1 * c2 * c + c1 * s2 * d) - s1 * z5
        + c1 * c2 * (s3 * x4 - c3 * y4 - x3)
        + c1 * s2 * (c3 * x4 + s3 * y4 - y3)
        - s1 * (z3 + z4)
        + c1 * x2
        + s1 * z2
        + x1;
    // Printed: "... + Y4 + Y5"; the product gives "+ Y2 + Y1".
    let py_tail = if corrected { y2 + y1 } else { y4 + y5 };
    let py = x5 * (s2 * a - c2 * b) + y5 * (s2 * c - c2 * d) + s2 * (s3 * x4 - c3 * y4 - x3)
        - c2 * (c3 * x4 + s3 * y4 - y3)
        + py_tail;
    // Printed: "−Y5[S1C2(…) − S1S2(…)]"; the product gives "+ S1S2(…)" inside the bracket.
    let pz_sign = if corrected { 1.0 } else { -1.0 };
    let pz = -x5 * (s1 * c2 * a + s1 * s2 * b)
        - y5 * (s1 * c2 * c + pz_sign * s1 * s2 * d)
        - c1 * z5
        - s1 * c2 * (s3 * x4 - c3 * y4 - x3)
        - s1 * s2 * (c3 * x4 + s3 * y4 - y3)
        - c1 * (z3 + z4)
        + c1 * z2
        - s1 * x2
        + z1;
    let nx = c5 * (c1 * c2 * a + c1 * s2 * b) - s5 * (c1 * c2 * c + c1 * s2 * d);
    let ny = c5 * (s2 * a - c2 * b) - s5 * (s2 * c - c2 * d);
    let nz = c5 * (-s1 * c2 * a - s1 * s2 * b) + s5 * (s1 * c2 * c + s1 * s2 * d);
    let ox = s5 * (c1 * c2 * a + c1 * s2 * b) + c5 * (c1 * c2 * c + c1 * s2 * d);
    let oy = s5 * (s2 * a - c2 * b) + c5 * (s2 * c - c2 * d);
    let oz = -s5 * (s1 * c2 * a + s1 * s2 * b) - c5 * (s1 * c2 * c + s1 * s2 * d);
    // Printed: "a_x = S1"; the product gives −S1.
    let ax = if corrected { -s1 } else { s1 };
    let ay = 0.0;
    let az = -c1;
    Printed {
        entries: [
            ("nx", nx),
            ("ox", ox),
            ("ax", ax),
            ("px", px),
            ("ny", ny),
            ("oy", oy),
            ("ay", ay),
            ("py", py),
            ("nz", nz),
            ("oz", oz),
            ("az", az),
            ("pz", pz),
        ],
    }
}

/// Names of the printed entries that disagree with eq. (6).
fn wrong_entries(j: &JointAngles, o: &Offsets, corrected: bool) -> Vec<&'static str> {
    let t = base_from_upper_tip_product(j, o);
    printed(j, o, corrected)
        .entries
        .iter()
        .enumerate()
        .filter(|(k, (_, value))| (t[(k / 4, k % 4)] - value).abs() > 1e-9)
        .map(|(_, (name, _))| *name)
        .collect()
}

#[test]
fn generic_pose_finds_exactly_the_three_errata() {
    let j = [0.3, -0.7, 1.1, 0.4, -0.2];
    let o = [
        nalgebra::Vector3::new(0.1, 0.2, 0.3),
        nalgebra::Vector3::new(0.4, -0.5, 0.6),
        nalgebra::Vector3::new(-0.7, 0.8, 0.9),
        nalgebra::Vector3::new(1.0, -1.1, 1.2),
        nalgebra::Vector3::new(1.3, 1.4, -1.5),
    ];
    assert_eq!(wrong_entries(&j, &o, false), ["ax", "py", "pz"]);
    assert!(wrong_entries(&j, &o, true).is_empty());
}

proptest! {
    #[test]
    fn corrected_equations_match_the_product(j in arb_joints(), o in arb_offsets()) {
        let wrong = wrong_entries(&j, &o, true);
        prop_assert!(wrong.is_empty(), "{wrong:?}");
    }

    #[test]
    fn only_the_errata_ever_disagree(j in arb_joints(), o in arb_offsets()) {
        for name in wrong_entries(&j, &o, false) {
            prop_assert!(["ax", "py", "pz"].contains(&name), "{name}");
        }
    }
}
