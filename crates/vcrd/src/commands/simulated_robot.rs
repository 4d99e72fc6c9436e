//! `vcrd robot-sim`: the simulated robot as its own process, until its duration ends, SIGINT,
//! or (with `--exit-on-stdin-close`) its standard input closes; with `--devices-slcan`, its
//! devices alone as CANopen nodes, for `vcrd onboard` to drive.

use crate::args::RobotSimArgs;

pub fn run(a: &RobotSimArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    let stop = super::stop_flag(a.end.exit_on_stdin_close)?;
    station::rt::precise_timers();
    if let Some(path) = &a.devices_slcan {
        let options = a.devices_options(path, &robot)?;
        return Ok(robot_sim::devices_process::run_devices(
            robot, &options, &stop,
        )?);
    }
    let options = a.options(&robot)?;
    Ok(robot_sim::process::run(robot, &options, &stop)?)
}
