//! `hvla check [CONFIG]`: validate a config (the compiled-in default without CONFIG) and print what it resolves to.
//!
//! On success the resolved config goes to stdout as TOML (every default filled in, the calibration inline,
//! the derived values — tick period, v_hw, per-class d_infl, the latency budget — as a commented `[derived]`
//! table) and the exit status is 0. On failure nothing goes to stdout: each problem is one line on stderr
//! (`key = value is not allowed: expected …`, or the unreadable path, or toml's message with the line), exit 1.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

use crate::config::{Config, ConfigError};

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The main config file (its `include` is read too). Without it: the compiled-in default, the in-process
    /// simulated arms with the demo policy.
    #[arg(value_name = "CONFIG")]
    pub config: Option<PathBuf>,
}

/// Runs `hvla check`.
pub fn run(args: &CheckArgs) -> ExitCode {
    let (config, origin) = match &args.config {
        Some(path) => (Config::load(path), path.display().to_string()),
        None => (Ok(Config::default_in_process()), "the compiled-in default (assets/config/hvla.toml)".to_owned()),
    };
    let config = match config {
        Ok(c) => c,
        Err(ConfigError::Invalid(problems)) => {
            for p in &problems {
                eprintln!("hvla check: {p}");
            }
            eprintln!("hvla check: {origin}: {} problem(s); nothing was printed on stdout", problems.len());
            return ExitCode::from(1);
        }
        Err(e) => {
            eprintln!("hvla check: {e}");
            return ExitCode::from(1);
        }
    };
    let text = match config.to_resolved_toml(&origin) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("hvla check: {origin}: {e}");
            return ExitCode::from(1);
        }
    };
    let mut stdout = std::io::stdout().lock();
    if stdout.write_all(text.as_bytes()).and_then(|()| stdout.flush()).is_err() {
        eprintln!("hvla check: cannot write to stdout");
        return ExitCode::from(1);
    }
    ExitCode::SUCCESS
}
