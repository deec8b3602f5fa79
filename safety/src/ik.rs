//! The per-waypoint IK QP that turns a 16-step two-arm chunk of pose targets into joint waypoints (SPEC section 5, "Preparation").
//!
//! For each arm and each step j = 1…16 (step 1 seeded with the joint state at t_obs, each next one with the
//! previous solution), a fixed number of damped Gauss–Newton iterations is run; each iteration solves the QP
//!
//! minimize ‖J_w·Δq − e_w‖² + λ²‖Δq‖²  subject to  lo ≤ q + Δq ≤ hi,  |Δq_i| ≤ `max_iteration_step_rad`
//!
//! with e_w = [p_t − p_c; w_rot·log(R_t·R_cᵀ)] (base frame, w_rot = `ik_rot_weight_m_per_rad`), J_w the TCP
//! Jacobian with its angular rows scaled by w_rot, and [lo, hi] = [q_min + m, q_max − m] widened to contain
//! that step's seed. λ² = λ_max²·(1 − (σ_min/σ_0)²) when σ_min (smallest singular value of J_w, m/rad) is below
//! σ_0 = `ik_sigma_threshold`, else 0. After the iterations the waypoint is accepted only if its residual is
//! within `residual_limit_m` / `residual_limit_rad` (else `ik_unreachable`) and it is within
//! `branch_jump_factor`·`v_max_rad_s`/action_hz of the previous waypoint in every joint (else `ik_branch_jump`):
//! a chunk is never approximated silently. No wall-clock budget: the same input gives the same bits.
//!
//! How each iteration's QP is solved (`ik/qp.rs`): the unconstrained minimizer when it satisfies every bound (then
//! it is the QP's solution), else a few exact active-set rounds on the box whose result is kept only when the
//! KKT conditions certify it, else clarabel. All three give the QP's minimizer; clarabel every time (the
//! `always_clarabel` setting) costs 40–90 µs per iteration on the 2-vCPU reference VM, 33–52 ms per chunk (p50),
//! against SPEC section 10's 20 ms; the shortcut runs a chunk in ~2 ms (BENCHMARKS.md).
//!
//! Runs on the policy runner thread, never the control thread. Construction allocates (the clarabel solver);
//! a chunk allocates only what clarabel allocates inside its (rare) solves.

mod qp;

use std::fmt;

use nalgebra::{Isometry3, Matrix6, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::kinematics::{ArmModel, ArmSide, JOINT_COUNT, JointLimits};
use qp::StepQp;

/// Steps per chunk (SPEC section 5: steps 1…16; step 0 is the anchor and is not solved).
pub const CHUNK_STEPS: usize = 16;

/// IK settings (`[ik]` in config). Defaults are SPEC section 5's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// w_rot: metres of position error worth one radian of rotation error, m/rad.
    pub ik_rot_weight_m_per_rad: f64,
    /// σ_0: below this smallest singular value of the weighted TCP Jacobian (m/rad) damping starts.
    pub ik_sigma_threshold: f64,
    /// λ_max: the damping at an exact singularity, m (weighted units, like J_w).
    pub ik_damping_max_m: f64,
    /// m: the IK keeps joints this far inside the hard limits (unless the seed already is closer), rad.
    pub joint_margin_rad: f64,
    /// Damped Gauss–Newton iterations (QP solves) per waypoint, always all of them: a fixed count, never a time
    /// budget. Away from singularities 4–5 reach ~1e-9 m (quadratic convergence from the previous waypoint);
    /// the damped directions near one converge only linearly, and ~60 % of the joint box has σ_min < σ_0. On
    /// random smooth chunks (≤ 0.5 rad/s per joint, 500 two-arm chunks) the share within 1 mm / 0.01 rad was
    /// 98.8 % at 6 iterations, 99.2 % at 10, 99.8 % at 16 and 100 % at 24; 24 costs ~2 ms per chunk.
    pub iterations: u32,
    /// Largest joint change of one iteration, rad: a trust region, so a far target (first waypoint after a
    /// long inference, or an unreachable one) does not throw the linearization across the workspace.
    pub max_iteration_step_rad: f64,
    /// A waypoint whose TCP position misses its target by more than this is `ik_unreachable`, m.
    pub residual_limit_m: f64,
    /// A waypoint whose TCP rotation misses its target by more than this (geodesic) is `ik_unreachable`, rad.
    pub residual_limit_rad: f64,
    /// |q_j − q_{j−1}|∞ over `branch_jump_factor`·`v_max_rad_s`/action_hz is `ik_branch_jump`.
    pub branch_jump_factor: f64,
    /// The joint speed the branch-jump bound is built on (Ruckig's velocity limit, undilated), rad/s.
    pub v_max_rad_s: f64,
    /// Solve every iteration's step with clarabel, even when the closed form or the KKT-certified active set
    /// already is the QP's exact minimizer. For verification against the shortcut; 15–25× slower (p50 33 ms per
    /// chunk, 52 ms riding a joint limit, over SPEC section 10's 20 ms).
    pub always_clarabel: bool,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            ik_rot_weight_m_per_rad: 0.1,
            ik_sigma_threshold: 0.02,
            ik_damping_max_m: 0.05,
            joint_margin_rad: 0.05,
            iterations: 24,
            max_iteration_step_rad: 0.3,
            residual_limit_m: 0.002,
            residual_limit_rad: 0.02,
            branch_jump_factor: 1.5,
            v_max_rad_s: 1.5,
            always_clarabel: false,
        }
    }
}

/// A bad `[ik]` setting. The message names the key and what it needs.
#[derive(Clone, Debug, PartialEq)]
pub struct IkConfigError {
    /// The config key.
    pub field: &'static str,
    /// The value found.
    pub value: f64,
    /// What the key needs.
    pub expected: &'static str,
}

impl fmt::Display for IkConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ik.{} = {} is invalid: it must be {}", self.field, self.value, self.expected)
    }
}

impl std::error::Error for IkConfigError {}

impl IkConfig {
    /// Checks every field; the first bad one is named.
    pub fn validate(&self) -> Result<(), IkConfigError> {
        let positive = "a finite number > 0 (leave the key out for the SPEC default)";
        let checks: [(&'static str, f64, bool, &'static str); 10] = [
            ("ik_rot_weight_m_per_rad", self.ik_rot_weight_m_per_rad, self.ik_rot_weight_m_per_rad > 0.0, positive),
            ("ik_sigma_threshold", self.ik_sigma_threshold, self.ik_sigma_threshold > 0.0, positive),
            // > 0, not >= 0: at an exact singularity the damping is what keeps the step finite.
            ("ik_damping_max_m", self.ik_damping_max_m, self.ik_damping_max_m > 0.0, positive),
            (
                "joint_margin_rad",
                self.joint_margin_rad,
                self.joint_margin_rad >= 0.0,
                "a finite number >= 0 (default 0.05)",
            ),
            ("iterations", f64::from(self.iterations), self.iterations >= 1, "at least 1 (default 24)"),
            ("max_iteration_step_rad", self.max_iteration_step_rad, self.max_iteration_step_rad > 0.0, positive),
            ("residual_limit_m", self.residual_limit_m, self.residual_limit_m > 0.0, positive),
            ("residual_limit_rad", self.residual_limit_rad, self.residual_limit_rad > 0.0, positive),
            ("branch_jump_factor", self.branch_jump_factor, self.branch_jump_factor > 0.0, positive),
            ("v_max_rad_s", self.v_max_rad_s, self.v_max_rad_s > 0.0, positive),
        ];
        for (field, value, ok, expected) in checks {
            if !(ok && value.is_finite()) {
                return Err(IkConfigError { field, value, expected });
            }
        }
        Ok(())
    }

    /// The branch-jump bound 1.5·v_max/action_hz for a rate, rad.
    pub fn branch_jump_limit_rad(&self, action_hz: f64) -> f64 {
        self.branch_jump_factor * self.v_max_rad_s / action_hz
    }
}

/// One chunk to prepare, both arms (indexed by [`ArmSide::index`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkIkInput {
    /// TCP targets of steps 1…16 in each arm's base frame (`base_T_ee[arm][j − 1]` is step j).
    pub base_T_ee: [[Isometry3<f64>; CHUNK_STEPS]; 2],
    /// The joint state at t_obs per arm, firmware coordinates, rad: step 1's seed and the reference of its
    /// branch-jump check.
    pub q_seed_rad: [[f64; JOINT_COUNT]; 2],
    /// The hard joint limits per arm (URDF ∩ firmware), firmware coordinates. Only `lower_rad`/`upper_rad` are
    /// used.
    pub hard_limits: [JointLimits; 2],
    /// The contract's action rate, Hz (step j is due at t_obs + j/action_hz).
    pub action_hz: f64,
}

/// What the preparer found wrong with its input (a bug or a bad chunk upstream, not an IK result).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum IkInputError {
    /// A target pose has a non-finite component.
    NonFiniteTarget {
        /// The arm.
        arm: ArmSide,
        /// The step, 1…16.
        step: usize,
    },
    /// The seed joint state has a non-finite joint.
    NonFiniteSeed {
        /// The arm.
        arm: ArmSide,
        /// The joint, 0-based.
        joint: usize,
    },
    /// A hard limit pair is not finite, or leaves no room inside the margin.
    BadLimits {
        /// The arm.
        arm: ArmSide,
        /// The joint, 0-based.
        joint: usize,
        /// Lower limit, rad.
        lower_rad: f64,
        /// Upper limit, rad.
        upper_rad: f64,
    },
    /// action_hz is not a finite positive rate.
    BadActionHz {
        /// The rate given, Hz.
        action_hz: f64,
    },
}

/// Why a chunk was not turned into joint waypoints. [`IkRejection::reason`] is the report's name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum IkRejection {
    /// `ik_unreachable`: after the fixed iterations a residual is over its limit.
    Unreachable {
        /// The arm.
        arm: ArmSide,
        /// The step, 1…16.
        step: usize,
        /// TCP position residual, m.
        residual_m: f64,
        /// TCP rotation residual (geodesic), rad.
        residual_rad: f64,
        /// The position limit, m.
        limit_m: f64,
        /// The rotation limit, rad.
        limit_rad: f64,
    },
    /// `ik_branch_jump`: a joint moves further between consecutive waypoints than the arm can follow.
    BranchJump {
        /// The arm.
        arm: ArmSide,
        /// The step, 1…16 (step 1 is compared with the seed).
        step: usize,
        /// The joint with the largest jump, 0-based.
        joint: usize,
        /// |q_j − q_{j−1}|∞, rad.
        jump_rad: f64,
        /// branch_jump_factor·v_max/action_hz, rad.
        limit_rad: f64,
    },
    /// `chunk_invalid`: the input itself is unusable.
    InvalidInput(IkInputError),
}

impl IkRejection {
    /// The reason name used in reports and metrics.
    pub const fn reason(&self) -> &'static str {
        match self {
            Self::Unreachable { .. } => "ik_unreachable",
            Self::BranchJump { .. } => "ik_branch_jump",
            Self::InvalidInput(_) => "chunk_invalid",
        }
    }

    /// The arm concerned, if one is (not for a bad action_hz).
    pub const fn arm(&self) -> Option<ArmSide> {
        match self {
            Self::Unreachable { arm, .. } | Self::BranchJump { arm, .. } => Some(*arm),
            Self::InvalidInput(
                IkInputError::NonFiniteTarget { arm, .. }
                | IkInputError::NonFiniteSeed { arm, .. }
                | IkInputError::BadLimits { arm, .. },
            ) => Some(*arm),
            Self::InvalidInput(IkInputError::BadActionHz { .. }) => None,
        }
    }

    /// The step concerned, 1…16, if one is.
    pub const fn step(&self) -> Option<usize> {
        match self {
            Self::Unreachable { step, .. }
            | Self::BranchJump { step, .. }
            | Self::InvalidInput(IkInputError::NonFiniteTarget { step, .. }) => Some(*step),
            Self::InvalidInput(_) => None,
        }
    }
}

fn arm_name(arm: ArmSide) -> &'static str {
    match arm {
        ArmSide::Left => "left",
        ArmSide::Right => "right",
    }
}

impl fmt::Display for IkRejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Unreachable { arm, step, residual_m, residual_rad, limit_m, limit_rad } => write!(
                f,
                "ik_unreachable: {} arm step {step} misses its target by {residual_m:.4} m / {residual_rad:.4} rad \
                 (limits {limit_m} m / {limit_rad} rad): the pose is out of reach, past a joint limit or at a \
                 singularity; check the camera calibration (cam_T_world) and keep the task inside the workspace",
                arm_name(arm)
            ),
            Self::BranchJump { arm, step, joint, jump_rad, limit_rad } => write!(
                f,
                "ik_branch_jump: {} arm step {step} moves joint{} by {jump_rad:.3} rad (limit {limit_rad:.3} rad): \
                 the targets pass too close to a singularity or need another IK branch; the chunk is dropped",
                arm_name(arm),
                joint + 1
            ),
            Self::InvalidInput(e) => match e {
                IkInputError::NonFiniteTarget { arm, step } => write!(
                    f,
                    "chunk_invalid: {} arm step {step}'s target pose is not finite; validate chunks before IK",
                    arm_name(arm)
                ),
                IkInputError::NonFiniteSeed { arm, joint } => write!(
                    f,
                    "chunk_invalid: {} arm's joint state at t_obs has a non-finite joint{}; check the feedback",
                    arm_name(arm),
                    joint + 1
                ),
                IkInputError::BadLimits { arm, joint, lower_rad, upper_rad } => write!(
                    f,
                    "chunk_invalid: {} arm joint{} hard limits [{lower_rad}, {upper_rad}] rad are not finite or \
                     leave no room inside ik.joint_margin_rad; check the URDF and firmware limits",
                    arm_name(arm),
                    joint + 1
                ),
                IkInputError::BadActionHz { action_hz } => {
                    write!(f, "chunk_invalid: action_hz = {action_hz} is not a positive rate; check the contract")
                }
            },
        }
    }
}

impl std::error::Error for IkRejection {}

/// What preparing one arm's part of a chunk took.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmIkStats {
    /// Damping was applied in at least one iteration (counts toward `near_singular_chunks`).
    pub near_singular: bool,
    /// Iterations that were damped.
    pub damped_iterations: u32,
    /// The smallest σ_min of the weighted TCP Jacobian seen in any iteration, m/rad.
    pub min_sigma_m_per_rad: f64,
    /// Iterations whose QP reported no solution (the iterate was then kept; the residual check decides).
    pub solver_failures: u32,
    /// Iterations in which the unconstrained step violated a bound (joint limit or trust region), so the
    /// box-constrained QP was solved (KKT-certified active set, or clarabel).
    pub bound_iterations: u32,
    /// The largest position residual of the 16 waypoints, m.
    pub max_residual_m: f64,
    /// The largest rotation residual of the 16 waypoints, rad.
    pub max_residual_rad: f64,
    /// The largest |q_j − q_{j−1}|∞ (step 1 against the seed), rad.
    pub max_joint_step_rad: f64,
}

/// One arm's prepared waypoints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmIkWaypoints {
    /// Joint waypoints of steps 1…16 (`q_rad[j − 1]` is step j), firmware coordinates, rad.
    pub q_rad: [[f64; JOINT_COUNT]; CHUNK_STEPS],
    /// TCP position residual per waypoint, m.
    pub residual_m: [f64; CHUNK_STEPS],
    /// TCP rotation residual (geodesic) per waypoint, rad.
    pub residual_rad: [f64; CHUNK_STEPS],
    /// What it took.
    pub stats: ArmIkStats,
}

/// A prepared chunk: both arms' waypoints (indexed by [`ArmSide::index`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkIkOutput {
    /// Per arm.
    pub arms: [ArmIkWaypoints; 2],
    /// Clarabel solves this chunk took: iterations where a bound was active and the active-set rounds did not
    /// reach a KKT-certified minimizer (every iteration with `always_clarabel`). The others are exact closed forms.
    pub clarabel_solves: u32,
}

impl ChunkIkOutput {
    /// Either arm was damped near a singularity (`near_singular_chunks` counts these).
    pub fn near_singular(&self) -> bool {
        self.arms.iter().any(|a| a.stats.near_singular)
    }

    /// One arm's waypoints.
    pub fn arm(&self, arm: ArmSide) -> &ArmIkWaypoints {
        &self.arms[arm.index()]
    }
}

/// Running totals over every chunk this preparer has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct IkCounters {
    /// Chunks handed to [`IkPreparer::prepare`].
    pub chunks: u64,
    /// Chunks turned into waypoints.
    pub prepared: u64,
    /// Chunks rejected as `ik_unreachable`.
    pub ik_unreachable: u64,
    /// Chunks rejected as `ik_branch_jump`.
    pub ik_branch_jump: u64,
    /// Chunks refused as invalid input.
    pub invalid_input: u64,
    /// Chunks (prepared or rejected) in which damping was applied: `near_singular_chunks`. A rejected chunk
    /// counts only what was solved before the rejection.
    pub near_singular_chunks: u64,
}

/// The IK preparer: the two arm models, the settings and one reusable QP.
#[derive(Debug)]
pub struct IkPreparer {
    config: IkConfig,
    models: [ArmModel; 2],
    qp: StepQp,
    counters: IkCounters,
}

/// One waypoint's solution.
struct Waypoint {
    q_rad: [f64; JOINT_COUNT],
    clarabel_solves: u32,
    residual_m: f64,
    residual_rad: f64,
}

/// log(R) as a rotation vector, accurate at small angles (atan2 rather than acos, which loses half the digits
/// near the identity and would put a ~3e-8 rad floor under convergence), shortest rotation of the double cover.
fn rotation_log(r: &UnitQuaternion<f64>) -> Vector3<f64> {
    let w = r.scalar();
    let v = r.vector();
    let s = v.norm();
    let sign = if w < 0.0 { -1.0 } else { 1.0 };
    if s < 1e-300 {
        return Vector3::zeros();
    }
    // angle = 2·atan2(s, |w|) ∈ [0, π]; the axis is sign(w)·v/s.
    v * (sign * 2.0 * s.atan2(w.abs()) / s)
}

fn rotation_angle(r: &UnitQuaternion<f64>) -> f64 {
    2.0 * r.vector().norm().atan2(r.scalar().abs())
}

fn finite_pose(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite())
}

impl IkPreparer {
    /// Builds the preparer (allocates the QP solver). `models` are per arm: each arm's zero variant may differ.
    pub fn new(config: IkConfig, models: [ArmModel; 2]) -> Result<Self, IkConfigError> {
        config.validate()?;
        Ok(Self { config, models, qp: StepQp::new(), counters: IkCounters::default() })
    }

    /// The settings in use.
    pub fn config(&self) -> &IkConfig {
        &self.config
    }

    /// The arm models, indexed by [`ArmSide::index`].
    pub fn models(&self) -> &[ArmModel; 2] {
        &self.models
    }

    /// Running totals.
    pub fn counters(&self) -> &IkCounters {
        &self.counters
    }

    /// Turns a chunk's pose targets into joint waypoints, or names the first waypoint (left arm first, steps in
    /// order) that cannot be followed. Deterministic: the same input gives bit-identical output.
    pub fn prepare(&mut self, input: &ChunkIkInput) -> Result<ChunkIkOutput, IkRejection> {
        self.counters.chunks += 1;
        let mut near_singular = false;
        let result = self.prepare_inner(input, &mut near_singular);
        if near_singular {
            self.counters.near_singular_chunks += 1;
        }
        match &result {
            Ok(_) => self.counters.prepared += 1,
            Err(IkRejection::Unreachable { .. }) => self.counters.ik_unreachable += 1,
            Err(IkRejection::BranchJump { .. }) => self.counters.ik_branch_jump += 1,
            Err(IkRejection::InvalidInput(_)) => self.counters.invalid_input += 1,
        }
        result
    }

    fn prepare_inner(&mut self, input: &ChunkIkInput, near_singular: &mut bool) -> Result<ChunkIkOutput, IkRejection> {
        self.check_input(input).map_err(IkRejection::InvalidInput)?;
        let jump_limit_rad = self.config.branch_jump_limit_rad(input.action_hz);
        let empty = ArmIkWaypoints {
            q_rad: [[0.0; JOINT_COUNT]; CHUNK_STEPS],
            residual_m: [0.0; CHUNK_STEPS],
            residual_rad: [0.0; CHUNK_STEPS],
            stats: ArmIkStats {
                near_singular: false,
                damped_iterations: 0,
                min_sigma_m_per_rad: f64::INFINITY,
                solver_failures: 0,
                bound_iterations: 0,
                max_residual_m: 0.0,
                max_residual_rad: 0.0,
                max_joint_step_rad: 0.0,
            },
        };
        let mut out = ChunkIkOutput { arms: [empty; 2], clarabel_solves: 0 };
        for arm in ArmSide::BOTH {
            let a = arm.index();
            let limits = &input.hard_limits[a];
            let mut previous = input.q_seed_rad[a];
            for step in 1..=CHUNK_STEPS {
                let target = &input.base_T_ee[a][step - 1];
                let stats = &mut out.arms[a].stats;
                let w = self.solve_waypoint(a, limits, target, &previous, stats);
                out.clarabel_solves += w.clarabel_solves;
                *near_singular |= stats.near_singular;
                if w.residual_m > self.config.residual_limit_m || w.residual_rad > self.config.residual_limit_rad {
                    return Err(IkRejection::Unreachable {
                        arm,
                        step,
                        residual_m: w.residual_m,
                        residual_rad: w.residual_rad,
                        limit_m: self.config.residual_limit_m,
                        limit_rad: self.config.residual_limit_rad,
                    });
                }
                let (joint, jump_rad) = (0..JOINT_COUNT)
                    .map(|i| (i, (w.q_rad[i] - previous[i]).abs()))
                    .fold((0, 0.0), |best, x| if x.1 > best.1 { x } else { best });
                if jump_rad > jump_limit_rad {
                    return Err(IkRejection::BranchJump { arm, step, joint, jump_rad, limit_rad: jump_limit_rad });
                }
                let arm_out = &mut out.arms[a];
                arm_out.q_rad[step - 1] = w.q_rad;
                arm_out.residual_m[step - 1] = w.residual_m;
                arm_out.residual_rad[step - 1] = w.residual_rad;
                arm_out.stats.max_residual_m = arm_out.stats.max_residual_m.max(w.residual_m);
                arm_out.stats.max_residual_rad = arm_out.stats.max_residual_rad.max(w.residual_rad);
                arm_out.stats.max_joint_step_rad = arm_out.stats.max_joint_step_rad.max(jump_rad);
                previous = w.q_rad;
            }
        }
        Ok(out)
    }

    fn check_input(&self, input: &ChunkIkInput) -> Result<(), IkInputError> {
        if !(input.action_hz.is_finite() && input.action_hz > 0.0) {
            return Err(IkInputError::BadActionHz { action_hz: input.action_hz });
        }
        let m = self.config.joint_margin_rad;
        for arm in ArmSide::BOTH {
            let a = arm.index();
            let l = &input.hard_limits[a];
            for joint in 0..JOINT_COUNT {
                let (lower_rad, upper_rad) = (l.lower_rad[joint], l.upper_rad[joint]);
                // `!(a < b)` also catches NaN.
                if !(lower_rad.is_finite() && upper_rad.is_finite() && lower_rad + m < upper_rad - m) {
                    return Err(IkInputError::BadLimits { arm, joint, lower_rad, upper_rad });
                }
            }
            if let Some(joint) = input.q_seed_rad[a].iter().position(|q| !q.is_finite()) {
                return Err(IkInputError::NonFiniteSeed { arm, joint });
            }
            if let Some(j) = input.base_T_ee[a].iter().position(|p| !finite_pose(p)) {
                return Err(IkInputError::NonFiniteTarget { arm, step: j + 1 });
            }
        }
        Ok(())
    }

    /// The fixed-iteration damped least-squares solve of one waypoint from `seed`.
    fn solve_waypoint(
        &mut self,
        arm: usize,
        limits: &JointLimits,
        base_T_target: &Isometry3<f64>,
        seed: &[f64; JOINT_COUNT],
        stats: &mut ArmIkStats,
    ) -> Waypoint {
        let c = &self.config;
        let model = &self.models[arm];
        let w_rot = c.ik_rot_weight_m_per_rad;
        let sigma0 = c.ik_sigma_threshold;
        let lambda_max_sq = c.ik_damping_max_m * c.ik_damping_max_m;
        // [q_min + m, q_max − m], widened to contain the seed: a seed in the margin band (or past a limit) is
        // not pushed inward by the IK, but the IK never moves a joint further out than the seed.
        let lo: [f64; JOINT_COUNT] = std::array::from_fn(|i| (limits.lower_rad[i] + c.joint_margin_rad).min(seed[i]));
        let hi: [f64; JOINT_COUNT] = std::array::from_fn(|i| (limits.upper_rad[i] - c.joint_margin_rad).max(seed[i]));
        let weights = Vector6::new(1.0, 1.0, 1.0, w_rot, w_rot, w_rot);
        let mut q = *seed;
        let mut clarabel_solves = 0;
        for _ in 0..c.iterations {
            let frames = model.frames(&q, &Isometry3::identity());
            let base_T_ee = &frames.world_T_tcp;
            let e_p = base_T_target.translation.vector - base_T_ee.translation.vector;
            let e_r = rotation_log(&(base_T_target.rotation * base_T_ee.rotation.inverse()));
            let e_w = Vector6::new(e_p.x, e_p.y, e_p.z, w_rot * e_r.x, w_rot * e_r.y, w_rot * e_r.z);
            let j_w = Matrix6::from_diagonal(&weights) * frames.tcp_jacobian();
            let h = j_w.transpose() * j_w;
            let gradient = j_w.transpose() * e_w;
            // J_wᵀJ_w = V·diag(σ²)·Vᵀ: its eigenvalues are the squared singular values of J_w (clamped, as
            // rounding can make a zero one slightly negative).
            let eigen = h.symmetric_eigen();
            let sigma_sq = eigen.eigenvalues.map(|e| e.max(0.0));
            let sigma_min = sigma_sq.min().sqrt();
            stats.min_sigma_m_per_rad = stats.min_sigma_m_per_rad.min(sigma_min);
            let lambda_sq = if sigma_min < sigma0 {
                stats.near_singular = true;
                stats.damped_iterations += 1;
                lambda_max_sq * (1.0 - (sigma_min / sigma0).powi(2))
            } else {
                0.0
            };
            // H + λ²I ⪰ min(σ_0², λ_max²)·I whatever σ_min is, so the step is always well defined.
            let upper_room: [f64; JOINT_COUNT] = std::array::from_fn(|i| (hi[i] - q[i]).min(c.max_iteration_step_rad));
            let lower_room: [f64; JOINT_COUNT] = std::array::from_fn(|i| (q[i] - lo[i]).min(c.max_iteration_step_rad));
            // The unconstrained minimizer V·diag(1/(σ² + λ²))·Vᵀ·g. When it satisfies every bound it *is* the QP's
            // solution (strictly convex: KKT with all multipliers zero); when it does not, the active set it
            // suggests is refined and kept only if KKT certifies it; clarabel solves the rest. Why not clarabel
            // every time: one solve costs 40–90 µs here, 15–30× a whole iteration without it, and a chunk took
            // 33 ms (52 ms riding a joint limit) against the 20 ms budget.
            let vt_g = eigen.eigenvectors.transpose() * gradient;
            let dq_free = eigen.eigenvectors * Vector6::from_fn(|k, _| vt_g[k] / (sigma_sq[k] + lambda_sq));
            let inside = (0..JOINT_COUNT).all(|i| dq_free[i] <= upper_room[i] && -dq_free[i] <= lower_room[i]);
            let dq = if c.always_clarabel {
                stats.bound_iterations += u32::from(!inside);
                clarabel_solves += 1;
                self.qp.solve(&(h + Matrix6::identity() * lambda_sq), &gradient, &upper_room, &lower_room)
            } else if inside {
                Some(dq_free)
            } else {
                stats.bound_iterations += 1;
                let p = h + Matrix6::identity() * lambda_sq;
                match qp::box_step_if_certified(&p, &gradient, &upper_room, &lower_room, &dq_free) {
                    Some(dq) => Some(dq),
                    None => {
                        clarabel_solves += 1;
                        self.qp.solve(&p, &gradient, &upper_room, &lower_room)
                    }
                }
            };
            match dq {
                // Interior-point solutions sit within ~1e-9 of an active bound, possibly outside: clamp, so
                // waypoints never leave [lo, hi].
                Some(dq) => q = std::array::from_fn(|i| (q[i] + dq[i]).clamp(lo[i], hi[i])),
                None => {
                    // A solver failure is not papered over: stop iterating here and let the residual decide.
                    stats.solver_failures += 1;
                    break;
                }
            }
        }
        let base_T_ee = model.base_T_ee(&q);
        Waypoint {
            q_rad: q,
            clarabel_solves,
            residual_m: (base_T_target.translation.vector - base_T_ee.translation.vector).norm(),
            residual_rad: rotation_angle(&(base_T_target.rotation * base_T_ee.rotation.inverse())),
        }
    }
}
