//! `vcrd`: the vcr daemon and its tool subcommands.
//!
//! Errors are reported once, here, as one line on stderr: exit status 2 for usage errors
//! (clap's convention), 1 for everything else.

use std::io::Write as _;
use std::process::ExitCode;

use clap::Parser as _;

use vcrd::args::{Cli, CliCommand};
use vcrd::commands::{
    check_config, depth_site, eval, fleet_list, on_machine, paper_experiment, replay, run,
    simulated_robot,
};
use vcrd::tools;

fn main() -> ExitCode {
    station::rt::quiet_graphics_without_session();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version go to stdout with status 0; usage errors are one line with 2.
            if !e.use_stderr() {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let rendered = e.render().to_string();
            let line = rendered.lines().next().unwrap_or("invalid arguments");
            let _ = writeln!(std::io::stderr().lock(), "{line}");
            return ExitCode::from(2);
        }
    };
    vcrd::log::init();
    let result = match cli.command {
        CliCommand::Fk(a) => tools::fk::run(&a),
        CliCommand::Ik(a) => tools::ik::run(&a),
        CliCommand::Urdf(a) => tools::urdf::run(&a),
        CliCommand::Contacts(a) => tools::contacts::run(&a),
        CliCommand::Render(a) => tools::picture::run(&a),
        CliCommand::RobotSim(a) => simulated_robot::run(&a),
        CliCommand::Onboard(a) => on_machine::run(&a),
        CliCommand::EvalPredictor(a) => eval::run(&a),
        CliCommand::Run(a) => run::run(&a),
        CliCommand::Replay(a) => replay::run(&a),
        CliCommand::Experiment(a) => paper_experiment::run(&a),
        CliCommand::CheckConfig(a) => check_config::run(&a),
        CliCommand::Camera(a) => tools::camera::run(&a),
        CliCommand::DepthSite(a) => depth_site::run(&a),
        CliCommand::Fleet(a) => fleet_list::run(&a),
    };
    match result {
        Ok(text) => match writeln!(std::io::stdout().lock(), "{text}") {
            Ok(()) => ExitCode::SUCCESS,
            // A closed pipe (`vcrd fk … | head`) is not worth a panic or a message.
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
            Err(e) => report(&anyhow::Error::from(e).context("writing to stdout")),
        },
        Err(e) => report(&e),
    }
}

fn report(e: &anyhow::Error) -> ExitCode {
    let line = vcrd::report::one_line(e);
    let _ = writeln!(std::io::stderr().lock(), "error: {line}");
    ExitCode::from(1)
}
