//! The hvla daemon: the command line, and (in later modules) the 200 Hz control loop, chunk execution, modes, config and telemetry.

pub mod can_dump;
pub mod can_tool;
pub mod check_cmd;
pub mod cli;
pub mod config;
pub mod executor;
pub mod gate;
pub mod mock_cmd;
pub mod preparer;
pub mod trajectory;
