//! Backends: `replay` (chunks from a JSON-lines file), `demo` (a scripted policy that emits real key-actions and chunks) and `remote` (an openpi websocket policy server).
//!
//! The `embedded` backend (the H-VLA heads in process) comes with its own issue; all implement
//! [`crate::chunk::PolicyBackend`].

pub mod demo;
pub mod remote;
pub mod replay;

pub use demo::{BusKind, DemoBackend, DemoConfig, DemoError, DemoPhase};
pub use remote::{RemoteBackend, RemoteConfig, RemoteError};
pub use replay::{ReplayBackend, ReplayError, ReplayLine};
