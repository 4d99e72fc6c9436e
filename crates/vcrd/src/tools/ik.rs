//! `vcrd ik`: inverse kinematics as one JSON object; an unreachable target is an answer
//! (`"reachable": false` with the reason), not an error.

use kinematics::MachineJoints;
use kinematics::ik::{IkTarget, solve};
use nalgebra::Vector3;
use serde::Serialize;

use super::load_robot;
use crate::args::IkArgs;

#[derive(Serialize)]
struct IkOut {
    reachable: bool,
    target_m: [f64; 3],
    joints_rad: Option<[f64; 5]>,
    machine: Option<MachineJoints>,
    strokes_m: Option<[f64; 4]>,
    pitch_rad: Option<f64>,
    reason: Option<String>,
}

pub fn run(args: &IkArgs) -> anyhow::Result<String> {
    let robot = load_robot(&args.robot)?;
    let to_rad = |v: f64| if args.deg { v.to_radians() } else { v };
    let [x, y, z] = args.target;
    let target = IkTarget {
        position_m: Vector3::new(x, y, z),
        pitch_rad: args.pitch.map(to_rad),
        opening_rad: args.opening.map(to_rad),
    };
    let out = match solve(&robot, &target) {
        Ok(s) => IkOut {
            reachable: true,
            target_m: args.target,
            joints_rad: Some(s.chain_rad),
            machine: Some(s.machine),
            strokes_m: Some(s.actuators.strokes_m),
            pitch_rad: Some(s.pitch_rad),
            reason: None,
        },
        Err(e) => IkOut {
            reachable: false,
            target_m: args.target,
            joints_rad: None,
            machine: None,
            strokes_m: None,
            pitch_rad: None,
            reason: Some(e.to_string()),
        },
    };
    Ok(serde_json::to_string_pretty(&out)?)
}
