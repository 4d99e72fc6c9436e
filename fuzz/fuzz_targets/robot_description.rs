//! Fuzzes the robot description parser (`--robot FILE`): any text gives a robot or an error
//! naming what is wrong, never a panic; a robot it accepts answers forward kinematics.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(robot) = kinematics::Robot::from_toml_str(text) {
        let _ = robot.frames_at(&robot.home());
    }
});
