//! `hvla commission --arm NAME [CONFIG] [--allow-motion] [--allow-flash-write] [--out PATH]`: the checks of one real
//! arm that settle the protocol's VERIFY items into `firmware_profile.toml` (the procedure: [`crate::commission`]).
//!
//! The arm's bus comes from the config (`buses.left` / `buses.right`); a `mem:` bus is the in-process hil_mock world
//! of the config's `[mock]` section, stepped on a simulated clock (deterministic, and as fast as the CPU allows).
//! Steps that write flash or move the arm run with their flag, or after a y/N prompt when stdin is a terminal;
//! otherwise they are skipped and the items they would settle are marked `verified = false` with the reason.
//! Exit 0: the profile was written (its path on stdout); exit 1: refused (the named reason on stderr) or it
//! could not start.

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use hvla_drivers::bus::BusUrl;
use hvla_safety::kinematics::ZeroVariant;

use crate::commission::link::{ArmLink, SimLink, WallLink};
use crate::commission::profile::FirmwareProfileFile;
use crate::commission::{Permissions, commission};
use crate::config::Config;

#[derive(Debug, Args)]
pub struct CommissionArgs {
    /// The follower to commission: `left` or `right`.
    #[arg(long, value_name = "NAME", value_parser = ["left", "right"])]
    pub arm: String,
    /// The daemon config (its buses; `mem:` = the in-process simulated arms). Default: the compiled-in config.
    #[arg(value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    /// Allow the motion steps without asking: enable, a 0.05 rad J6 step and one 0.05 rad move of every joint at
    /// 10 % speed from the measured pose, and back.
    #[arg(long)]
    pub allow_motion: bool,
    /// Allow the flash writes without asking (0x475 accel, 0x477 factory limits, 0x477 byte 2): the current values
    /// are recorded first and written back afterwards, verified.
    #[arg(long)]
    pub allow_flash_write: bool,
    /// Where to write the profile (this arm's table; another arm's table in the file is kept). Default:
    /// firmware_profile.toml beside CONFIG, or in the working directory.
    #[arg(long, value_name = "PATH")]
    pub out: Option<PathBuf>,
    /// The arm's leader bus, to measure its emission rate (default: the config's `buses.<arm>_leader`).
    #[arg(long, value_name = "URL")]
    pub leader_bus: Option<BusUrl>,
}

fn ask_on_tty(question: &str) -> bool {
    if !std::io::stdin().is_terminal() {
        eprintln!("hvla commission: skipped (stdin is not a terminal, so nobody can confirm): {question}");
        return false;
    }
    eprint!("{question} [y/N] ");
    let _ = std::io::stderr().flush();
    let mut line = String::new();
    if std::io::stdin().lock().read_line(&mut line).is_err() {
        return false;
    }
    matches!(line.trim(), "y" | "Y" | "yes" | "YES" | "Yes")
}

/// Runs `hvla commission`.
pub fn run(args: &CommissionArgs) -> ExitCode {
    match run_inner(args) {
        Ok(path) => {
            println!("{}", path.display());
            ExitCode::SUCCESS
        }
        Err(message) => {
            eprintln!("hvla commission: {message}");
            ExitCode::from(1)
        }
    }
}

fn run_inner(args: &CommissionArgs) -> Result<PathBuf, String> {
    let config = match &args.config {
        Some(path) => Config::load(path).map_err(|e| e.to_string())?,
        None => Config::default_in_process(),
    };
    let (url, leader) = if args.arm == "left" {
        (config.buses.left.clone(), config.buses.left_leader.clone())
    } else {
        (config.buses.right.clone(), config.buses.right_leader.clone())
    };
    let leader = args.leader_bus.clone().or(leader);
    let models = [
        config.arm_model(ZeroVariant::UrdfOriginal).map_err(|e| e.to_string())?,
        config.arm_model(ZeroVariant::Shifted2Deg).map_err(|e| e.to_string())?,
    ];
    let mut link: Box<dyn ArmLink> = match &url {
        BusUrl::Mem { .. } => {
            let world = config.mock.world_config()?;
            Box::new(SimLink::new(world, &url, leader.as_ref()).map_err(|e| e.to_string())?)
        }
        _ => Box::new(WallLink::open(&url, leader.as_ref()).map_err(|e| e.to_string())?),
    };
    let permissions = Permissions { motion: args.allow_motion, flash_write: args.allow_flash_write };
    let report = commission(link.as_mut(), &url.to_string(), leader.is_some(), &models, permissions, &mut ask_on_tty)
        .map_err(|r| r.to_string())?;
    for line in &report.lines {
        eprintln!("hvla commission: {line}");
    }
    let out = args.out.clone().unwrap_or_else(|| {
        args.config
            .as_ref()
            .and_then(|c| c.parent())
            .filter(|d| !d.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("firmware_profile.toml"), |d| d.join("firmware_profile.toml"))
    });
    FirmwareProfileFile::write_merged(&out, &args.arm, report.profile)?;
    Ok(out)
}
