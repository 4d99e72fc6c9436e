//! Command-line arguments of every subcommand, and the parsers that reject bad numbers early.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "vcrd", version, about = "vcr: the virtual construction robot")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Forward kinematics: every frame, the fingertips and the cylinders for five chain angles.
    Fk(FkArgs),
    /// Inverse kinematics: joint angles and cylinder strokes for an upper-fingertip target.
    Ik(IkArgs),
    /// Print the robot's URDF.
    Urdf(RobotArg),
    /// Gripper–brick contacts, clearances and grasp state at one pose.
    Contacts(ContactsArgs),
    /// Render the robot (and optionally its delayed ghost) to a PNG, headless.
    Render(RenderArgs),
    /// The simulated robot: the far end of the link, as a separate process.
    RobotSim(crate::robot_sim::RobotSimArgs),
    /// Evaluate the delay-compensating predictor against the simulated robot.
    EvalPredictor(crate::eval::EvalArgs),
    /// Run the daemon: control loop, predictor, safety, operator input and the link.
    Run(crate::daemon::RunArgs),
    /// Summarise a recording, render it to PNG frames, or serve it to the Foxglove app.
    Replay(crate::replay::ReplayArgs),
    /// Run a scenario end to end (predictor on and off) and write its report.
    Experiment(crate::experiment::ExperimentArgs),
}

#[derive(Debug, Args)]
pub struct RobotArg {
    /// Robot description (TOML); default: the built-in lab machine.
    #[arg(long, value_name = "FILE")]
    pub robot: Option<PathBuf>,
}

/// A pose on the command line: the five chain angles and the opening.
#[derive(Debug, Args)]
pub struct PoseArgs {
    /// θ1..θ5, comma-separated (radians unless --deg).
    #[arg(long, value_name = "T1,T2,T3,T4,T5", value_parser = parse_joints, allow_hyphen_values = true)]
    pub joints: [f64; 5],
    /// Angle between the fingers (default: the description's default opening).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub opening: Option<f64>,
    /// Angles on the command line are in degrees.
    #[arg(long)]
    pub deg: bool,
}

impl PoseArgs {
    /// An angle from the command line in radians.
    pub fn rad(&self, v: f64) -> f64 {
        if self.deg { v.to_radians() } else { v }
    }

    pub fn joints_rad(&self) -> [f64; 5] {
        self.joints.map(|v| self.rad(v))
    }

    /// The opening, or the description's default.
    pub fn opening_rad(&self, robot: &kinematics::Robot) -> f64 {
        self.opening
            .map(|v| self.rad(v))
            .unwrap_or(robot.description().gripper.default_opening_rad)
    }
}

#[derive(Debug, Args)]
pub struct FkArgs {
    #[command(flatten)]
    pub pose: PoseArgs,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct IkArgs {
    /// Upper fingertip position x,y,z in metres, base frame (Y up).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_target, allow_hyphen_values = true)]
    pub target: [f64; 3],
    /// Gripper pitch above horizontal (default: the solver picks, see the kinematics docs).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub pitch: Option<f64>,
    /// Angle between the fingers (default: the description's default opening).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub opening: Option<f64>,
    /// Angles on the command line are in degrees.
    #[arg(long)]
    pub deg: bool,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct ContactsArgs {
    #[command(flatten)]
    pub pose: PoseArgs,
    /// A brick: x,y,z of the centre of its bottom face (m, base frame) and yaw about +y; repeat
    /// for more bricks.
    #[arg(long = "brick", value_name = "X,Y,Z,YAW", value_parser = parse_brick, allow_hyphen_values = true)]
    pub bricks: Vec<[f64; 4]>,
    /// Directory of part meshes (`NAME.stl`); default: the built-in meshes.
    #[arg(long, value_name = "DIR")]
    pub meshes: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The robot drawn solid.
    #[command(flatten)]
    pub pose: PoseArgs,
    /// θ1..θ5 of a second robot drawn as a translucent ghost (the delayed real machine).
    #[arg(long, value_name = "T1,T2,T3,T4,T5", value_parser = parse_joints, allow_hyphen_values = true)]
    pub ghost_joints: Option<[f64; 5]>,
    /// The ghost's opening (default: the same as --opening).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub ghost_opening: Option<f64>,
    /// A brick: x,y,z of the centre of its bottom face and yaw about +y; repeat for more.
    #[arg(long = "brick", value_name = "X,Y,Z,YAW", value_parser = parse_brick, allow_hyphen_values = true)]
    pub bricks: Vec<[f64; 4]>,
    /// Output PNG.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1280, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub width: u32,
    #[arg(long, default_value_t = 720, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub height: u32,
    /// operator, side, top, gripper or orbit:YAW,PITCH[,DISTANCE] (degrees, metres).
    #[arg(long, default_value = "operator", value_parser = parse_camera)]
    pub camera: render::CameraName,
    /// MSAA samples: 4 (anti-aliased) or 1.
    #[arg(long, default_value_t = 4, value_parser = parse_msaa)]
    pub msaa: u32,
    /// Directory of part meshes (`NAME.stl`); default: the built-in meshes.
    #[arg(long, value_name = "DIR")]
    pub meshes: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArg,
}

fn parse_msaa(s: &str) -> Result<u32, String> {
    match s {
        "1" => Ok(1),
        "4" => Ok(4),
        _ => Err(format!("`{s}`: MSAA takes 1 or 4 samples")),
    }
}

fn parse_camera(s: &str) -> Result<render::CameraName, String> {
    s.parse()
}

fn parse_finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

fn parse_list<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != N {
        return Err(format!(
            "expected {N} comma-separated numbers, got {}",
            parts.len()
        ));
    }
    let mut out = [0.0; N];
    for (dst, part) in out.iter_mut().zip(parts) {
        *dst = parse_finite(part)?;
    }
    Ok(out)
}

fn parse_joints(s: &str) -> Result<[f64; 5], String> {
    parse_list::<5>(s)
}

fn parse_target(s: &str) -> Result<[f64; 3], String> {
    parse_list::<3>(s)
}

pub(crate) fn parse_brick(s: &str) -> Result<[f64; 4], String> {
    parse_list::<4>(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_reject_wrong_counts_and_non_finite_numbers() {
        assert_eq!(parse_joints("0,1,2,3,-4"), Ok([0.0, 1.0, 2.0, 3.0, -4.0]));
        assert!(parse_joints("0,1,2,3").is_err());
        assert!(parse_joints("0,1,2,3,x").is_err());
        assert!(parse_joints("0,1,2,3,NaN").is_err());
        assert!(parse_target("0,inf,0").is_err());
    }
}
