//! The `robust` command: list the robots, solve a robust trajectory problem, simulate it,
//! benchmark long horizons, learn the model's error on a plant, sweep a grid of scenarios.
//!
//! In: command-line arguments (and optionally a TOML scenario). Out: the solver's log and a
//! summary on stdout, the JSON report and figures where asked; on bad input a one-line message
//! on stderr and a non-zero exit code (1 for an error, 2 for a usage error, 3 when the solve ran
//! but did not reach an optimum).

mod args;
mod bench;
mod commands;
mod error;
mod evaluate;
mod learn;
mod model_file;
mod models_cmd;
mod problem;
mod sweep;
mod toml_file;

use args::{Cli, Command};
use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Models => models_cmd::run(&mut std::io::stdout().lock()),
        Command::Solve(args) => commands::solve(args),
        Command::Simulate(args) => commands::simulate(args),
        Command::Bench(args) => bench::run(args),
        Command::Learn(args) => learn::run(args),
        Command::Sweep(args) => sweep::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
