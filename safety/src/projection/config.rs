//! `[projection]`: the named defaults of the projection QP (SPEC §5), their validation, and the derived bounds.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::collision::PairClass;

/// The clarabel settings of the projection, tuned for its fixed size (14 variables, 126 rows).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectionSolverConfig {
    /// Interior-point iteration cap. A solve that reaches it is a failure (protective stop), never a result.
    pub max_iter: u32,
    /// Absolute duality-gap tolerance, in the objective's units ((rad/s)²).
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance.
    pub tol_gap_rel: f64,
    /// Primal/dual feasibility tolerance (relative to the data's norms; rows are normalized, so ~rad/s or m/s).
    pub tol_feas: f64,
    /// Tolerance on κ/τ (clarabel's homogeneous-embedding ratio).
    pub tol_ktratio: f64,
    /// Whether clarabel equilibrates the data. Off by default: equilibration is computed once from the data at
    /// construction and then reused for every in-place update, but the collision rows change completely from
    /// tick to tick; the projection normalizes every changing row itself instead.
    pub equilibrate_enable: bool,
    /// Iterative refinement of each KKT solve, up to this many steps (0 turns it off).
    pub iterative_refinement_max_iter: u32,
    /// Refinement stops below this relative residual.
    pub iterative_refinement_reltol: f64,
    /// Refinement stops below this absolute residual.
    pub iterative_refinement_abstol: f64,
    /// Static regularization added to the KKT diagonal.
    pub static_regularization_constant: f64,
    /// A row is reported as active ("this row bound") when its dual exceeds this, rad/s (the objective is
    /// ½‖q̇ − q̇_ref‖², so a dual is how hard the row pushes q̇ away from q̇_ref).
    pub active_row_dual_threshold: f64,
}

impl Default for ProjectionSolverConfig {
    fn default() -> Self {
        Self {
            max_iter: 50,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            tol_feas: 1e-8,
            tol_ktratio: 1e-6,
            equilibrate_enable: false,
            iterative_refinement_max_iter: 2,
            iterative_refinement_reltol: 1e-10,
            iterative_refinement_abstol: 1e-10,
            static_regularization_constant: 1e-8,
            active_row_dual_threshold: 1e-6,
        }
    }
}

/// `[projection]`: every number the projection QP uses, with the SPEC §5 defaults.
///
/// The Ruckig limits are repeated here because the QP's rows are built from them (the daemon fills them from the
/// same `[ruckig]` values it gives Ruckig). The TCP speed cap is not: it is `collision.tcp_speed_cap_m_s`, the one
/// value the collision pair classes' v_pair also derive from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectionConfig {
    /// m: the joint-limit rows brake to q_max − m (and q_min + m); inside this band only outward motion is
    /// limited, rad.
    pub joint_margin_rad: f64,
    /// How fast a joint found past a hard limit may move back inside, rad/s.
    pub limit_recovery_speed_rad_s: f64,
    /// Ruckig's velocity limit; the velocity rows sit at `velocity_row_factor` × this, rad/s.
    pub ruckig_velocity_rad_s: f64,
    /// Ruckig's acceleration limit a_max (joint-limit braking and the acceleration rows), rad/s².
    pub ruckig_accel_rad_s2: f64,
    /// Ruckig's jerk limit j_max (the jerk rows), rad/s³.
    pub ruckig_jerk_rad_s3: f64,
    /// The motors' velocity maximum: the velocity rows never exceed it, rad/s.
    pub hardware_velocity_max_rad_s: f64,
    /// v_hw = min(this × Ruckig's velocity, the hardware maximum).
    pub velocity_row_factor: f64,
    /// The soft rows allow this × a_max (acceleration) and × j_max (jerk) before their slack is used.
    pub soft_row_factor: f64,
    /// The jerk used by the jerk rows during a protective stop; `None` means 2 × `ruckig_jerk_rad_s3` (SPEC §5
    /// stop_jerk_rad_s3 = 2·j_max), rad/s³.
    pub stop_jerk_rad_s3: Option<f64>,
    /// The linear penalty on each of the two slacks (s_acc, s_jerk) in ‖q̇ − q̇_ref‖² + w·(s_acc + s_jerk).
    pub slack_weight: f64,
    /// Dense collision rows in the QP; the closest-to-binding candidates fill them.
    pub max_collision_rows: usize,
    /// A tick is not projected when q̇_ref satisfies every hard row within this, in the row's units (rad/s or
    /// m/s).
    pub bypass_tolerance: f64,
    /// The solution is checked against every hard row (every candidate included) within this, rad/s or m/s;
    /// above it a left-out pair is swapped in, or the tick fails.
    pub verify_tolerance: f64,
    /// A slack above this counts the tick as relaxed (`accel_relaxed_ticks`, `jerk_relaxed_ticks`), rad/s.
    pub relaxed_slack_threshold_rad_s: f64,
    /// clarabel's settings.
    pub solver: ProjectionSolverConfig,
}

impl Default for ProjectionConfig {
    fn default() -> Self {
        Self {
            joint_margin_rad: 0.05,
            limit_recovery_speed_rad_s: 0.05,
            ruckig_velocity_rad_s: 1.5,
            ruckig_accel_rad_s2: 4.0,
            ruckig_jerk_rad_s3: 50.0,
            hardware_velocity_max_rad_s: 3.0,
            velocity_row_factor: 1.2,
            soft_row_factor: 1.2,
            stop_jerk_rad_s3: None,
            slack_weight: 1e4,
            max_collision_rows: 16,
            bypass_tolerance: 1e-9,
            verify_tolerance: 1e-6,
            relaxed_slack_threshold_rad_s: 1e-7,
            solver: ProjectionSolverConfig::default(),
        }
    }
}

/// A projection config that cannot be used, with the key to fix.
#[derive(Clone, Debug, PartialEq)]
pub enum ProjectionConfigError {
    /// A number is not finite or out of its range.
    BadValue {
        /// The config key under `[projection]`.
        key: &'static str,
        /// The value found.
        value: f64,
        /// What it must be.
        requirement: &'static str,
    },
    /// `collision.tcp_speed_cap_m_s` is not a positive speed.
    BadTcpCap {
        /// The value found, m/s.
        value: f64,
    },
    /// The collision scene was built from other class parameters than the `[collision]` given.
    SceneMismatch {
        /// The first class that differs.
        class: PairClass,
    },
    /// clarabel refused the settings or the problem at construction.
    SolverSetup {
        /// clarabel's reason.
        reason: String,
    },
}

impl fmt::Display for ProjectionConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadValue { key, value, requirement } => {
                write!(f, "projection.{key} = {value}: it must be {requirement}")
            }
            Self::BadTcpCap { value } => {
                write!(f, "collision.tcp_speed_cap_m_s = {value}: the TCP cap rows need a positive speed (SPEC: 0.5)")
            }
            Self::SceneMismatch { class } => write!(
                f,
                "the collision scene's {} parameters differ from the [collision] config given to the projection; \
                 build the scene and the projector from one config",
                class.config_name()
            ),
            Self::SolverSetup { reason } => write!(
                f,
                "clarabel refused the projection problem ({reason}); check projection.solver (max_iter ≥ 1, \
                 positive tolerances)"
            ),
        }
    }
}

impl std::error::Error for ProjectionConfigError {}

fn check(key: &'static str, value: f64, ok: bool, requirement: &'static str) -> Result<(), ProjectionConfigError> {
    if ok && value.is_finite() { Ok(()) } else { Err(ProjectionConfigError::BadValue { key, value, requirement }) }
}

impl ProjectionConfig {
    /// Checks every value; the projector calls this at construction.
    pub fn validate(&self) -> Result<(), ProjectionConfigError> {
        let c = self;
        check("joint_margin_rad", c.joint_margin_rad, c.joint_margin_rad >= 0.0, "an angle ≥ 0")?;
        let r = c.limit_recovery_speed_rad_s;
        check("limit_recovery_speed_rad_s", r, r > 0.0, "a positive speed")?;
        check("ruckig_velocity_rad_s", c.ruckig_velocity_rad_s, c.ruckig_velocity_rad_s > 0.0, "a positive speed")?;
        check("ruckig_accel_rad_s2", c.ruckig_accel_rad_s2, c.ruckig_accel_rad_s2 > 0.0, "a positive acceleration")?;
        check("ruckig_jerk_rad_s3", c.ruckig_jerk_rad_s3, c.ruckig_jerk_rad_s3 > 0.0, "a positive jerk")?;
        let h = c.hardware_velocity_max_rad_s;
        check("hardware_velocity_max_rad_s", h, h > 0.0, "a positive speed")?;
        check("velocity_row_factor", c.velocity_row_factor, c.velocity_row_factor >= 1.0, "a factor ≥ 1")?;
        check("soft_row_factor", c.soft_row_factor, c.soft_row_factor >= 1.0, "a factor ≥ 1")?;
        if let Some(s) = c.stop_jerk_rad_s3 {
            check("stop_jerk_rad_s3", s, s > 0.0, "a positive jerk (or leave it out for 2 × ruckig_jerk_rad_s3)")?;
        }
        check("slack_weight", c.slack_weight, c.slack_weight > 0.0, "a positive weight")?;
        let rows = c.max_collision_rows as f64;
        check("max_collision_rows", rows, (1..=256).contains(&c.max_collision_rows), "a row count in 1..=256")?;
        check("bypass_tolerance", c.bypass_tolerance, c.bypass_tolerance >= 0.0, "a tolerance ≥ 0")?;
        check("verify_tolerance", c.verify_tolerance, c.verify_tolerance > 0.0, "a positive tolerance")?;
        let t = c.relaxed_slack_threshold_rad_s;
        check("relaxed_slack_threshold_rad_s", t, t > 0.0, "a positive threshold")?;
        let s = &c.solver;
        check("solver.max_iter", f64::from(s.max_iter), s.max_iter >= 1, "at least 1")?;
        for (key, v) in [
            ("solver.tol_gap_abs", s.tol_gap_abs),
            ("solver.tol_gap_rel", s.tol_gap_rel),
            ("solver.tol_feas", s.tol_feas),
            ("solver.tol_ktratio", s.tol_ktratio),
            ("solver.iterative_refinement_reltol", s.iterative_refinement_reltol),
            ("solver.iterative_refinement_abstol", s.iterative_refinement_abstol),
            ("solver.static_regularization_constant", s.static_regularization_constant),
            ("solver.active_row_dual_threshold", s.active_row_dual_threshold),
        ] {
            check(key, v, v > 0.0, "a positive tolerance")?;
        }
        Ok(())
    }

    /// v_hw: the velocity rows' bound, min(factor × Ruckig's, hardware max), rad/s.
    pub fn v_hw_rad_s(&self) -> f64 {
        (self.velocity_row_factor * self.ruckig_velocity_rad_s).min(self.hardware_velocity_max_rad_s)
    }

    /// The jerk of the jerk rows during a protective stop, rad/s³.
    pub fn stop_jerk_rad_s3(&self) -> f64 {
        self.stop_jerk_rad_s3.unwrap_or(2.0 * self.ruckig_jerk_rad_s3)
    }

    /// The acceleration rows' bound per tick before slack, 1.2·a_max·dt, rad/s.
    pub fn accel_row_bound_rad_s(&self, dt_s: f64) -> f64 {
        self.soft_row_factor * self.ruckig_accel_rad_s2 * dt_s
    }

    /// The jerk rows' bound per tick before slack, 1.2·j·dt² (j = stop_jerk during a protective stop), rad/s.
    pub fn jerk_row_bound_rad_s(&self, dt_s: f64, protective_stop: bool) -> f64 {
        let j = if protective_stop { self.stop_jerk_rad_s3() } else { self.ruckig_jerk_rad_s3 };
        self.soft_row_factor * j * dt_s * dt_s
    }
}
