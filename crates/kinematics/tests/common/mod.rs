//! Shared strategies for the kinematics tests.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![allow(dead_code)]

use kinematics::{MachineJoints, Robot};
use proptest::prelude::*;

pub fn robot() -> Robot {
    Robot::builtin().expect("built-in description loads")
}

/// Machine joints uniformly inside the configured ranges.
pub fn arb_machine(robot: &Robot) -> impl Strategy<Value = MachineJoints> + use<> {
    let l = *robot.limits();
    (
        l[0].lower..l[0].upper,
        l[1].lower..l[1].upper,
        l[2].lower..l[2].upper,
        l[3].lower..l[3].upper,
        l[4].lower..l[4].upper,
    )
        .prop_map(|(a, b, c, d, e)| MachineJoints::from_array([a, b, c, d, e]))
}
