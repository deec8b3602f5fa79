//! The `hvla` binary: parses the command line and hands over to the daemon library.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    hvla_daemon::cli::run(hvla_daemon::cli::Cli::parse())
}
