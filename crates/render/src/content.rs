//! What is drawn: the robot's parts at their link frames, the cylinders built from their pins,
//! bricks and work surface, each with its material; the ghost robot in one translucent colour.

use assets::palette::{BRICK, CHROME, DARK, GHOST, Material, PAINT, STEEL, SURFACE};
use collision::cylinders;
use kinematics::{MachineJoints, Part, Robot, RobotFrames};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, Unit, Vector3};

/// The meshes the renderer uploads, by index: the generated parts in their order, then a
/// unit cylinder (radius 1, from z = 0 to z = 1) scaled per cylinder barrel and rod.
pub const MESH_NAMES: &[&str] = &collision::parts::PART_NAMES;

pub const UNIT_CYLINDER: usize = MESH_NAMES.len();

/// Mesh indices of the gripper's parts (plate, fingers, rods, knighthead) and of the arm.
pub const GRIPPER_MESHES: [usize; 5] = [4, 5, 6, 7, 8];
pub const FINGER_MESHES: [usize; 2] = [5, 6];
pub const ARM_MESH: usize = 3;

/// One mesh instance.
#[derive(Clone, Copy, Debug)]
pub struct Item {
    pub mesh: usize,
    pub model: Matrix4<f32>,
    pub normal: Matrix3<f32>,
    pub material: Material,
    /// Drawn as its feature edges' outline in the material's colour, not shaded.
    pub outline: bool,
}

fn rigid(mesh: usize, pose: &kinematics::Pose, material: Material) -> Item {
    Item {
        mesh,
        model: nalgebra::convert(pose.to_homogeneous()),
        normal: nalgebra::convert(*pose.rotation.matrix()),
        material,
        outline: false,
    }
}

fn segment(seg: &cylinders::Segment, material: Material) -> Option<Item> {
    let axis = seg.to_m - seg.from_m;
    let len = axis.norm();
    if len <= 0.0 {
        return None;
    }
    let rot = Rotation3::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
        Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::x()), core::f64::consts::PI)
    });
    let iso = Isometry3::from_parts(Translation3::from(seg.from_m.coords), rot.into());
    let scale = Vector3::new(seg.radius_m, seg.radius_m, len);
    let model = iso.to_homogeneous() * Matrix4::new_nonuniform_scaling(&scale);
    // Normals go through the inverse transpose: R · S⁻¹.
    let normal = rot.matrix() * Matrix3::from_diagonal(&scale.map(|s| 1.0 / s));
    Some(Item {
        mesh: UNIT_CYLINDER,
        model: nalgebra::convert(model),
        normal: nalgebra::convert(normal),
        material,
        outline: false,
    })
}

/// Each part's material: the steelwork painted, the fingers bare steel, base and linkage dark.
fn material(part: Part) -> Material {
    match part {
        Part::Base | Part::GripperRods | Part::Knighthead => DARK,
        Part::Swing | Part::Boom | Part::Arm | Part::FixedPlate => PAINT,
        Part::UpperGripper | Part::LowerGripper => STEEL,
    }
}

/// The robot at chain angles θ1..θ5 and an opening: nine parts and four cylinders. `ghost`
/// draws it all in the ghost colour.
pub fn robot_items(
    robot: &Robot,
    chain: &kinematics::JointAngles,
    opening_rad: f64,
    ghost: bool,
    out: &mut Vec<Item>,
) {
    let frames: RobotFrames = robot.frames(chain, opening_rad);
    let pick = |m: Material| if ghost { GHOST } else { m };
    // Mesh k is part k: the meshes are uploaded in `Part::ALL`'s order.
    for (mesh, part) in Part::ALL.iter().enumerate() {
        if let Some(pose) = part.base_from(&frames) {
            out.push(rigid(mesh, &pose, pick(material(*part))));
        }
    }
    let m: MachineJoints = robot.machine_joints(chain, opening_rad);
    for (state, body) in robot
        .cylinders(&frames, &m)
        .iter()
        .zip(robot.cylinder_bodies())
    {
        if let Some(solid) = cylinders::solid(state, body) {
            out.extend(segment(&solid.barrel, pick(PAINT)));
            out.extend(segment(&solid.rod, pick(CHROME)));
        }
    }
}

/// A polyline as a chain of rods of `radius_m` (a path drawn in the scene).
pub fn polyline_items(
    points: &[nalgebra::Point3<f64>],
    radius_m: f64,
    material: Material,
    out: &mut Vec<Item>,
) {
    for w in points.windows(2) {
        let seg = cylinders::Segment {
            from_m: w[0],
            to_m: w[1],
            radius_m,
        };
        out.extend(segment(&seg, material));
    }
}

/// Bricks and the work surface.
pub fn world_items(bricks: &[Isometry3<f64>], out: &mut Vec<Item>) {
    out.push(rigid(10, &kinematics::Pose::identity(), SURFACE));
    for b in bricks {
        let pose = kinematics::Pose::from_parts(b.translation, b.rotation.to_rotation_matrix());
        out.push(rigid(9, &pose, BRICK));
    }
}
