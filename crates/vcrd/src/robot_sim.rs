//! `vcrd robot-sim`: the simulated robot as its own process.

use crate::args::RobotSimArgs;

pub fn run(a: &RobotSimArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    Ok(robot_sim::process::run(robot, &a.options()?)?)
}
