//! The `vcrd` binary's library: argument parsing, the configuration's flags, and the
//! subcommands, each turning its arguments into calls of the crates that do the work — the
//! station's runtime (`station`) for `vcrd run`. `main.rs` only parses arguments and reports
//! errors.

pub mod args;
pub mod commands;
pub mod log;
pub mod report;
pub mod tools;
