//! The `replay` backend: chunks from a file, one JSON object per line, played in order whatever the observation (to re-run a recorded rollout or a scripted sequence through the real executor and safety layer).
//!
//! # File format (JSON lines)
//! One chunk per line; blank lines are skipped. The keys are the remote reply's (SPEC section 4),
//! so a recorded rollout's chunks replay as they were received:
//!
//! ```text
//! {"action_space": "cam_delta", "action_hz": 30.0, "actions": [[14 numbers], … 16 rows], "key_action": [14 numbers]}
//! ```
//! - `action_space`: `"cam_delta"` (rows are deltas `Δa` with absolute grippers, applied to the
//!   *current* observation's state) or `"joint_abs"` (rows are `[q_left(6), g_left, q_right(6), g_right]`).
//! - `action_hz`: the rate the rows are meant for (must equal the contract's).
//! - `actions`: exactly 16 rows of 14 finite numbers.
//! - `key_action` (optional): 14 finite numbers, absolute camera-frame `u`.
//! - `obs_id` (optional): the id it answered when recorded; informational, the reply carries the
//!   current observation's id.
//! - `server_timing` (optional): any value, ignored.
//!
//! Any other key is an error naming its line. At the end of the file the backend answers
//! `backend_exhausted` (the arms hold), or starts again when looping.

use core::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::chunk::{ActionSpace, BackendError, PolicyBackend, RawChunk};
use crate::observation::Observation;
use crate::{ACTION_DIM, CHUNK_STEPS};

/// One line of a replay file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayLine {
    pub action_space: ActionSpace,
    pub action_hz: f64,
    pub actions: Vec<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key_action: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_id: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server_timing: Option<serde_json::Value>,
}

/// A replay file that cannot be used.
#[derive(Debug)]
pub enum ReplayError {
    Read {
        path: String,
        source: std::io::Error,
    },
    /// Line `line` (1-based) is not a valid chunk.
    Line {
        line: usize,
        message: String,
    },
    /// No chunk in the file.
    Empty,
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReplayError::Read { path, source } => write!(f, "cannot read replay file `{path}`: {source}"),
            ReplayError::Line { line, message } => write!(
                f,
                "replay file line {line}: {message} (one JSON chunk per line; format in hvla_policy::backends::replay)"
            ),
            ReplayError::Empty => write!(f, "the replay file holds no chunk"),
        }
    }
}

impl std::error::Error for ReplayError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ReplayError::Read { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn check_line(l: &ReplayLine) -> Result<(), String> {
    if !(l.action_hz.is_finite() && l.action_hz > 0.0) {
        return Err(format!("action_hz = {} must be a positive rate", l.action_hz));
    }
    if l.actions.len() != CHUNK_STEPS {
        return Err(format!("{} action rows, expected {CHUNK_STEPS}", l.actions.len()));
    }
    for (i, row) in l.actions.iter().enumerate() {
        if row.len() != ACTION_DIM {
            return Err(format!("action row {i} has {} values, expected {ACTION_DIM}", row.len()));
        }
        if let Some(c) = row.iter().position(|v| !v.is_finite()) {
            return Err(format!("action row {i} column {c} is not finite"));
        }
    }
    if let Some(k) = &l.key_action {
        if k.len() != ACTION_DIM {
            return Err(format!("key_action has {} values, expected {ACTION_DIM}", k.len()));
        }
        if let Some(c) = k.iter().position(|v| !v.is_finite()) {
            return Err(format!("key_action[{c}] is not finite"));
        }
    }
    Ok(())
}

/// Plays chunks from a file in order.
#[derive(Clone, Debug)]
pub struct ReplayBackend {
    lines: Vec<ReplayLine>,
    next: usize,
    looping: bool,
}

impl ReplayBackend {
    /// From the text of a replay file.
    pub fn from_jsonl_str(text: &str, looping: bool) -> Result<Self, ReplayError> {
        let mut lines = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let parsed: ReplayLine =
                serde_json::from_str(line).map_err(|e| ReplayError::Line { line: i + 1, message: e.to_string() })?;
            check_line(&parsed).map_err(|message| ReplayError::Line { line: i + 1, message })?;
            lines.push(parsed);
        }
        if lines.is_empty() {
            return Err(ReplayError::Empty);
        }
        Ok(ReplayBackend { lines, next: 0, looping })
    }

    /// From a replay file.
    pub fn from_path(path: &Path, looping: bool) -> Result<Self, ReplayError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ReplayError::Read { path: path.display().to_string(), source })?;
        Self::from_jsonl_str(&text, looping)
    }

    /// Chunks in the file.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }
}

impl PolicyBackend for ReplayBackend {
    fn name(&self) -> &str {
        "replay"
    }

    fn infer(&mut self, observation: &Observation) -> Result<RawChunk, BackendError> {
        if self.next >= self.lines.len() {
            if !self.looping {
                return Err(BackendError::Exhausted { backend: "replay".into(), chunks: self.lines.len() });
            }
            self.next = 0;
        }
        let line = &self.lines[self.next];
        self.next += 1;
        Ok(RawChunk {
            obs_id: observation.obs_id,
            action_space: line.action_space,
            action_hz: line.action_hz,
            actions: line.actions.clone(),
            key_action: line.key_action.clone(),
        })
    }
}
