//! `cadet`: glue around `cadet-core`. Parses flags into validated settings,
//! runs the work, prints or writes the results. The method lives in the core.

mod bench;
mod cli;
mod figures;
mod report;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match args.command {
        cli::Command::Bench(flags) => match flags.settings() {
            Ok(settings) => exit_with(bench::run(&settings)),
            Err(err) => {
                eprintln!("cadet bench: {err:#}");
                ExitCode::from(2)
            }
        },
    }
}

fn exit_with(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("cadet: {err:#}");
            ExitCode::FAILURE
        }
    }
}
