//! `cadet`: parses flags into validated settings, runs the command, prints
//! or writes the results, and turns errors into exit codes (2: bad flags).

use cadet_core::bench::spurgen::SpurGenConfig;
use cadet_report::audit_tables::summary_document;
use cadet_server::commands::{StdoutError, audit as audit_cmd, bench, frames as frames_cmd, write_stdout};
use cadet_server::settings::AuditSettings;
use cadet_server::{cli, frames, server};

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match args.command {
        cli::Command::Bench(flags) => match flags.settings() {
            Ok(settings) => exit_with("cadet bench", bench::run(&settings)),
            Err(err) => {
                eprintln!("cadet bench: {err:#}");
                ExitCode::from(2)
            }
        },
        cli::Command::Audit(flags) => match flags.settings() {
            Ok(settings) => audit(&settings),
            Err(err) => {
                eprintln!("cadet audit: {err:#}");
                ExitCode::from(2)
            }
        },
        cli::Command::Frames(command) => frames(&command),
        cli::Command::Serve(flags) => match flags.settings() {
            Ok(settings) => exit_with("cadet serve", server::run(&settings)),
            Err(err) => {
                eprintln!("cadet serve: {err:#}");
                ExitCode::from(2)
            }
        },
    }
}

fn audit(settings: &AuditSettings) -> ExitCode {
    match audit_cmd::run(settings) {
        Ok(outcome) => {
            // Its --out files are written: a reader of stdout that left loses nothing.
            if let Err(StdoutError::Write(e)) = write_stdout(&summary_document(&outcome.summary, &settings.run.params()).markdown()) {
                eprintln!("cadet audit: {}", StdoutError::Write(e));
                return ExitCode::FAILURE;
            }
            if let Some(dir) = &settings.out
                && !settings.quiet
            {
                eprintln!(
                    "cadet audit: {} frames audited; wrote audit.jsonl, summary.json, summary.md and figures to {}",
                    outcome.summary.frames,
                    dir.display()
                );
            }
            let rejected = &outcome.summary.frames_not_audited;
            if rejected.is_empty() {
                ExitCode::SUCCESS
            } else {
                eprintln!("cadet audit: {} frame(s) could not be audited:\n{}", rejected.len(), audit_cmd::describe_rejected(rejected));
                ExitCode::FAILURE
            }
        }
        Err(err) => {
            eprintln!("cadet audit: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn frames(command: &cli::FramesCommand) -> ExitCode {
    match command {
        cli::FramesCommand::Inspect { paths } => {
            let files = match frames_cmd::frame_files(paths) {
                Ok(files) => files,
                Err(err) => {
                    eprintln!("cadet frames inspect: {err:#}");
                    return ExitCode::FAILURE;
                }
            };
            let mut failed = false;
            for file in &files {
                match frames_cmd::inspect(file) {
                    Ok(text) => match write_stdout(&text) {
                        Ok(()) => {}
                        // `| head`: the other frames are not wanted (a frame
                        // that failed before still fails the command).
                        Err(StdoutError::Closed) => return if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS },
                        Err(e) => {
                            eprintln!("cadet frames inspect: {e}");
                            return ExitCode::FAILURE;
                        }
                    },
                    Err(err) => {
                        eprintln!("cadet frames inspect: {err:#}");
                        failed = true;
                    }
                }
            }
            if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS }
        }
        cli::FramesCommand::Validate { paths } => match frames_cmd::validate(paths) {
            Ok((report, invalid)) => match write_stdout(&report) {
                Ok(()) | Err(StdoutError::Closed) => {
                    if invalid > 0 {
                        ExitCode::FAILURE
                    } else {
                        ExitCode::SUCCESS
                    }
                }
                Err(e) => {
                    eprintln!("cadet frames validate: {e}");
                    ExitCode::FAILURE
                }
            },
            Err(err) => {
                eprintln!("cadet frames validate: {err:#}");
                ExitCode::FAILURE
            }
        },
        cli::FramesCommand::Synth { out, scenes, seed, noise } => {
            if *scenes == 0 {
                eprintln!("cadet frames synth: --scenes must be at least 1, got 0");
                return ExitCode::from(2);
            }
            if let Err(e) = cli::check_out_dir(out) {
                eprintln!("cadet frames synth: {e}: the frames go into a folder");
                return ExitCode::from(2);
            }
            if *scenes > frames::synth::MAX_SYNTH_SCENES {
                eprintln!(
                    "cadet frames synth: --scenes {scenes} is beyond what one run should write (at most {} frame files); split it over seeds",
                    frames::synth::MAX_SYNTH_SCENES
                );
                return ExitCode::from(2);
            }
            let config = match SpurGenConfig::new(*scenes, *seed, *noise) {
                Ok(config) => config,
                Err(err) => {
                    // The scenes are checked above (the file limit is below
                    // SpurGen's), so the rule left is the noise's: --noise.
                    eprintln!("cadet frames synth: {} (sigma, m)", cli::flag_words(&err));
                    return ExitCode::from(2);
                }
            };
            exit_with(
                "cadet frames synth",
                frames::synth::synth(out, &config).map(|written| {
                    eprintln!("cadet frames synth: wrote {} frames to {}", written.len(), out.display());
                }),
            )
        }
    }
}

/// The command's exit code; an error is printed after the command's name.
fn exit_with(command: &str, result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("{command}: {err:#}");
            ExitCode::FAILURE
        }
    }
}
