//! The vcr daemon's library: control loop, predictor, safety, operator input, the simulated
//! robot, and the tool subcommands. `main.rs` only parses arguments and reports errors.

pub mod args;
pub mod assets;
pub mod config;
pub mod control;
pub mod daemon;
pub mod eval;
pub mod experiment;
pub mod gamepad;
pub mod gate;
pub mod hydraulics;
pub mod live;
pub mod operator;
pub mod predictor;
pub mod record;
pub mod replay;
pub mod robot_sim;
pub mod rt;
pub mod safety;
pub mod scenario;
pub mod sim;
pub mod stats;
pub mod tools;
pub mod view;
