//! The supervisor's settings (`[supervisor]`, `[supervisor.startup]`, `[shutdown]`): every threshold of SPEC §5
//! by its name, units in the names, SPEC's defaults, and the commissioning profile's offsets.
//!
//! Durations are seconds here, as the config file writes them; [`SupervisorConfig::validate`] checks them once
//! and the supervisor converts them to nanoseconds at construction.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::kinematics::JOINT_COUNT;

/// The largest `tx_drop_limit_per_s`: the drop window is a fixed ring of this many + 1 timestamps per arm.
pub const MAX_TX_DROP_LIMIT_PER_S: u32 = 255;

/// Watchdog thresholds and the state machine's timings (SPEC §5 "Watchdogs", "Protective stop", "Executor").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// Assembled joint feedback older than this → protective stop (transient) [feedback_stale_s].
    pub feedback_stale_s: f64,
    /// Older than this → Faulted [feedback_lost_s].
    pub feedback_lost_s: f64,
    /// On feedback loss also send the firmware e-stop, if that arm's TX is healthy [estop_on_feedback_loss].
    pub estop_on_feedback_loss: bool,
    /// Tracking: |q_cmd − q_meas| > this + track_lag_s·|q̇_cmd| → fault [track_err_base_rad].
    pub track_err_base_rad: f64,
    /// [track_lag_s].
    pub track_lag_s: f64,
    /// Frozen feedback: all six joints bit-identical for longer than this while moving → fault.
    pub frozen_feedback_s: f64,
    /// "Moving" for the frozen-feedback check: |q̇_cmd|∞ above this.
    pub frozen_min_cmd_speed_rad_s: f64,
    /// Silent drift (with a commissioning profile): |joint angle − motor position − offset| above this →
    /// protective stop.
    pub silent_drift_rad: f64,
    /// Per joint, a current magnitude above this for longer than `drift_suspect_s` while the command is still
    /// → `silent_drift_suspected` [holding_current_a]. SPEC names no value: the default is a placeholder
    /// above hil_mock's 0.3 A holding current; VERIFY on the real arm with `hvla commission` (J2 holds gravity).
    pub holding_current_a: [f64; JOINT_COUNT],
    /// How long the current must stay high.
    pub drift_suspect_s: f64,
    /// "Still" for the drift suspicion and for "the stop has finished": |q̇_cmd|∞ below this (SPEC §9's 1e-3).
    pub still_cmd_speed_rad_s: f64,
    /// This many deadline misses in a row → protective stop (transient) [deadline_miss_limit].
    pub deadline_miss_limit: u32,
    /// More TX drops than this within one second → fault [tx_drop_limit].
    pub tx_drop_limit_per_s: u32,
    /// Starvation in Running this long → Holding [starvation_to_holding_s].
    pub starvation_to_holding_s: f64,
    /// A transient protective stop resumes when its causes have been clear this long [resume_after_s].
    pub resume_after_s: f64,
    /// Start-up gating.
    pub startup: StartupConfig,
    /// Shutdown.
    pub shutdown: ShutdownConfig,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            feedback_stale_s: 0.025,
            feedback_lost_s: 0.1,
            estop_on_feedback_loss: false,
            track_err_base_rad: 0.05,
            track_lag_s: 0.05,
            frozen_feedback_s: 0.1,
            frozen_min_cmd_speed_rad_s: 0.05,
            silent_drift_rad: 0.03,
            holding_current_a: [2.0; JOINT_COUNT],
            drift_suspect_s: 0.5,
            still_cmd_speed_rad_s: 1e-3,
            deadline_miss_limit: 3,
            tx_drop_limit_per_s: 10,
            starvation_to_holding_s: 2.0,
            resume_after_s: 0.5,
            startup: StartupConfig::default(),
            shutdown: ShutdownConfig::default(),
        }
    }
}

/// Start-up gating (SPEC §1, §5 "Entering Holding").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartupConfig {
    /// Joint angles, end pose and (with a profile) motor positions must be younger than this.
    pub fresh_feedback_s: f64,
    /// With a profile: |joint angle − motor position − offset| within this per joint.
    pub feedback_agree_rad: f64,
    /// Firmware and asset limits may differ by this much per bound (1°).
    pub limits_tolerance_rad: f64,
    /// FK of the measured joints vs the arm's end pose: position (3 mm).
    pub zero_variant_position_m: f64,
    /// ... and rotation angle (0.5°).
    pub zero_variant_rotation_rad: f64,
}

impl Default for StartupConfig {
    fn default() -> Self {
        Self {
            fresh_feedback_s: 0.020,
            feedback_agree_rad: 0.01,
            limits_tolerance_rad: 1f64.to_radians(),
            zero_variant_position_m: 0.003,
            zero_variant_rotation_rad: 0.5f64.to_radians(),
        }
    }
}

/// Shutdown (SPEC §5 "Shutdown", `[shutdown]`). The park motion itself (speed, margin band) is the daemon's
/// park planner's; the supervisor decides when parking is done.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShutdownConfig {
    /// Park before disabling [shutdown.park_enabled]; without it a shutdown keeps the arms holding, exit 3.
    pub park_enabled: bool,
    /// The park pose, firmware coordinates [shutdown.park_pose_rad] (the rest pose).
    pub park_pose_rad: [f64; JOINT_COUNT],
    /// Disable when every joint is within this of the park pose.
    pub park_tolerance_rad: f64,
    /// Park speed cap, for the park planner [park_speed_rad_s].
    pub park_speed_rad_s: f64,
    /// The J2/J3 rest-side limit band approached at ≤ 0.05 rad/s, for the park planner [park_margin_rad].
    pub park_margin_rad: f64,
}

impl Default for ShutdownConfig {
    fn default() -> Self {
        Self {
            park_enabled: true,
            park_pose_rad: [0.0; JOINT_COUNT],
            park_tolerance_rad: 0.02,
            park_speed_rad_s: 0.3,
            park_margin_rad: 0.005,
        }
    }
}

/// What `hvla commission` measured into `firmware_profile.toml` that the supervisor uses: per joint, the offset
/// between the joint angle (0x2A5–0x2A7) and the motor position (0x251–0x256). Without one, the checks that use
/// it are off ([`super::PreflightNote::NoCommissioningProfile`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommissioningProfile {
    /// Joint angle − motor position at commissioning, per joint, rad.
    pub joint_minus_motor_rad: [f64; JOINT_COUNT],
}

/// A setting out of range. The message names the key, the value, what is allowed and SPEC's default.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    /// The key, as in the config file.
    pub key: &'static str,
    /// The value given.
    pub value: f64,
    /// What it must be.
    pub expected: &'static str,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {} is invalid: it must be {}", self.key, self.value, self.expected)
    }
}

impl std::error::Error for ConfigError {}

fn positive(key: &'static str, value: f64, expected: &'static str) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 { Ok(()) } else { Err(ConfigError { key, value, expected }) }
}

fn non_negative(key: &'static str, value: f64, expected: &'static str) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 { Ok(()) } else { Err(ConfigError { key, value, expected }) }
}

impl SupervisorConfig {
    /// Checks every value; the daemon calls this when it loads the config (and [`super::Supervisor::new`] does).
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("supervisor.feedback_stale_s", self.feedback_stale_s, "a positive number of seconds (default 0.025)")?;
        positive("supervisor.feedback_lost_s", self.feedback_lost_s, "a positive number of seconds (default 0.1)")?;
        if self.feedback_lost_s <= self.feedback_stale_s {
            return Err(ConfigError {
                key: "supervisor.feedback_lost_s",
                value: self.feedback_lost_s,
                expected: "larger than supervisor.feedback_stale_s (defaults 0.1 and 0.025)",
            });
        }
        positive("supervisor.track_err_base_rad", self.track_err_base_rad, "a positive angle in rad (default 0.05)")?;
        non_negative("supervisor.track_lag_s", self.track_lag_s, "a non-negative number of seconds (default 0.05)")?;
        positive("supervisor.frozen_feedback_s", self.frozen_feedback_s, "a positive number of seconds (default 0.1)")?;
        positive(
            "supervisor.frozen_min_cmd_speed_rad_s",
            self.frozen_min_cmd_speed_rad_s,
            "a positive speed in rad/s (default 0.05)",
        )?;
        positive("supervisor.silent_drift_rad", self.silent_drift_rad, "a positive angle in rad (default 0.03)")?;
        for &a in &self.holding_current_a {
            positive("supervisor.holding_current_a", a, "six positive currents in A, one per joint")?;
        }
        positive("supervisor.drift_suspect_s", self.drift_suspect_s, "a positive number of seconds (default 0.5)")?;
        positive(
            "supervisor.still_cmd_speed_rad_s",
            self.still_cmd_speed_rad_s,
            "a positive speed in rad/s (default 0.001)",
        )?;
        if self.deadline_miss_limit == 0 {
            return Err(ConfigError {
                key: "supervisor.deadline_miss_limit",
                value: 0.0,
                expected: "at least 1 (default 3)",
            });
        }
        if self.tx_drop_limit_per_s > MAX_TX_DROP_LIMIT_PER_S {
            return Err(ConfigError {
                key: "supervisor.tx_drop_limit_per_s",
                value: f64::from(self.tx_drop_limit_per_s),
                expected: "at most 255 drops per second (default 10)",
            });
        }
        positive(
            "supervisor.starvation_to_holding_s",
            self.starvation_to_holding_s,
            "a positive number of seconds (default 2)",
        )?;
        non_negative(
            "supervisor.resume_after_s",
            self.resume_after_s,
            "a non-negative number of seconds (default 0.5)",
        )?;
        let s = &self.startup;
        positive(
            "supervisor.startup.fresh_feedback_s",
            s.fresh_feedback_s,
            "a positive number of seconds (default 0.02)",
        )?;
        positive(
            "supervisor.startup.feedback_agree_rad",
            s.feedback_agree_rad,
            "a positive angle in rad (default 0.01)",
        )?;
        positive(
            "supervisor.startup.limits_tolerance_rad",
            s.limits_tolerance_rad,
            "a positive angle in rad (default 1° = 0.01745)",
        )?;
        positive(
            "supervisor.startup.zero_variant_position_m",
            s.zero_variant_position_m,
            "a positive distance in m (default 0.003); the J2/J3 variants differ by about 0.01",
        )?;
        positive(
            "supervisor.startup.zero_variant_rotation_rad",
            s.zero_variant_rotation_rad,
            "a positive angle in rad (default 0.5° = 0.00873)",
        )?;
        let p = &self.shutdown;
        for &q in &p.park_pose_rad {
            if !q.is_finite() {
                return Err(ConfigError {
                    key: "shutdown.park_pose_rad",
                    value: q,
                    expected: "six finite joint angles in rad, firmware coordinates (default the rest pose, zeros)",
                });
            }
        }
        positive("shutdown.park_tolerance_rad", p.park_tolerance_rad, "a positive angle in rad (default 0.02)")?;
        positive("shutdown.park_speed_rad_s", p.park_speed_rad_s, "a positive speed in rad/s (default 0.3)")?;
        non_negative("shutdown.park_margin_rad", p.park_margin_rad, "a non-negative angle in rad (default 0.005)")?;
        Ok(())
    }
}

impl CommissioningProfile {
    /// Checks the offsets are finite.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for &o in &self.joint_minus_motor_rad {
            if !o.is_finite() {
                return Err(ConfigError {
                    key: "firmware_profile.joint_minus_motor_rad",
                    value: o,
                    expected: "six finite offsets in rad; re-run `hvla commission`",
                });
            }
        }
        Ok(())
    }
}

/// Seconds → nanoseconds, for validated (finite, non-negative) durations.
pub(crate) fn s_to_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}
