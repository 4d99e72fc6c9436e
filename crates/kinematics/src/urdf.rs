//! The robot as URDF, built from the same description as the kinematics.
//!
//! The tree follows the paper's chain: `swing_joint`..`upper_tip_joint` reproduce A1..A5
//! (origin = the fixed part of A_i, axis = its rotation axis; A2 = T(p2)·Ry(π)·Rz(−θ2),
//! A3 = T(p3)·Rz(−π/2)·Rz(−θ3), A4, A5 = T(p)·Rz(−θ)). Because θ4 already holds the wrist
//! pitch plus the upper finger's share of the opening, the fixed plate hangs from the upper
//! gripper through `gripper_joint` (α = ω/(1+g), the upper finger's angle from the plate, about
//! +z), and the lower gripper is a `<mimic>` of `gripper_joint` with multiplier g; `lower_tip`
//! mimics `upper_tip_joint`.
//!
//! Cylinders are the way URDF users model hydraulics: URDF is a tree and cannot close a loop,
//! so each cylinder is a barrel link on a revolute joint at its cap-end pin (about the plane's
//! normal) and a rod link on a prismatic joint along the barrel (x), 0 at full retraction. The
//! loop is cut at the rod-end pin; [`passive_joint_positions`] gives the values that close it,
//! to be published with the chain joints (as `sensor_msgs/JointState`). The knighthead and the
//! gripper rods are revolute links of the same kind.

use nalgebra::{Point3, Vector2};
use urdf_rs::{
    Axis, Joint, JointLimit, JointType, Link as UrdfLink, LinkName, Mimic, Pose as UrdfPose, Vec3,
};

use crate::frames::{Part, RobotFrames};
use crate::robot::{CYLINDER_BARREL_ON, CYLINDER_NAMES, MachineJoints, Robot};

fn link(name: &str) -> UrdfLink {
    UrdfLink {
        name: name.to_owned(),
        inertial: urdf_rs::Inertial::default(),
        visual: Vec::new(),
        collision: Vec::new(),
    }
}

struct JointSpec<'a> {
    name: &'a str,
    kind: JointType,
    parent: &'a str,
    child: &'a str,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    limit: (f64, f64),
    effort: f64,
    velocity: f64,
    mimic: Option<(&'a str, f64)>,
}

fn joint(s: JointSpec<'_>) -> Joint {
    Joint {
        name: s.name.to_owned(),
        joint_type: s.kind,
        origin: UrdfPose {
            xyz: Vec3(s.xyz),
            rpy: Vec3(s.rpy),
        },
        parent: LinkName {
            link: s.parent.to_owned(),
        },
        child: LinkName {
            link: s.child.to_owned(),
        },
        axis: Axis { xyz: Vec3(s.axis) },
        limit: JointLimit {
            lower: s.limit.0,
            upper: s.limit.1,
            effort: s.effort,
            velocity: s.velocity,
            ..JointLimit::default()
        },
        calibration: None,
        dynamics: None,
        mimic: s.mimic.map(|(j, m)| Mimic {
            joint: j.to_owned(),
            multiplier: Some(m),
            offset: None,
        }),
        safety_controller: None,
    }
}

/// What the chain's joints can do, from the limits and the cylinders at mid-range.
struct Ratings {
    limits: [crate::robot::Range; 5],
    gear_ratio: f64,
    swing_speed_rad_s: f64,
    /// Each cylinder's force at supply pressure on its bore.
    force_n: [f64; 4],
    /// Nominal effort and speed of the joint each cylinder drives, from its lever arm there.
    effort: [f64; 4],
    speed: [f64; 4],
}

impl Ratings {
    fn of(robot: &Robot) -> Self {
        use core::f64::consts::PI;
        let lim = robot.limits();
        let bodies = robot.cylinder_bodies();
        let force_n = core::array::from_fn(|k| {
            robot.description().hydraulics.supply_pa * PI * 0.25 * bodies[k].bore_m.powi(2)
        });
        let mid = MachineJoints::from_array(core::array::from_fn(|k| {
            0.5 * (lim[k].lower + lim[k].upper)
        }));
        let arms = robot.cylinder_lever_arms(&mid).unwrap_or([1.0; 4]);
        Self {
            limits: *lim,
            gear_ratio: robot.gear_ratio(),
            swing_speed_rad_s: robot.description().swing_max_speed_rad_s(),
            force_n,
            effort: core::array::from_fn(|k| force_n[k] * arms[k].abs()),
            speed: core::array::from_fn(|k| bodies[k].max_speed_m_s / arms[k].abs()),
        }
    }

    /// The upper finger's share of an opening.
    fn alpha(&self, opening_rad: f64) -> f64 {
        opening_rad / (1.0 + self.gear_ratio)
    }
}

/// A revolute joint about the parent's −z (the paper's Rz(−θ)) with no limit of its own.
fn passive(name: &str, parent: &str, child: &str, xyz: [f64; 3], axis: [f64; 3]) -> Joint {
    use core::f64::consts::PI;
    joint(JointSpec {
        name,
        kind: JointType::Revolute,
        parent,
        child,
        xyz,
        rpy: [0.0; 3],
        axis,
        limit: (-PI, PI),
        effort: 0.0,
        velocity: 0.0,
        mimic: None,
    })
}

/// A1..A5: swing, boom, arm, upper gripper and upper tip.
fn chain_joints(robot: &Robot, r: &Ratings) -> Vec<Joint> {
    use core::f64::consts::PI;
    let o = robot.offsets_m();
    let xyz = |k: usize| [o[k].x, o[k].y, o[k].z];
    let lim = &r.limits;
    let revolute = |name, parent, child, k: usize, rpy, axis, limit, rating: Option<usize>| {
        joint(JointSpec {
            name,
            kind: JointType::Revolute,
            parent,
            child,
            xyz: xyz(k),
            rpy,
            axis,
            limit,
            effort: rating.map_or(5_000.0, |c| r.effort[c]),
            velocity: rating.map_or(r.swing_speed_rad_s, |c| r.speed[c]),
            mimic: None,
        })
    };
    let upper_limit = (
        lim[3].lower + r.alpha(lim[4].lower),
        lim[3].upper + r.alpha(lim[4].upper),
    );
    let (swing, boom, arm, upper) = (
        Part::Swing.link_name(),
        Part::Boom.link_name(),
        Part::Arm.link_name(),
        Part::UpperGripper.link_name(),
    );
    vec![
        revolute(
            "swing_joint",
            Part::Base.link_name(),
            swing,
            0,
            [0.0; 3],
            [0.0, 1.0, 0.0],
            (lim[0].lower, lim[0].upper),
            None,
        ),
        revolute(
            "boom_joint",
            swing,
            boom,
            1,
            [0.0, PI, 0.0],
            Z_NEG,
            (lim[1].lower, lim[1].upper),
            Some(0),
        ),
        revolute(
            "arm_joint",
            boom,
            arm,
            2,
            [0.0, 0.0, -0.5 * PI],
            Z_NEG,
            (lim[2].lower, lim[2].upper),
            Some(1),
        ),
        revolute(
            "upper_gripper_joint",
            arm,
            upper,
            3,
            [0.0; 3],
            Z_NEG,
            upper_limit,
            Some(2),
        ),
        passive("upper_tip_joint", upper, "upper_tip", xyz(4), Z_NEG),
    ]
}

const Z_NEG: [f64; 3] = [0.0, 0.0, -1.0];

/// The fixed plate on the upper finger's hinge, the lower finger geared to it (a mimic) and
/// the lower tip.
fn gripper_joints(robot: &Robot, r: &Ratings) -> Vec<Joint> {
    use core::f64::consts::PI;
    let o = robot.offsets_m();
    let (g, lim) = (r.gear_ratio, &r.limits);
    let (plate, lower) = (Part::FixedPlate.link_name(), Part::LowerGripper.link_name());
    let mut lower_tip = passive(
        "lower_tip_joint",
        lower,
        "lower_tip",
        [o[4].x, o[4].y, o[4].z],
        Z_NEG,
    );
    lower_tip.mimic = Some(Mimic {
        joint: "upper_tip_joint".to_owned(),
        multiplier: Some(1.0),
        offset: None,
    });
    vec![
        joint(JointSpec {
            name: "gripper_joint",
            kind: JointType::Revolute,
            parent: Part::UpperGripper.link_name(),
            child: plate,
            xyz: [0.0; 3],
            rpy: [0.0; 3],
            axis: [0.0, 0.0, 1.0],
            limit: (r.alpha(lim[4].lower), r.alpha(lim[4].upper)),
            effort: r.effort[3],
            velocity: r.speed[3],
            mimic: None,
        }),
        joint(JointSpec {
            name: "lower_gripper_joint",
            kind: JointType::Revolute,
            parent: plate,
            child: lower,
            xyz: [robot.description().gripper.gear_center_distance_m, 0.0, 0.0],
            rpy: [0.0, PI, 0.0],
            axis: Z_NEG,
            limit: (g * r.alpha(lim[4].lower), g * r.alpha(lim[4].upper)),
            effort: r.effort[3],
            velocity: g * r.speed[3],
            mimic: Some(("gripper_joint", g)),
        }),
        lower_tip,
    ]
}

/// The wrist linkage's moving links: the knighthead on the arm, the gripper rods on it.
fn linkage_joints(robot: &Robot) -> Vec<Joint> {
    let l = &robot.description().linkage;
    let k = l.knighthead_pivot_arm_m;
    let z = [0.0, 0.0, 1.0];
    vec![
        passive(
            "knighthead_joint",
            Part::Arm.link_name(),
            Part::Knighthead.link_name(),
            [k[0], k[1], 0.0],
            z,
        ),
        passive(
            "gripper_rods_joint",
            Part::Knighthead.link_name(),
            Part::GripperRods.link_name(),
            [l.knighthead_length_m, 0.0, 0.0],
            z,
        ),
    ]
}

/// Each cylinder as a barrel link on a revolute joint at its cap-end pin and a rod link on a
/// prismatic joint along the barrel.
fn cylinder_joints(robot: &Robot, r: &Ratings) -> Vec<Joint> {
    let c = &robot.description().cylinders;
    let bodies = robot.cylinder_bodies();
    let barrels = [
        c.boom.barrel_pin_m,
        c.arm.barrel_pin_m,
        c.wrist.barrel_pin_m,
        c.gripper.barrel_pin_m,
    ];
    let mut joints = Vec::new();
    for (k, name) in CYLINDER_NAMES.iter().enumerate() {
        let barrel = format!("{name}_cylinder_barrel");
        let rod = format!("{name}_cylinder_rod");
        joints.push(passive(
            &format!("{barrel}_joint"),
            CYLINDER_BARREL_ON[k].link_name(),
            &barrel,
            [barrels[k][0], barrels[k][1], 0.0],
            [0.0, 0.0, 1.0],
        ));
        joints.push(joint(JointSpec {
            name: &format!("{rod}_joint"),
            kind: JointType::Prismatic,
            parent: &barrel,
            child: &rod,
            xyz: [bodies[k].retracted_length_m, 0.0, 0.0],
            rpy: [0.0; 3],
            axis: [1.0, 0.0, 0.0],
            limit: (0.0, bodies[k].stroke_m),
            effort: r.force_n[k],
            velocity: bodies[k].max_speed_m_s,
            mimic: None,
        }));
    }
    joints
}

/// The URDF model of the robot: every part's link, the two tips, the cylinders' links, and
/// the joints between them, with inertials from the description's masses.
pub fn robot_urdf(robot: &Robot) -> urdf_rs::Robot {
    let r = Ratings::of(robot);
    let mut joints = chain_joints(robot, &r);
    joints.extend(gripper_joints(robot, &r));
    joints.extend(linkage_joints(robot));
    joints.extend(cylinder_joints(robot, &r));
    // The tree's links in its order: the root, then each joint's child.
    let mut links: Vec<UrdfLink> = std::iter::once(Part::Base.link_name())
        .chain(joints.iter().map(|j| j.child.link.as_str()))
        .map(link)
        .collect();
    for link in &mut links {
        if let Some(i) = link_inertial(robot, &link.name) {
            link.inertial = i;
        }
    }
    urdf_rs::Robot {
        name: robot.name().to_owned(),
        version: None,
        links,
        joints,
        materials: Vec::new(),
    }
}

/// Each massive link: its share of the description's masses, the point in its frame it
/// reaches to (its centre of mass is half way) and its cross-section.
fn mass_layout(robot: &Robot, name: &str) -> Option<(f64, [f64; 3], [f64; 2])> {
    let d = robot.description();
    let (m, p) = (&d.masses, &d.parts);
    let o = robot.offsets_m();
    let xyz = |k: usize| [o[k].x, o[k].y, o[k].z];
    let finger = p.finger_section_m;
    let pin = [2.0 * p.boss_radius_m; 2];
    let l = &d.linkage;
    // The gripper's mass: the fixed plate carries most, the fingers and the linkage the rest.
    Some(match name {
        "base_link" => (m.base_kg, xyz(0), [p.base_size_m[0], p.base_size_m[2]]),
        "swing" => (
            m.swing_kg,
            xyz(1),
            [p.turntable_size_m[0], p.turntable_size_m[2]],
        ),
        "boom" => (m.boom_kg, xyz(2), p.boom_section_m),
        "arm" => (m.arm_kg, xyz(3), p.arm_section_m),
        "fixed_plate" => (
            0.4 * m.gripper_kg,
            [d.gripper.gear_center_distance_m, 0.0, 0.0],
            finger,
        ),
        "upper_gripper" | "lower_gripper" => (0.2 * m.gripper_kg, xyz(4), finger),
        "knighthead" => (0.1 * m.gripper_kg, [l.knighthead_length_m, 0.0, 0.0], pin),
        "gripper_rods" => (0.1 * m.gripper_kg, [l.rod_length_m, 0.0, 0.0], pin),
        _ => return None,
    })
}

/// A link's `<inertial>`: a solid bar from its origin to the point it reaches, of its
/// cross-section, with its mass; centre of mass half way, inertia about it.
fn link_inertial(robot: &Robot, name: &str) -> Option<urdf_rs::Inertial> {
    let (mass, reach, [h, w]) = mass_layout(robot, name)?;
    let r = nalgebra::Vector3::from(reach);
    let length = r.norm();
    let u = if length > 1e-9 {
        r / length
    } else {
        nalgebra::Vector3::y()
    };
    // Principal moments of a box: about the bar's axis, and across it.
    let axial = mass / 12.0 * (h * h + w * w);
    let across = mass / 12.0 * (length * length + 0.5 * (h * h + w * w));
    let i = nalgebra::Matrix3::identity() * across + u * u.transpose() * (axial - across);
    let c = 0.5 * r;
    Some(urdf_rs::Inertial {
        origin: UrdfPose {
            xyz: Vec3([c.x, c.y, c.z]),
            rpy: Vec3([0.0; 3]),
        },
        mass: urdf_rs::Mass { value: mass },
        inertia: urdf_rs::Inertia {
            ixx: i[(0, 0)],
            ixy: i[(0, 1)],
            ixz: i[(0, 2)],
            iyy: i[(1, 1)],
            iyz: i[(1, 2)],
            izz: i[(2, 2)],
        },
    })
}

/// The URDF as XML text.
pub fn robot_urdf_string(robot: &Robot) -> Result<String, urdf_rs::UrdfError> {
    urdf_rs::write_to_string(&robot_urdf(robot))
}

/// Positions of every non-mimic URDF joint at a pose: the five chain joints, `gripper_joint`,
/// and the passive joints that close the cylinder and wrist loops. Passive joints whose loop
/// cannot close at this pose are left out.
pub fn passive_joint_positions(
    robot: &Robot,
    chain: &crate::JointAngles,
    opening_rad: f64,
    frames: &RobotFrames,
) -> Vec<(String, f64)> {
    let mut out: Vec<(String, f64)> = crate::CHAIN_JOINT_NAMES
        .iter()
        .zip(chain)
        .map(|(n, v)| ((*n).to_owned(), *v))
        .collect();
    out.push((
        "gripper_joint".into(),
        opening_rad / (1.0 + robot.gear_ratio()),
    ));

    let m = robot.machine_joints(chain, opening_rad);
    let cylinders = robot.cylinders(frames, &m);
    for (k, cyl) in cylinders.iter().enumerate() {
        let (Some(rod), Some(stroke)) = (cyl.rod_pin_base_m, cyl.stroke_m) else {
            continue;
        };
        let inv = CYLINDER_BARREL_ON[k].base_from_rigid(frames).inverse();
        let a: Point3<f64> = inv * cyl.barrel_pin_base_m;
        let b: Point3<f64> = inv * rod;
        let d = b - a;
        out.push((
            format!("{}_cylinder_barrel_joint", CYLINDER_NAMES[k]),
            d.y.atan2(d.x),
        ));
        out.push((format!("{}_cylinder_rod_joint", CYLINDER_NAMES[k]), stroke));
    }
    if let (Some(kh), Some(rods)) = (frames.base_from_knighthead, frames.base_from_gripper_rods) {
        let to_arm = frames.chain[2].inverse();
        let kh_arm = to_arm * kh;
        let rods_arm = to_arm * rods;
        let angle = |p: &crate::Pose| {
            let x = p.rotation.matrix().column(0);
            Vector2::new(x[0], x[1])
        };
        let (a_kh, a_rods) = (angle(&kh_arm), angle(&rods_arm));
        let kh_angle = a_kh.y.atan2(a_kh.x);
        out.push(("knighthead_joint".into(), kh_angle));
        out.push((
            "gripper_rods_joint".into(),
            crate::cylinder::wrap_pi(a_rods.y.atan2(a_rods.x) - kh_angle),
        ));
    }
    out
}

/// The URDF's joint state at a machine pose: every non-mimic joint's name and position, as
/// `sensor_msgs/JointState` carries it, so that `robot_state_publisher` with this URDF draws
/// the machine from joint states alone.
pub fn joint_positions(robot: &Robot, m: &MachineJoints) -> Vec<(String, f64)> {
    passive_joint_positions(
        robot,
        &robot.chain_angles(m),
        m.opening_rad,
        &robot.frames_at(m),
    )
}

/// The machine's joints from a URDF joint state (the inverse of [`joint_positions`]); `None`
/// when a chain joint or `gripper_joint` is missing.
pub fn machine_from_positions(
    robot: &Robot,
    position: impl Fn(&str) -> Option<f64>,
) -> Option<MachineJoints> {
    let mut chain = [0.0; 5];
    for (k, name) in crate::CHAIN_JOINT_NAMES.iter().enumerate() {
        chain[k] = position(name)?;
    }
    let opening = position("gripper_joint")? * (1.0 + robot.gear_ratio());
    Some(robot.machine_joints(&chain, opening))
}

/// The parent of each link in the URDF tree, by name.
pub fn link_parents(robot: &Robot) -> Vec<(String, String)> {
    robot_urdf(robot)
        .joints
        .into_iter()
        .map(|j| (j.child.link, j.parent.link))
        .collect()
}

/// ROS's `world` frame (z up, REP 103) from the robot's base frame (y up, the paper's).
pub fn world_from_base() -> nalgebra::Isometry3<f64> {
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::x_axis(),
            core::f64::consts::FRAC_PI_2,
        ),
    )
}
