//! `vcrd urdf`: the robot's URDF on stdout.

use anyhow::Context as _;

use super::load_robot;
use crate::args::RobotArg;

pub fn run(args: &RobotArg) -> anyhow::Result<String> {
    let robot = load_robot(args)?;
    kinematics::urdf::robot_urdf_string(&robot).context("writing the URDF")
}
