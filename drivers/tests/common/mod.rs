//! Shared test fixtures for the drivers integration tests.

pub mod scripted_arm;
