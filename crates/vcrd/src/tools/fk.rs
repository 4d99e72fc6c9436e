//! `vcrd fk`: forward kinematics as one JSON object.

use std::collections::BTreeMap;

use kinematics::CHAIN_JOINT_NAMES;
use serde::Serialize;

use super::{load_robot, rows};
use crate::args::FkArgs;

#[derive(Serialize)]
struct CylinderOut {
    name: &'static str,
    length_m: Option<f64>,
    stroke_m: Option<f64>,
    within_limits: bool,
}

#[derive(Serialize)]
struct FkOut<'a> {
    robot: &'a str,
    joint_names: [&'static str; 5],
    joints_rad: [f64; 5],
    opening_rad: f64,
    wrist_pitch_rad: f64,
    offsets_m: [[f64; 3]; 5],
    #[serde(rename = "T05")]
    t05: [[f64; 4]; 4],
    lower_tip: [[f64; 4]; 4],
    frames: BTreeMap<&'static str, [[f64; 4]; 4]>,
    cylinders: Vec<CylinderOut>,
    joints_within_limits: bool,
    within_limits: bool,
}

pub fn run(args: &FkArgs) -> anyhow::Result<String> {
    let robot = load_robot(&args.robot)?;
    let joints_rad = args.pose.joints_rad();
    let opening_rad = args.pose.opening_rad(&robot);
    let frames = robot.frames(&joints_rad, opening_rad);
    let machine = robot.machine_joints(&joints_rad, opening_rad);
    let cylinders: Vec<CylinderOut> = robot
        .cylinders(&frames, &machine)
        .iter()
        .map(|c| CylinderOut {
            name: c.name,
            length_m: c.length_m,
            stroke_m: c.stroke_m,
            within_limits: c.within_limits,
        })
        .collect();
    let joints_within_limits = robot.within_limits(&machine);
    let within_limits = joints_within_limits && cylinders.iter().all(|c| c.within_limits);
    let out = FkOut {
        robot: robot.name(),
        joint_names: CHAIN_JOINT_NAMES,
        joints_rad,
        opening_rad,
        wrist_pitch_rad: machine.wrist_pitch_rad,
        offsets_m: robot.offsets_m().map(|v| [v.x, v.y, v.z]),
        t05: rows(&frames.chain[4].to_homogeneous()),
        lower_tip: rows(&frames.base_from_lower_tip.to_homogeneous()),
        frames: frames
            .named()
            .into_iter()
            .map(|(n, p)| (n, rows(&p.to_homogeneous())))
            .collect(),
        cylinders,
        joints_within_limits,
        within_limits,
    };
    Ok(serde_json::to_string_pretty(&out)?)
}
