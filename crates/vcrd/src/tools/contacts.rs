//! `vcrd contacts`: gripper–brick contacts, clearances and grasp state at one pose, as JSON.
//!
//! The grasp state is the one the gripper would reach by closing to this opening: the scene is
//! updated once slightly more open, then at the pose.

use collision::Scene;
use kinematics::Part;
use serde::Serialize;

use super::load_robot;
use crate::args::ContactsArgs;
use assets::Meshes;

#[derive(Serialize)]
struct ContactOut {
    bodies: [String; 2],
    point_m: [f64; 3],
    normal: [f64; 3],
    depth_m: f64,
}

#[derive(Serialize)]
struct BrickOut {
    position_m: [f64; 3],
    /// Brick frame's rotation as a unit quaternion (x, y, z, w).
    orientation_xyzw: [f64; 4],
    grasped: bool,
}

#[derive(Serialize)]
struct ContactsOut {
    contacts: Vec<ContactOut>,
    clearances: collision::Clearances,
    min_clearance_m: f64,
    grasp_state: &'static str,
    grasped_brick: Option<usize>,
    bricks: Vec<BrickOut>,
}

fn link_name(l: Part) -> String {
    l.mesh_name().to_owned()
}

pub fn run(args: &ContactsArgs) -> anyhow::Result<String> {
    let robot = load_robot(&args.robot)?;
    let meshes = Meshes::load(args.meshes.as_deref())?;
    let mut scene = Scene::new(&robot, |n| meshes.get(n).cloned())?;
    for [x, y, z, yaw] in &args.bricks {
        scene.add_brick([*x, *y, *z], args.pose.rad(*yaw));
    }
    let joints = args.pose.joints_rad();
    let opening = args.pose.opening_rad(&robot);
    let before = opening + 1f64.to_radians();
    scene.update(&robot.frames(&joints, before), before);
    let report = scene.update(&robot.frames(&joints, opening), opening);
    let out = ContactsOut {
        contacts: report
            .contacts
            .iter()
            .map(|c| ContactOut {
                bodies: [link_name(c.finger), format!("brick_{}", c.brick)],
                point_m: c.point_m,
                normal: c.normal,
                depth_m: c.depth_m,
            })
            .collect(),
        clearances: report.clearances,
        min_clearance_m: report.clearances.min_m(),
        grasp_state: if report.grasped.is_some() {
            "grasped"
        } else {
            "free"
        },
        grasped_brick: report.grasped,
        bricks: scene
            .bricks()
            .iter()
            .map(|b| {
                let t = b.base_from_brick.translation.vector;
                let q = b.base_from_brick.rotation;
                BrickOut {
                    position_m: [t.x, t.y, t.z],
                    orientation_xyzw: [q.i, q.j, q.k, q.w],
                    grasped: b.is_grasped(),
                }
            })
            .collect(),
    };
    Ok(serde_json::to_string_pretty(&out)?)
}
