//! `hvla scenario FILE --report OUT.json` and `hvla scenario --library DIR [--safety-md SAFETY.md]`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;

use crate::scenario::{self, ScenarioFile};

#[derive(Debug, Args)]
pub struct ScenarioArgs {
    /// The scenario (TOML, SPEC section 9); omit with --library.
    pub file: Option<PathBuf>,
    /// Where to write the report (JSON); without it the report goes to stdout.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Check the run against the file's [expect]; exit 1 and name each unmet expectation.
    #[arg(long)]
    pub check: bool,
    /// Run every *.toml of DIR, check each against its [expect], print one line each; exit 1 if any fails.
    #[arg(long, value_name = "DIR", conflicts_with = "file")]
    pub library: Option<PathBuf>,
    /// With --library: write the SAFETY.md table there.
    #[arg(long, value_name = "PATH", requires = "library")]
    pub safety_md: Option<PathBuf>,
}

fn fail(message: impl std::fmt::Display) -> ExitCode {
    eprintln!("hvla scenario: {message}");
    ExitCode::from(1)
}

/// Runs `hvla scenario`.
pub fn run(args: &ScenarioArgs) -> ExitCode {
    crate::logging::init("scenario");
    if let Some(dir) = &args.library {
        return library(dir, args.safety_md.as_deref());
    }
    let Some(path) = &args.file else {
        return fail("give a scenario FILE (or --library DIR)");
    };
    let file = match ScenarioFile::load(path) {
        Ok(f) => f,
        Err(e) => return fail(e),
    };
    let base = path.parent().unwrap_or(Path::new("."));
    let report = match scenario::run(&file, base) {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    let json = match serde_json::to_string_pretty(&report) {
        Ok(j) => j,
        Err(e) => return fail(format!("cannot write the report: {e}")),
    };
    match &args.report {
        Some(out) => {
            if let Err(e) = std::fs::write(out, format!("{json}\n")) {
                return fail(format!("cannot write {}: {e}", out.display()));
            }
            eprintln!(
                "hvla scenario: {} → {} ({} ticks, {} events, final state {})",
                path.display(),
                out.display(),
                report.ticks,
                report.events.len(),
                report.final_state
            );
        }
        None => println!("{json}"),
    }
    if args.check {
        let Some(expect) = &file.expect else {
            return fail(format!("{} has no [expect] to check", path.display()));
        };
        let config = match file.config(base) {
            Ok(c) => c,
            Err(e) => return fail(e),
        };
        let failures = scenario::expect::check(expect, &report, &scenario::expect::Thresholds::of(&config));
        if !failures.is_empty() {
            for f in &failures {
                eprintln!("hvla scenario: expectation not met: {f}");
            }
            return ExitCode::from(1);
        }
        eprintln!("hvla scenario: every expectation met");
    }
    ExitCode::SUCCESS
}

fn library(dir: &Path, safety_md: Option<&Path>) -> ExitCode {
    let results = match scenario::run_library(dir) {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    let mut failed = 0;
    for r in &results {
        if r.failures.is_empty() {
            eprintln!("ok    {} ({})", r.name, r.report.final_state);
        } else {
            failed += 1;
            eprintln!("FAIL  {}: {}", r.name, r.failures.join("; "));
        }
    }
    if let Some(out) = safety_md {
        let command = format!("hvla scenario --library {} --safety-md {}", dir.display(), out.display());
        if let Err(e) = std::fs::write(out, scenario::safety_md(&results, &command)) {
            return fail(format!("cannot write {}: {e}", out.display()));
        }
    }
    eprintln!("hvla scenario: {} scenarios, {failed} failed", results.len());
    if failed > 0 { ExitCode::from(1) } else { ExitCode::SUCCESS }
}
