//! The URDF read back with urdf-rs reproduces the D-H model, closes the cylinder loops, and the
//! committed `assets/robot.urdf` is up to date.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use kinematics::urdf::{passive_joint_positions, robot_urdf_string};
use kinematics::{MachineJoints, Pose, Robot};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use proptest::prelude::*;

/// Link poses from a URDF tree and joint positions (mimic joints follow their leader).
fn urdf_fk(
    model: &urdf_rs::Robot,
    positions: &HashMap<String, f64>,
) -> HashMap<String, Isometry3<f64>> {
    let by_child: HashMap<&str, &urdf_rs::Joint> = model
        .joints
        .iter()
        .map(|j| (j.child.link.as_str(), j))
        .collect();
    let value = |j: &urdf_rs::Joint| -> f64 {
        match &j.mimic {
            Some(m) => positions[&m.joint] * m.multiplier.unwrap_or(1.0) + m.offset.unwrap_or(0.0),
            None => positions.get(&j.name).copied().unwrap_or(0.0),
        }
    };
    fn pose_of(
        link: &str,
        by_child: &HashMap<&str, &urdf_rs::Joint>,
        value: &dyn Fn(&urdf_rs::Joint) -> f64,
    ) -> Isometry3<f64> {
        let Some(j) = by_child.get(link) else {
            return Isometry3::identity();
        };
        let o = &j.origin;
        let origin = Isometry3::from_parts(
            Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
            UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
        );
        let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
        let q = value(j);
        let motion = match j.joint_type {
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), q),
            ),
            urdf_rs::JointType::Prismatic => {
                Isometry3::translation(axis.x * q, axis.y * q, axis.z * q)
            }
            _ => Isometry3::identity(),
        };
        pose_of(&j.parent.link, by_child, value) * origin * motion
    }
    model
        .links
        .iter()
        .map(|l| (l.name.clone(), pose_of(&l.name, &by_child, &value)))
        .collect()
}

fn close(a: &Isometry3<f64>, b: &Pose) -> f64 {
    (a.to_homogeneous() - b.to_homogeneous()).abs().max()
}

fn arb_machine() -> impl Strategy<Value = MachineJoints> {
    let r = Robot::builtin().unwrap();
    let l = *r.limits();
    proptest::array::uniform5(0.0f64..1.0).prop_map(move |u| {
        MachineJoints::from_array(core::array::from_fn(|k| {
            l[k].lower + u[k] * (l[k].upper - l[k].lower)
        }))
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn urdf_chain_gives_the_dh_frames(m in arb_machine()) {
        let robot = Robot::builtin().unwrap();
        let model = urdf_rs::read_from_string(&robot_urdf_string(&robot).unwrap()).unwrap();
        let chain = robot.chain_angles(&m);
        let frames = robot.frames(&chain, m.opening_rad);
        let positions: HashMap<String, f64> =
            passive_joint_positions(&robot, &chain, m.opening_rad, &frames).into_iter().collect();
        let links = urdf_fk(&model, &positions);
        for (name, pose) in frames.named() {
            prop_assert!(close(&links[name], &pose) < 1e-9, "{name}");
        }
        // Each cylinder's rod link lands on the rod pin it is cut from.
        for c in robot.cylinders(&frames, &m) {
            let rod = links[&format!("{}_cylinder_rod", c.name)].translation.vector;
            let pin = c.rod_pin_base_m.unwrap().coords;
            prop_assert!((rod - pin).norm() < 1e-9, "{} rod end off its pin", c.name);
        }
        // The gripper rods end on the fixed plate's rod pin.
        let l = &robot.description().linkage;
        let rods_end = links["gripper_rods"] * Point3::new(l.rod_length_m, 0.0, 0.0);
        let plate_pin = frames.base_from_fixed_plate * Point3::new(l.rod_pin_plate_m[0], l.rod_pin_plate_m[1], 0.0);
        prop_assert!((rods_end - plate_pin).norm() < 1e-9);
    }
}

#[test]
fn urdf_names_the_chain_joints_like_fk_and_mimics_the_lower_gripper() {
    let robot = Robot::builtin().unwrap();
    let model = urdf_rs::read_from_string(&robot_urdf_string(&robot).unwrap()).unwrap();
    for name in kinematics::CHAIN_JOINT_NAMES {
        assert!(model.joints.iter().any(|j| j.name == name), "{name}");
    }
    let lower = model
        .joints
        .iter()
        .find(|j| j.name == "lower_gripper_joint")
        .unwrap();
    assert_eq!(
        lower.mimic.as_ref().map(|m| m.joint.as_str()),
        Some("gripper_joint")
    );
    for link in ["upper_tip", "lower_tip"] {
        assert!(model.links.iter().any(|l| l.name == link), "{link}");
    }
}

#[test]
fn committed_urdf_is_up_to_date() {
    let robot = Robot::builtin().unwrap();
    let fresh = robot_urdf_string(&robot).unwrap() + "\n";
    let committed = include_str!("../../assets/robot.urdf");
    assert!(
        committed == fresh,
        "assets/robot.urdf is stale: run `cargo xtask urdf`"
    );
}

#[test]
fn urdf_links_carry_the_descriptions_masses_with_physical_inertias() {
    let robot = Robot::builtin().unwrap();
    let model = urdf_rs::read_from_string(&robot_urdf_string(&robot).unwrap()).unwrap();
    let m = &robot.description().masses;
    let mass = |name: &str| {
        model
            .links
            .iter()
            .find(|l| l.name == name)
            .map(|l| l.inertial.mass.value)
            .unwrap()
    };
    for (link, kg) in [
        ("base_link", m.base_kg),
        ("boom", m.boom_kg),
        ("arm", m.arm_kg),
    ] {
        assert!((mass(link) - kg).abs() < 1e-9, "{link}: {}", mass(link));
    }
    let gripper: f64 = [
        "fixed_plate",
        "upper_gripper",
        "lower_gripper",
        "knighthead",
        "gripper_rods",
    ]
    .iter()
    .map(|n| mass(n))
    .sum();
    assert!((gripper - m.gripper_kg).abs() < 1e-9, "{gripper}");
    for l in model.links.iter().filter(|l| l.inertial.mass.value > 0.0) {
        let i = &l.inertial.inertia;
        let t = nalgebra::Matrix3::new(
            i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
        );
        // A rigid body's inertia is positive definite and its principal moments satisfy the
        // triangle inequality: what a dynamics library checks before it accepts a link.
        let e = t.symmetric_eigenvalues();
        assert!(e.iter().all(|v| *v > 0.0), "{}: {e:?}", l.name);
        for k in 0..3 {
            assert!(
                e[k] <= e[(k + 1) % 3] + e[(k + 2) % 3] + 1e-12,
                "{}: {e:?}",
                l.name
            );
        }
    }
}
