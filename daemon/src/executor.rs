//! The chunk executor: turns prepared joint chunks into the joint reference r(t) the control thread follows (SPEC section 5 "Executor", "Chunk clock").

use serde::{Deserialize, Serialize};

use crate::config::ConfigKeyError;

/// How chunks are requested and combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExecutionMode {
    /// Request the next chunk only when the active one has ended (step 16 tangent 0).
    Sync,
    /// Request the next chunk while the active one still runs (trigger rule with latency, margin and blend).
    Async,
    /// CogACT's adaptive ensemble over overlapping chunks (query every step; the heads issue owns its maths).
    Ensemble,
}

/// `[executor]`: every number of SPEC section 5's executor and chunk clock, SPEC defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutorConfig {
    /// sync, async or ensemble.
    pub mode: ExecutionMode,
    /// The blend from the old reference into the new one, w(s) = 3s² − 2s³ over this [blend_s], s.
    pub blend_s: f64,
    /// Extra time the trigger rule keeps in hand besides p95 latency and the blend [trigger_margin_s], s.
    pub trigger_margin_s: f64,
    /// Ruckig's target is the reference this far ahead on the chunk clock [lookahead_s], s.
    pub lookahead_s: f64,
    /// "The arm was still": commanded joints moved less than this (∞-norm) over [t_obs, now], rad.
    pub still_threshold_rad: f64,
    /// A chunk is stale once now ≥ t_obs + this many steps / action_hz (SPEC: 15).
    pub stale_after_steps: u32,
    /// Consecutive projected ticks before the chunk clock pauses [pause_after_ticks].
    pub pause_after_ticks: u32,
    /// σ ramps to 0 (and back to 1) over this [pause_ramp_s], s.
    pub pause_ramp_s: f64,
    /// Consecutive unprojected ticks before the chunk clock resumes [resume_after_ticks].
    pub resume_after_ticks: u32,
    /// After this long at σ = 0 the chunk is dropped and the arm holds [max_pause_s], s.
    pub max_pause_s: f64,
    /// The global speed override: the chunk clock's rate [speed_scale], 0.1–1.0.
    pub speed_scale: f64,
    /// Latency window for the trigger rule's p95 (last N queries, cold start excluded).
    pub latency_window: usize,
    /// Queries excluded from the latency window at start (cold start).
    pub cold_start_queries: usize,
    /// Adaptive ensemble α (ensemble mode only).
    pub ensemble_alpha: f64,
    /// Adaptive ensemble K, chunks combined (ensemble mode only).
    pub ensemble_k: usize,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            mode: ExecutionMode::Async,
            blend_s: 0.1,
            trigger_margin_s: 0.05,
            lookahead_s: 0.02,
            still_threshold_rad: 2e-3,
            stale_after_steps: 15,
            pause_after_ticks: 2,
            pause_ramp_s: 0.1,
            resume_after_ticks: 10,
            max_pause_s: 0.5,
            speed_scale: 1.0,
            latency_window: 50,
            cold_start_queries: 1,
            ensemble_alpha: 0.1,
            ensemble_k: 2,
        }
    }
}

impl ExecutorConfig {
    /// Checks every value; the error names the key (under `executor.`), the value and what is allowed.
    pub fn validate(&self) -> Result<(), ConfigKeyError> {
        let positive = [
            ("executor.blend_s", self.blend_s),
            ("executor.pause_ramp_s", self.pause_ramp_s),
            ("executor.max_pause_s", self.max_pause_s),
            ("executor.lookahead_s", self.lookahead_s),
            ("executor.still_threshold_rad", self.still_threshold_rad),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigKeyError::new(key, value, "a finite number > 0"));
            }
        }
        if !(self.trigger_margin_s.is_finite() && self.trigger_margin_s >= 0.0) {
            return Err(ConfigKeyError::new("executor.trigger_margin_s", self.trigger_margin_s, "a finite number ≥ 0"));
        }
        if !(0.1..=1.0).contains(&self.speed_scale) {
            return Err(ConfigKeyError::new("executor.speed_scale", self.speed_scale, "0.1 to 1.0"));
        }
        if !(1..=16).contains(&self.stale_after_steps) {
            return Err(ConfigKeyError::new("executor.stale_after_steps", self.stale_after_steps, "1 to 16"));
        }
        if self.pause_after_ticks == 0 || self.resume_after_ticks == 0 {
            return Err(ConfigKeyError::new(
                "executor.pause_after_ticks / resume_after_ticks",
                format!("{} / {}", self.pause_after_ticks, self.resume_after_ticks),
                "at least 1 tick each",
            ));
        }
        if self.latency_window == 0 {
            return Err(ConfigKeyError::new("executor.latency_window", self.latency_window, "at least 1"));
        }
        if !(self.ensemble_alpha.is_finite() && self.ensemble_alpha >= 0.0) {
            return Err(ConfigKeyError::new("executor.ensemble_alpha", self.ensemble_alpha, "a finite number ≥ 0"));
        }
        if self.ensemble_k == 0 {
            return Err(ConfigKeyError::new("executor.ensemble_k", self.ensemble_k, "at least 1"));
        }
        Ok(())
    }
}
