//! The hvla daemon: the command line, the 200 Hz control loop, chunk execution, the config and the modes.

pub mod calibrate_cmd;
pub mod can_dump;
pub mod can_tool;
pub mod check_cmd;
pub mod cli;
pub mod config;
pub mod control;
pub mod ctl_cmd;
pub mod dataset;
pub mod dataset_cmd;
pub mod executor;
pub mod gate;
pub mod logging;
pub mod mock_cmd;
pub mod operator;
pub mod panic_guard;
pub mod preparer;
pub mod recorder;
pub mod run_cmd;
pub mod scenario;
pub mod scenario_cmd;
pub mod telemetry;
pub mod teleop;
pub mod teleop_cmd;
pub mod trajectory;
