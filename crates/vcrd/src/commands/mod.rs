//! The subcommands that run a crate's job: each turns its arguments into the crate's options
//! and calls it.

pub mod check_config;
pub mod eval;
pub mod experiment;
pub mod replay;
pub mod robot_sim;
