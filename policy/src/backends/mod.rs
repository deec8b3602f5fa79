//! Backends that need no model: `replay` (chunks from a JSON-lines file) and `demo` (a scripted policy that emits real key-actions and chunks).
//!
//! The model backends (`embedded`, `remote`) come with their own issues; all implement
//! [`crate::chunk::PolicyBackend`].

pub mod demo;
pub mod replay;

pub use demo::{BusKind, DemoBackend, DemoConfig, DemoError, DemoPhase};
pub use replay::{ReplayBackend, ReplayError, ReplayLine};
