//! The daemon's configuration: one TOML file plus an included `calibration.toml`, validated with every error naming its key.

use std::fmt;

/// One refused config value: the dotted key, the value as written, and what is allowed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigKeyError {
    /// Dotted key, e.g. `executor.blend_s`.
    pub key: String,
    /// The value found, as text.
    pub value: String,
    /// What would be accepted.
    pub allowed: String,
}

impl ConfigKeyError {
    /// An error for `key`, whose `value` is not `allowed`.
    pub fn new(key: impl Into<String>, value: impl fmt::Display, allowed: impl Into<String>) -> Self {
        ConfigKeyError { key: key.into(), value: value.to_string(), allowed: allowed.into() }
    }
}

impl fmt::Display for ConfigKeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {} is not allowed: expected {}", self.key, self.value, self.allowed)
    }
}

impl std::error::Error for ConfigKeyError {}
