//! One-shot tool subcommands: each turns its arguments into the text to print.

pub mod camera;
pub mod contacts;
pub mod fk;
pub mod ik;
pub mod picture;
pub mod urdf;

use anyhow::Context as _;
use kinematics::Robot;

use crate::args::RobotArg;

/// The robot from `--robot FILE`, or the built-in one.
pub fn load_robot(arg: &RobotArg) -> anyhow::Result<Robot> {
    match &arg.robot {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading robot description {}", path.display()))?;
            Robot::from_toml_str(&text).with_context(|| format!("loading {}", path.display()))
        }
        None => Robot::builtin().context("loading the built-in robot description"),
    }
}

/// A 4×4 transform as row-major nested arrays.
pub fn rows(m: &nalgebra::Matrix4<f64>) -> [[f64; 4]; 4] {
    core::array::from_fn(|r| core::array::from_fn(|c| m[(r, c)]))
}
