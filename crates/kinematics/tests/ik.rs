//! Inverse kinematics: round trips through FK, the choice rule, and unreachable targets.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{arb_machine, robot};
use kinematics::closed_form::base_from_upper_tip;
use kinematics::ik::{IkError, IkTarget, solve};
use nalgebra::Vector3;
use proptest::prelude::*;

fn tip(r: &kinematics::Robot, m: &kinematics::MachineJoints) -> Vector3<f64> {
    base_from_upper_tip(&r.chain_angles(m), r.offsets_m())
        .translation
        .vector
}

proptest! {
    #[test]
    fn fk_of_ik_is_the_target_with_pitch(m in arb_machine(&robot())) {
        let r = robot();
        let target = IkTarget {
            position_m: tip(&r, &m),
            pitch_rad: Some(m.boom_rad + m.arm_rad + m.wrist_pitch_rad),
            opening_rad: Some(m.opening_rad),
        };
        let s = solve(&r, &target).unwrap();
        prop_assert!((tip(&r, &s.machine) - target.position_m).norm() < 1e-9);
        prop_assert!((s.machine.wrist_pitch_rad + s.machine.boom_rad + s.machine.arm_rad - target.pitch_rad.unwrap()).abs() < 1e-9);
        prop_assert!(r.within_limits(&s.machine));
        let strokes = r.actuators(&s.machine).unwrap().strokes_m;
        prop_assert!(strokes.iter().zip(s.actuators.strokes_m).all(|(a, b)| (a - b).abs() < 1e-15));
    }

    #[test]
    fn fk_of_ik_is_the_target_without_pitch(m in arb_machine(&robot())) {
        let r = robot();
        let target = IkTarget { position_m: tip(&r, &m), pitch_rad: None, opening_rad: Some(m.opening_rad) };
        let s = solve(&r, &target).unwrap();
        prop_assert!((tip(&r, &s.machine) - target.position_m).norm() < 1e-9);
        prop_assert!(r.within_limits(&s.machine));
    }
}

#[test]
fn without_pitch_the_preferred_pitch_is_used_when_it_works() {
    let r = robot();
    let s = solve(
        &r,
        &IkTarget {
            position_m: Vector3::new(1.2, 0.3, 0.0),
            pitch_rad: None,
            opening_rad: None,
        },
    )
    .unwrap();
    assert!((s.pitch_rad - r.description().ik.preferred_pitch_rad).abs() < 1e-12);
    assert!((s.machine.opening_rad - r.description().gripper.default_opening_rad).abs() < 1e-12);
}

#[test]
fn unreachable_targets_say_why() {
    let r = robot();
    let far = IkTarget {
        position_m: Vector3::new(5.0, 0.0, 0.0),
        pitch_rad: Some(0.0),
        opening_rad: None,
    };
    assert!(matches!(solve(&r, &far), Err(IkError::OutOfReach { .. })));
    let far_any = IkTarget {
        pitch_rad: None,
        ..far
    };
    assert!(matches!(
        solve(&r, &far_any),
        Err(IkError::OutOfReach { .. })
    ));
    // Straight above the machine: reachable in length but not within the joint ranges.
    let above = IkTarget {
        position_m: Vector3::new(0.1, 2.3, 0.0),
        pitch_rad: Some(1.5),
        opening_rad: None,
    };
    let e = solve(&r, &above).unwrap_err();
    assert!(
        matches!(e, IkError::JointLimit { .. } | IkError::OutOfReach { .. }),
        "{e}"
    );
    let nan = IkTarget {
        position_m: Vector3::new(f64::NAN, 0.0, 0.0),
        pitch_rad: None,
        opening_rad: None,
    };
    assert!(matches!(solve(&r, &nan), Err(IkError::NotFinite { .. })));
    let bad_opening = IkTarget {
        position_m: Vector3::new(1.2, 0.3, 0.0),
        pitch_rad: Some(-1.5),
        opening_rad: Some(2.0),
    };
    assert!(matches!(
        solve(&r, &bad_opening),
        Err(IkError::JointLimit {
            joint: "opening",
            ..
        })
    ));
}
