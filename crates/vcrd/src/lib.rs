//! The `vcrd` binary's library: argument parsing, the daemon's configuration and thread
//! wiring, and the subcommands, each turning its arguments into calls of the crates that
//! decide. `main.rs` only parses arguments and reports errors.

pub mod args;
pub mod commands;
pub mod config;
pub mod daemon;
pub mod feedback;
pub mod gamepad;
pub mod log;
pub mod rt;
pub mod service;
pub mod site_cameras;
pub mod tools;
