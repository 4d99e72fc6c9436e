//! The robot model: description checks, cylinders both ways, speed maps, the geared gripper.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{arb_machine, robot};
use kinematics::cylinder::CylinderError;
use kinematics::robot::BUILTIN_DESCRIPTION;
use kinematics::{ActuatorPositions, DescriptionError, MachineJoints, Robot};
use nalgebra::Point3;
use proptest::prelude::*;

#[test]
fn builtin_stroke_limits_contain_the_working_ranges() {
    let r = robot();
    for (k, (stated, allowed)) in r.limits().iter().zip(r.stroke_limits()).enumerate() {
        assert!(
            allowed.lower <= stated.lower && stated.upper <= allowed.upper,
            "joint {k}"
        );
    }
}

#[test]
fn stroke_ends_map_to_the_stroke_limits() {
    let r = robot();
    let lim = r.stroke_limits();
    for (k, body) in r.cylinder_bodies().iter().enumerate() {
        for stroke in [0.0, body.stroke_m] {
            let mut strokes = [0.5 * 0.0; 4];
            for (j, b) in r.cylinder_bodies().iter().enumerate() {
                strokes[j] = 0.5 * b.stroke_m;
            }
            strokes[k] = stroke;
            let m = r
                .joints_from_actuators(&ActuatorPositions {
                    swing_rad: 0.0,
                    strokes_m: strokes,
                })
                .unwrap();
            let v = m.to_array()[k + 1];
            let range = lim[k + 1];
            let at_end = (v - range.lower).abs() < 1e-9 || (v - range.upper).abs() < 1e-9;
            assert!(
                at_end,
                "{} stroke {stroke}: {v} not an end of {range:?}",
                body.name
            );
        }
    }
}

fn with(edit: impl Fn(&mut toml::Table)) -> Result<Robot, DescriptionError> {
    let mut table: toml::Table = toml::from_str(BUILTIN_DESCRIPTION).unwrap();
    edit(&mut table);
    Robot::from_toml_str(&toml::to_string(&table).unwrap())
}

fn set(table: &mut toml::Table, path: &[&str], value: toml::Value) {
    let (last, parents) = path.split_last().unwrap();
    let mut t = table;
    for p in parents {
        t = t.get_mut(*p).unwrap().as_table_mut().unwrap();
    }
    t.insert((*last).to_owned(), value);
}

fn field_of(e: DescriptionError) -> String {
    match e {
        DescriptionError::Invalid { field, .. } => field,
        DescriptionError::Parse(p) => format!("parse: {p}"),
    }
}

#[test]
fn bad_descriptions_name_the_field() {
    let cases: Vec<(&[&str], toml::Value, &str)> = vec![
        (
            &["cylinders", "boom", "stroke_m"],
            f64::NAN.into(),
            "cylinders.boom.stroke_m",
        ),
        (
            &["chain", "a3_m"],
            vec![f64::INFINITY, 0.0, 0.0].into(),
            "chain.a3_m",
        ),
        (
            &["cylinders", "arm", "stroke_m"],
            0.5.into(),
            "cylinders.arm.stroke_m",
        ),
        (
            &["joints", "boom", "upper_rad"],
            1.4.into(),
            "joints.boom.upper_rad",
        ),
        (
            &["joints", "wrist", "lower_rad"],
            (-1.6).into(),
            "joints.wrist.lower_rad",
        ),
        (&["joints", "wrist", "lower_rad"], (-1.8).into(), "linkage"),
        (&["linkage", "knighthead_length_m"], 0.01.into(), "linkage"),
        (
            &["linkage", "knuckle_side"],
            0.into(),
            "linkage.knuckle_side",
        ),
        (
            &["gripper", "gear_ratio"],
            (-1.0).into(),
            "gripper.gear_ratio",
        ),
        (
            &["joints", "arm", "lower_rad"],
            (-0.5).into(),
            "joints.arm.upper_rad",
        ),
        (
            &["cylinders", "gripper", "retracted_length_m"],
            0.2.into(),
            "cylinders.gripper.stroke_m",
        ),
        (
            &["cylinders", "boom", "stroke_m"],
            0.25.into(),
            "joints.boom.upper_rad",
        ),
        (
            &["detailed_plant", "pump_flow_m3_s"],
            0.0.into(),
            "detailed_plant.pump_flow_m3_s",
        ),
        (
            &["detailed_plant", "stiction_pa"],
            f64::NAN.into(),
            "detailed_plant.stiction_pa",
        ),
        (
            &["detailed_plant", "spool_hysteresis"],
            0.7.into(),
            "detailed_plant.spool_hysteresis",
        ),
        (
            &["detailed_plant", "relief_pa"],
            1.0e5.into(),
            "detailed_plant.relief_pa",
        ),
    ];
    for (path, value, expected) in cases {
        let err = with(|t| set(t, path, value.clone())).expect_err(expected);
        let shown = err.to_string();
        assert_eq!(field_of(err), expected, "{path:?} = {value}: {shown}");
    }
}

#[test]
fn malformed_toml_and_unknown_fields_are_parse_errors() {
    assert!(matches!(
        Robot::from_toml_str("name = "),
        Err(DescriptionError::Parse(_))
    ));
    let err = with(|t| set(t, &["chain", "a6_m"], vec![0.0, 0.0, 0.0].into())).unwrap_err();
    assert!(err.to_string().contains("a6_m"), "{err}");
    let err = with(|t| {
        t.get_mut("cylinders")
            .unwrap()
            .as_table_mut()
            .unwrap()
            .remove("wrist");
    })
    .unwrap_err();
    assert!(err.to_string().contains("wrist"), "{err}");
}

#[test]
fn out_of_range_strokes_are_errors_not_nan() {
    let r = robot();
    let ok = r
        .actuators(&MachineJoints::from_array(core::array::from_fn(|k| {
            0.5 * (r.limits()[k].lower + r.limits()[k].upper)
        })))
        .unwrap();
    for (k, bad) in [(0, -0.001), (1, 0.331), (2, f64::NAN), (3, 1.0)] {
        let mut a = ok;
        a.strokes_m[k] = bad;
        let e = r.joints_from_actuators(&a).unwrap_err();
        assert!(
            matches!(
                e,
                CylinderError::LengthOutOfRange { .. } | CylinderError::NotFinite { .. }
            ),
            "{e}"
        );
    }
}

proptest! {
    #[test]
    fn strokes_round_trip(m in arb_machine(&robot())) {
        let r = robot();
        let a = r.actuators(&m).unwrap();
        for (s, b) in a.strokes_m.iter().zip(r.cylinder_bodies()) {
            prop_assert!((0.0..=b.stroke_m).contains(s));
        }
        let back = r.joints_from_actuators(&a).unwrap();
        for (x, y) in back.to_array().iter().zip(m.to_array()) {
            prop_assert!((x - y).abs() < 1e-9, "{back:?} vs {m:?}");
        }
    }

    #[test]
    fn speed_maps_match_finite_differences_and_invert(m in arb_machine(&robot()), rates in proptest::array::uniform5(-0.5f64..0.5)) {
        let r = robot();
        let rates = MachineJoints::from_array(rates);
        let (swing, speeds) = r.cylinder_speeds(&m, &rates).unwrap();
        let h = 1e-6;
        let step = |sign: f64| MachineJoints::from_array(core::array::from_fn(|k| m.to_array()[k] + sign * h * rates.to_array()[k]));
        let (lp, lm) = (r.cylinder_lengths(&step(1.0)).unwrap(), r.cylinder_lengths(&step(-1.0)).unwrap());
        for k in 0..4 {
            let fd = (lp[k] - lm[k]) / (2.0 * h);
            prop_assert!((fd - speeds[k]).abs() < 1e-6, "cylinder {k}: {fd} vs {}", speeds[k]);
        }
        let back = r.joint_rates(&m, swing, &speeds).unwrap();
        for (x, y) in back.to_array().iter().zip(rates.to_array()) {
            prop_assert!((x - y).abs() < 1e-9);
        }
    }

    #[test]
    fn lower_tip_mirrors_upper_tip_through_the_gripper_plane(m in arb_machine(&robot())) {
        let r = robot();
        let chain = r.chain_angles(&m);
        let f = r.frames(&chain, m.opening_rad);
        let plate_inv = f.base_from_fixed_plate.inverse();
        let up = plate_inv * Point3::from(f.chain[4].translation.vector);
        let low = plate_inv * Point3::from(f.base_from_lower_tip.translation.vector);
        let d = r.description().gripper.gear_center_distance_m;
        // Gear ratio 1: mirror across x = d/2 in the plate's plane.
        prop_assert!((low.x - (d - up.x)).abs() < 1e-12);
        prop_assert!((low.y - up.y).abs() < 1e-12);
        prop_assert!((low.z + up.z).abs() < 1e-12);
        // The fixed plate's pitch is θ2 + θ3 + ψ above horizontal in the swing plane.
        let swing_inv = f.chain[0].inverse();
        let axis = (swing_inv * f.base_from_fixed_plate).rotation * -nalgebra::Vector3::y();
        let pitch = axis.y.atan2(axis.x);
        let expected = kinematics::cylinder::wrap_pi(m.boom_rad + m.arm_rad + m.wrist_pitch_rad);
        prop_assert!(kinematics::cylinder::wrap_pi(pitch - expected).abs() < 1e-12);
    }
}

#[test]
fn gripper_can_clamp_a_standard_brick_both_ways() {
    // The fingertips must be able to close to the brick's 53 mm and 115 mm dimensions within
    // the opening range, with room to open past its 240 mm length.
    let r = robot();
    let gap = |opening: f64| {
        let m = MachineJoints {
            opening_rad: opening,
            ..MachineJoints::default()
        };
        let f = r.frames(&r.chain_angles(&m), opening);
        (f.chain[4].translation.vector - f.base_from_lower_tip.translation.vector).norm()
    };
    let lim = r.limits()[4];
    assert!(gap(lim.lower) < 0.053, "closed gap {}", gap(lim.lower));
    assert!(gap(lim.upper) > 0.240 + 0.05, "open gap {}", gap(lim.upper));
}

#[test]
fn machine_parameters_are_checked_and_named() {
    let bad =
        |path: &[&str], v: toml::Value| field_of(with(|t| set(t, path, v.clone())).unwrap_err());
    assert_eq!(
        bad(&["hydraulics", "return_pa"], toml::Value::Float(20.0e6)),
        "hydraulics.return_pa"
    );
    assert_eq!(
        bad(&["masses", "boom_kg"], toml::Value::Float(-1.0)),
        "masses.boom_kg"
    );
    assert_eq!(
        bad(&["controller", "watchdog_s"], toml::Value::Float(0.0)),
        "controller.watchdog_s"
    );
    assert_eq!(
        bad(&["cylinders", "arm", "dead_band"], toml::Value::Float(0.7)),
        "cylinders.arm.dead_band"
    );
    let no_swing_speed = with(|t| {
        t["joints"]["swing"]
            .as_table_mut()
            .unwrap()
            .remove("max_speed_rad_s");
    });
    assert_eq!(
        field_of(no_swing_speed.unwrap_err()),
        "joints.swing.max_speed_rad_s"
    );
    // A section left out is a parse error naming it, not a silent default.
    let missing = with(|t| {
        t.remove("controller");
    });
    assert!(
        field_of(missing.unwrap_err()).contains("controller"),
        "the error names the missing section"
    );
}
