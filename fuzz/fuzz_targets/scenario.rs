//! Fuzzes the scenario parser (`[input] scenario`): any text gives a scenario or an error,
//! never a panic; an accepted scenario's steps are worked out against the built-in robot.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(s) = control::scenario::Scenario::from_toml_str(text)
        && let Ok(robot) = kinematics::Robot::builtin()
    {
        let _ = s.steps(&robot);
    }
});
