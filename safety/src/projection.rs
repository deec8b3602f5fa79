//! The safety projection QP: the 200 Hz clarabel problem that keeps every command inside the limits and away from collisions (SPEC section 5).
//!
//! Each tick the daemon hands a [`Projector`] the last sent state, Ruckig's position target and the collision
//! candidates at the last sent configuration ([`ProjectionInput`]); the projector answers with the command and
//! why it is what it is ([`ProjectionOutput`]). The QP, over x = [q̇ (12, left arm first), s_acc, s_jerk]:
//!
//! minimize ‖q̇ − q̇_ref‖² + w·(s_acc + s_jerk), q̇_ref = (q_r − q_sent_prev)/dt, subject to
//! - joint limits as *no further outward motion*: q̇_i ≤ min(v_hw, √(2·a_max·max(q_max,i − m − q_i, 0))) and the
//!   mirror image below; a joint already past a hard limit may only move back, at `limit_recovery_speed_rad_s`;
//! - velocity rows |q̇_i| ≤ v_hw;
//! - the TCP cap |J_tcp,k·q̇| ≤ cap/√3 per world axis k, per arm;
//! - collision rows −nᵀ(J_a − J_b)·q̇ ≤ min(v_pair, √(2·a_sep·x), x/(2·dt)), x = max(d − d_safe, 0), for the
//!   R candidates closest to binding at q̇_ref (a left-out pair the solution violates is swapped in and the
//!   tick re-solved once; still violated, the tick fails);
//! - soft acceleration and jerk rows with one shared slack each.
//!
//! Every hard row admits q̇ = 0, so the problem is always feasible (holding is always allowed, also at the rest
//! pose on the J2/J3 limits). If q̇_ref already satisfies every hard row, the tick is not projected and q_r is
//! sent as it is (the bypass). The sparsity never changes: clarabel's `update_A/update_b/update_q` overwrite the
//! data in place (presolve off), one solver is reused, and nothing in this module allocates after
//! [`Projector::new`]. The solver status is checked every tick and the solution is re-verified against every
//! hard row, every candidate included; a failure is a named [`ProjectionFailure`] with the
//! [`FailureAction`] the caller takes.

mod config;
mod influence;
mod layout;
mod scope;

use std::fmt;

use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

pub use config::{ProjectionConfig, ProjectionConfigError, ProjectionSolverConfig};
pub use influence::{
    ClassInfluence, InfluenceError, MeasuredDistanceViolation, check_influence, check_measured_distances,
    derive_class_params, influence_distance_m, pair_speed_m_s,
};
pub use layout::{JOINTS as TWO_ARM_JOINTS, VARIABLES as QP_VARIABLES};
pub use scope::inside_solver;

use crate::collision::{Candidate, CollisionConfig, CollisionScene, PairClass, PairId};
use crate::kinematics::{ArmFrames, ArmSide};
use layout::{ARM_JOINTS, COL_S_ACC, COL_S_JERK, JOINTS, Layout, Pattern, SLACK_SCALE_RAD_S, VARIABLES};
use scope::SolverScope;

/// Capacity of [`ActiveRows`]: more rows than 14 variables can hold linearly independent; extra ones are counted.
pub const ACTIVE_ROWS_CAPACITY: usize = 32;

/// A row normalized below this norm (m/rad) cannot bound anything: it is written as `0·q̇ ≤ 1`.
const MIN_ROW_NORM: f64 = 1e-9;

/// "No candidate" / "no row" marker in the per-tick index tables.
const NONE: u16 = u16::MAX;

// ---------------------------------------------------------------------------------------------------------------
// Per-tick input and output
// ---------------------------------------------------------------------------------------------------------------

/// Everything one tick's projection needs (joint arrays: left arm's six joints, then the right arm's, firmware
/// coordinates).
#[derive(Clone, Copy, Debug)]
pub struct ProjectionInput<'a> {
    /// The tick period, s.
    pub dt_s: f64,
    /// The last sent target: the configuration the rows linearize at, rad.
    pub q_sent_prev_rad: [f64; JOINTS],
    /// The previous tick's output velocity (its mean over that tick; q̇_meas at enable), rad/s.
    pub qd_sent_prev_rad_s: [f64; JOINTS],
    /// The output velocity of the tick before that (q̇_meas at enable), rad/s.
    pub qd_sent_prev2_rad_s: [f64; JOINTS],
    /// Ruckig's position target for this tick, rad.
    pub q_ref_rad: [f64; JOINTS],
    /// Hard lower limits (asset ∩ firmware), rad.
    pub q_min_rad: [f64; JOINTS],
    /// Hard upper limits, rad.
    pub q_max_rad: [f64; JOINTS],
    /// Both arms' frames at `q_sent_prev_rad`, in the world, indexed by [`ArmSide::index`].
    pub frames: &'a [ArmFrames; 2],
    /// The collision candidates of a query at `q_sent_prev_rad` (every pair inside its d_infl; the buffer must be
    /// large enough that none was dropped, i.e. `scene.pair_count()`).
    pub candidates: &'a [Candidate],
    /// A protective stop is running: the jerk rows use stop_jerk.
    pub protective_stop: bool,
}

/// Which way a row bounds a joint (or a TCP axis): `Upper` bounds positive motion, `Lower` negative.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// Positive motion is bounded.
    Upper,
    /// Negative motion is bounded.
    Lower,
}

/// A world axis of the TCP speed cap.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    /// World x.
    X,
    /// World y.
    Y,
    /// World z.
    Z,
}

impl Axis {
    const ALL: [Axis; 3] = [Self::X, Self::Y, Self::Z];
}

/// Which row bound the solution: the named reason in the output, telemetry and the flight recorder.
/// `joint` is the two-arm index 0..12 (left 0..6 = J1..J6, right 6..12).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RowReason {
    /// A joint-limit row (braking towards q_max − m or q_min + m, or holding inside the margin band).
    JointLimit {
        /// Two-arm joint index.
        joint: u8,
        /// Which limit.
        side: Side,
    },
    /// A joint past its hard limit, moving back no faster than `limit_recovery_speed_rad_s`.
    LimitRecovery {
        /// Two-arm joint index.
        joint: u8,
        /// The direction of the bounded (inward) motion.
        side: Side,
    },
    /// A velocity row at v_hw.
    Velocity {
        /// Two-arm joint index.
        joint: u8,
        /// Which direction.
        side: Side,
    },
    /// The TCP speed cap on one world axis of one arm.
    TcpSpeed {
        /// Which arm.
        arm: ArmSide,
        /// Which axis.
        axis: Axis,
        /// Which direction.
        side: Side,
    },
    /// A collision row.
    Collision {
        /// Index in the scene's pair table.
        pair_index: u16,
        /// Which pair.
        pair: PairId,
        /// Its class.
        class: PairClass,
    },
    /// A (soft) acceleration row.
    Acceleration {
        /// Two-arm joint index.
        joint: u8,
        /// Which direction.
        side: Side,
    },
    /// A (soft) jerk row.
    Jerk {
        /// Two-arm joint index.
        joint: u8,
        /// Which direction.
        side: Side,
    },
}

struct JointName(u8);

impl fmt::Display for JointName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let arm = if usize::from(self.0) < ARM_JOINTS { "left" } else { "right" };
        write!(f, "{arm} J{}", usize::from(self.0) % ARM_JOINTS + 1)
    }
}

impl fmt::Display for RowReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let side = |s: &Side| match s {
            Side::Upper => "upper",
            Side::Lower => "lower",
        };
        match self {
            Self::JointLimit { joint, side: s } => write!(f, "joint limit ({}) of {}", side(s), JointName(*joint)),
            Self::LimitRecovery { joint, side: s } => {
                write!(f, "limit recovery speed ({}) of {}, past its hard limit", side(s), JointName(*joint))
            }
            Self::Velocity { joint, side: s } => write!(f, "velocity ({}) of {}", side(s), JointName(*joint)),
            Self::TcpSpeed { arm, axis, side: s } => write!(f, "TCP speed cap, {arm:?} arm, {axis:?} {}", side(s)),
            Self::Collision { pair_index, pair, class } => {
                write!(f, "collision pair {pair_index} ({}): {pair:?}", class.config_name())
            }
            Self::Acceleration { joint, side: s } => write!(f, "acceleration ({}) of {}", side(s), JointName(*joint)),
            Self::Jerk { joint, side: s } => write!(f, "jerk ({}) of {}", side(s), JointName(*joint)),
        }
    }
}

/// The rows that bound this tick's solution, in row order; fixed capacity, extra ones counted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActiveRows {
    reasons: [RowReason; ACTIVE_ROWS_CAPACITY],
    len: usize,
    total: usize,
}

impl Default for ActiveRows {
    fn default() -> Self {
        Self { reasons: [RowReason::Velocity { joint: 0, side: Side::Upper }; ACTIVE_ROWS_CAPACITY], len: 0, total: 0 }
    }
}

impl ActiveRows {
    /// The stored reasons.
    pub fn as_slice(&self) -> &[RowReason] {
        &self.reasons[..self.len]
    }

    /// How many rows were active, stored or not.
    pub fn total(&self) -> usize {
        self.total
    }

    /// Whether some active rows did not fit.
    pub fn truncated(&self) -> bool {
        self.total > self.len
    }

    /// Whether a collision row is among the stored reasons.
    pub fn has_collision(&self) -> bool {
        self.as_slice().iter().any(|r| matches!(r, RowReason::Collision { .. }))
    }

    fn clear(&mut self) {
        self.len = 0;
        self.total = 0;
    }

    fn push(&mut self, r: RowReason) {
        self.total += 1;
        if self.len < ACTIVE_ROWS_CAPACITY {
            self.reasons[self.len] = r;
            self.len += 1;
        }
    }
}

/// clarabel's termination status, or that no solve ran.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum QpStatus {
    /// The tick took the bypass (or failed before solving): no solve.
    #[default]
    NotSolved,
    /// Solved to the configured tolerances.
    Solved,
    /// Solved to clarabel's reduced tolerances; used only because the solution passed the hard-row check.
    AlmostSolved,
    /// clarabel reports the problem primal infeasible (cannot happen with a valid input: q̇ = 0 is feasible).
    PrimalInfeasible,
    /// clarabel reports the problem dual infeasible (unbounded; cannot happen: the objective is bounded below).
    DualInfeasible,
    /// The iteration cap was reached.
    MaxIterations,
    /// A time limit was reached.
    MaxTime,
    /// A numerical error in the KKT solve.
    NumericalError,
    /// Progress stalled.
    InsufficientProgress,
    /// Any other status clarabel may report.
    Other,
}

impl QpStatus {
    fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => Self::Solved,
            SolverStatus::AlmostSolved => Self::AlmostSolved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Self::PrimalInfeasible,
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => Self::DualInfeasible,
            SolverStatus::MaxIterations => Self::MaxIterations,
            SolverStatus::MaxTime => Self::MaxTime,
            SolverStatus::NumericalError => Self::NumericalError,
            SolverStatus::InsufficientProgress => Self::InsufficientProgress,
            _ => Self::Other,
        }
    }

    /// Whether a solution with this status may be used (after the hard-row check).
    pub fn usable(self) -> bool {
        matches!(self, Self::Solved | Self::AlmostSolved)
    }
}

/// What the solver did this tick.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SolveReport {
    /// The status of the last solve ([`QpStatus::NotSolved`] on the bypass).
    pub status: QpStatus,
    /// Interior-point iterations, summed over this tick's solves.
    pub iterations: u32,
    /// Solves this tick: 0 (bypass), 1, or 2 (a left-out pair was swapped in and the tick re-solved).
    pub solves: u8,
}

/// Ruckig's new state after a projected tick (SPEC §5 step 3): position q_cmd, the end-of-tick velocity
/// q̇* + a*·dt/2 and a* = clamp((q̇* − q̇_sent_prev)/dt, ±1.2·a_max).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RuckigRestart {
    /// Position, rad.
    pub q_rad: [f64; JOINTS],
    /// Velocity, rad/s.
    pub qd_rad_s: [f64; JOINTS],
    /// Acceleration, rad/s².
    pub qdd_rad_s2: [f64; JOINTS],
}

/// One tick's result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProjectionOutput {
    /// The command to send, rad: q_r on the bypass, q_sent_prev + q̇*·dt when projected, q_sent_prev (the last
    /// sent target repeated) when the tick failed.
    pub q_cmd_rad: [f64; JOINTS],
    /// The tick's mean velocity q̇* (q̇_ref on the bypass, 0 on failure), rad/s; next tick's `qd_sent_prev_rad_s`.
    pub qd_cmd_rad_s: [f64; JOINTS],
    /// q̇_ref = (q_r − q_sent_prev)/dt, rad/s.
    pub qd_ref_rad_s: [f64; JOINTS],
    /// Whether the QP ran (false: the bypass sent q_r unchanged).
    pub projected: bool,
    /// Ruckig's new state when projected; `None` on the bypass (Ruckig keeps its own) and on failure.
    pub ruckig_restart: Option<RuckigRestart>,
    /// The acceleration slack s_acc, rad/s.
    pub slack_accel_rad_s: f64,
    /// The jerk slack s_jerk, rad/s.
    pub slack_jerk_rad_s: f64,
    /// s_acc was used this tick (counted as `accel_relaxed_ticks`).
    pub accel_relaxed: bool,
    /// s_jerk was used this tick (counted as `jerk_relaxed_ticks`).
    pub jerk_relaxed: bool,
    /// Collision candidates this tick.
    pub candidate_count: usize,
    /// Collision rows filled (≤ max_collision_rows).
    pub collision_rows_used: usize,
    /// A projected tick had more candidates than rows (counted as `collision_rows_overflow_ticks`).
    pub collision_rows_overflow: bool,
    /// Left-out pairs swapped in for the re-solve.
    pub swapped_in: usize,
    /// Why the solution is what it is.
    pub active: ActiveRows,
    /// The solver's status and iterations.
    pub solver: SolveReport,
}

impl Default for ProjectionOutput {
    fn default() -> Self {
        Self {
            q_cmd_rad: [0.0; JOINTS],
            qd_cmd_rad_s: [0.0; JOINTS],
            qd_ref_rad_s: [0.0; JOINTS],
            projected: false,
            ruckig_restart: None,
            slack_accel_rad_s: 0.0,
            slack_jerk_rad_s: 0.0,
            accel_relaxed: false,
            jerk_relaxed: false,
            candidate_count: 0,
            collision_rows_used: 0,
            collision_rows_overflow: false,
            swapped_in: 0,
            active: ActiveRows::default(),
            solver: SolveReport::default(),
        }
    }
}

/// Running totals since construction (or [`Projector::reset_counters`]), for telemetry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ProjectionCounters {
    /// Calls to [`Projector::project`].
    pub ticks: u64,
    /// Ticks that ran the QP.
    pub projected_ticks: u64,
    /// Ticks whose acceleration slack was used.
    pub accel_relaxed_ticks: u64,
    /// Ticks whose jerk slack was used.
    pub jerk_relaxed_ticks: u64,
    /// Projected ticks with more collision candidates than rows (a bypassed tick fills no rows).
    pub collision_rows_overflow_ticks: u64,
    /// Ticks re-solved with a left-out pair swapped in.
    pub swap_resolves: u64,
    /// Ticks that returned a [`ProjectionFailure`].
    pub failures: u64,
}

// ---------------------------------------------------------------------------------------------------------------
// Failures
// ---------------------------------------------------------------------------------------------------------------

/// What the caller does about a failed tick (SPEC §5: solver failure → protective stop; if that fails too,
/// repeat the last sent target). The projector decides; the daemon acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailureAction {
    /// Start a protective stop (Ruckig's velocity interface to zero, still through the projection).
    ProtectiveStop,
    /// The protective stop itself could not be projected: send the last sent target again
    /// ([`ProjectionOutput::q_cmd_rad`] already holds it).
    RepeatLastSentTarget,
}

/// Why a tick could not be projected. Every variant is a protective stop (see [`ProjectionFailure::action`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ProjectionFailure {
    /// An input value is not finite (or a limit pair is empty, or dt is not positive).
    InvalidInput {
        /// The input field.
        field: &'static str,
        /// The index into it (0 for scalars).
        index: usize,
        /// The value found.
        value: f64,
    },
    /// More candidates than the scene has pairs (the projector's scratch is sized by the scene).
    TooManyCandidates {
        /// Candidates given.
        count: usize,
        /// The scene's pair count at construction.
        capacity: usize,
    },
    /// clarabel did not solve the problem.
    Solver {
        /// Its status.
        status: QpStatus,
        /// Its iterations.
        iterations: u32,
    },
    /// clarabel reported success with a non-finite solution.
    NonFiniteSolution,
    /// The solution breaks a hard row the QP contained by more than `verify_tolerance`.
    SolutionViolatesRow {
        /// The row.
        reason: RowReason,
        /// By how much, rad/s or m/s.
        excess: f64,
    },
    /// A pair that did not fit into the collision rows is still approached too fast after the re-solve.
    UncoveredCollision {
        /// Index in the scene's pair table.
        pair_index: u16,
        /// Which pair.
        pair: PairId,
        /// Its class.
        class: PairClass,
        /// Its approach speed at the solution, m/s.
        approach_m_s: f64,
        /// Its bound, m/s.
        bound_m_s: f64,
    },
    /// clarabel refused an in-place data update (cannot happen with presolve off; a bug if it does).
    DataUpdate,
}

impl ProjectionFailure {
    /// The caller's next step: a protective stop, or — when the failed tick already was a protective stop —
    /// repeating the last sent target.
    pub fn action(&self, protective_stop_active: bool) -> FailureAction {
        if protective_stop_active { FailureAction::RepeatLastSentTarget } else { FailureAction::ProtectiveStop }
    }
}

impl fmt::Display for ProjectionFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidInput { field, index, value } => write!(
                f,
                "projection input {field}[{index}] = {value} is unusable (non-finite, empty limits or dt ≤ 0): \
                 protective stop; check the feedback and the Ruckig state that produced it"
            ),
            Self::TooManyCandidates { count, capacity } => write!(
                f,
                "{count} collision candidates for a projector sized for {capacity} pairs: build the projector \
                 from the same collision scene that produces the candidates"
            ),
            Self::Solver { status, iterations } => write!(
                f,
                "projection QP not solved ({status:?} after {iterations} iterations): protective stop; if this \
                 repeats, raise projection.solver.max_iter or loosen its tolerances"
            ),
            Self::NonFiniteSolution => {
                write!(f, "projection QP returned a non-finite solution: protective stop (report this as a bug)")
            }
            Self::SolutionViolatesRow { reason, excess } => write!(
                f,
                "projection solution breaks the {reason} row by {excess:e}: protective stop; if this repeats, \
                 tighten projection.solver.tol_feas"
            ),
            Self::UncoveredCollision { pair_index, pair, class, approach_m_s, bound_m_s } => write!(
                f,
                "collision pair {pair_index} ({}, {pair:?}) left out of the QP approaches at {approach_m_s:.4} m/s, \
                 above its bound {bound_m_s:.4} m/s, even after the re-solve: protective stop; raise \
                 projection.max_collision_rows",
                class.config_name()
            ),
            Self::DataUpdate => write!(
                f,
                "clarabel refused the in-place data update of the projection QP (presolve must be off): report \
                 this as a bug"
            ),
        }
    }
}

impl std::error::Error for ProjectionFailure {}

// ---------------------------------------------------------------------------------------------------------------
// The projector
// ---------------------------------------------------------------------------------------------------------------

/// The per-tick data of one candidate.
#[derive(Clone, Copy, Debug, Default)]
struct CandidateRow {
    /// ḋ = rate · q̇ (nᵀ(J_a − J_b)), m/rad.
    rate: [f64; JOINTS],
    /// ‖rate‖.
    norm: f64,
    /// The approach bound, m/s.
    bound_m_s: f64,
    /// bound − approach at q̇_ref (approach = −ḋ), m/s.
    margin_m_s: f64,
    /// Its collision row, or NONE when left out.
    row: u16,
}

impl CandidateRow {
    /// Approach speed −ḋ at `qd`, m/s.
    fn approach(&self, qd: &[f64; JOINTS]) -> f64 {
        -dot(&self.rate, qd)
    }
}

fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The safety projection, built once at start-up (all allocation happens in [`Projector::new`]).
pub struct Projector {
    config: ProjectionConfig,
    layout: Layout,
    /// v_hw, rad/s.
    v_hw_rad_s: f64,
    /// The TCP cap per world axis, cap/√3, m/s.
    tcp_axis_cap_m_s: f64,
    /// No unit row can exceed this at any q̇ inside the velocity box, so a larger normalized bound is capped to
    /// it (keeps b well scaled; the cap never binds).
    b_cap: f64,
    solver: DefaultSolver<f64>,
    pattern: Pattern,
    nzval: Vec<f64>,
    b: Vec<f64>,
    q: Vec<f64>,
    // Per-tick scratch, sized at construction.
    candidates: Vec<CandidateRow>,
    order: Vec<u16>,
    row_candidate: Vec<u16>,
    row_swapped: Vec<bool>,
    lim_upper_rad_s: [f64; JOINTS],
    lim_lower_rad_s: [f64; JOINTS],
    /// Which side of joint i is a recovery row (the joint is past the opposite hard limit).
    recovery: [Option<Side>; JOINTS],
    /// Linear TCP Jacobian rows, `[arm][axis][joint of that arm]`, m/rad.
    tcp_rows: [[[f64; ARM_JOINTS]; 3]; 2],
    counters: ProjectionCounters,
}

impl fmt::Debug for Projector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // clarabel's solver has no Debug; the sizes and settings are what a log needs.
        f.debug_struct("Projector")
            .field("config", &self.config)
            .field("rows", &self.layout.rows())
            .field("variables", &VARIABLES)
            .field("nonzeros", &self.nzval.len())
            .field("candidate_capacity", &self.candidates.len())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl Projector {
    /// Builds the QP and its solver (start-up only: this allocates). `collision` supplies the TCP cap
    /// (`tcp_speed_cap_m_s`); `scene` sizes the candidate scratch (its pair count) and must have been built from
    /// `collision` (checked: the class parameters must match).
    pub fn new(
        config: &ProjectionConfig,
        collision: &CollisionConfig,
        scene: &CollisionScene,
    ) -> Result<Self, ProjectionConfigError> {
        config.validate()?;
        let cap = collision.tcp_speed_cap_m_s;
        if !(cap.is_finite() && cap > 0.0) {
            return Err(ProjectionConfigError::BadTcpCap { value: cap });
        }
        let derived = derive_class_params(collision);
        for class in PairClass::ALL {
            let (s, d) = (scene.class_params(class), &derived[class.index()]);
            if (s.d_infl_m - d.d_infl_m).abs() > 1e-12 || s.d_safe_m != d.d_safe_m || s.v_pair_m_s != d.v_pair_m_s {
                return Err(ProjectionConfigError::SceneMismatch { class });
            }
        }
        let layout = Layout { collision_rows: config.max_collision_rows };
        let pattern = Pattern::new(layout);
        let m = layout.rows();
        let mut b = vec![0.0; m];
        // A valid starting problem (every row satisfied at 0); the values are overwritten every tick.
        for (i, v) in b.iter_mut().enumerate() {
            *v = if i >= layout.slack_acc() { 0.0 } else { 1.0 };
        }
        let q = vec![0.0; VARIABLES];
        let s = &config.solver;
        let settings = DefaultSettings {
            max_iter: s.max_iter,
            verbose: false,
            tol_gap_abs: s.tol_gap_abs,
            tol_gap_rel: s.tol_gap_rel,
            tol_feas: s.tol_feas,
            tol_ktratio: s.tol_ktratio,
            equilibrate_enable: s.equilibrate_enable,
            iterative_refinement_enable: s.iterative_refinement_max_iter > 0,
            iterative_refinement_max_iter: s.iterative_refinement_max_iter,
            iterative_refinement_reltol: s.iterative_refinement_reltol,
            iterative_refinement_abstol: s.iterative_refinement_abstol,
            static_regularization_constant: s.static_regularization_constant,
            // In-place updates need the problem exactly as given: no presolve, no dropped structural zeros.
            presolve_enable: false,
            input_sparse_dropzeros: false,
            direct_solve_method: "qdldl".to_owned(),
            max_threads: 1,
            ..DefaultSettings::default()
        };
        let cones = [SupportedConeT::NonnegativeConeT(m)];
        let mut solver = DefaultSolver::new(&layout::objective_matrix(), &q, &pattern.a, &b, &cones, settings)
            .map_err(|e| ProjectionConfigError::SolverSetup { reason: e.to_string() })?;
        if !solver.is_data_update_allowed() {
            return Err(ProjectionConfigError::SolverSetup {
                reason: "clarabel does not allow in-place data updates with these settings".to_owned(),
            });
        }
        // One solve of the holding problem now, because clarabel builds its timer tree on the first solve (one
        // allocation more than on every later one) and that belongs to start-up. Its status is not judged here:
        // every tick checks its own.
        solver.solve();
        let capacity = scene.pair_count();
        let v_hw_rad_s = config.v_hw_rad_s();
        Ok(Self {
            config: config.clone(),
            layout,
            v_hw_rad_s,
            tcp_axis_cap_m_s: cap / 3f64.sqrt(),
            b_cap: 2.0 * v_hw_rad_s * (JOINTS as f64).sqrt(),
            nzval: pattern.a.nzval.clone(),
            solver,
            pattern,
            b,
            q,
            candidates: vec![CandidateRow::default(); capacity],
            order: vec![0; capacity],
            row_candidate: vec![NONE; config.max_collision_rows],
            row_swapped: vec![false; config.max_collision_rows],
            lim_upper_rad_s: [0.0; JOINTS],
            lim_lower_rad_s: [0.0; JOINTS],
            recovery: [None; JOINTS],
            tcp_rows: [[[0.0; ARM_JOINTS]; 3]; 2],
            counters: ProjectionCounters::default(),
        })
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &ProjectionConfig {
        &self.config
    }

    /// Rows of the QP (126 with the default 16 collision rows).
    pub fn row_count(&self) -> usize {
        self.layout.rows()
    }

    /// Variables of the QP (14).
    pub fn variable_count(&self) -> usize {
        VARIABLES
    }

    /// Stored nonzeros of the constraint matrix (fixed).
    pub fn nonzero_count(&self) -> usize {
        self.nzval.len()
    }

    /// clarabel's KKT system: (nonzeros of the KKT matrix, nonzeros of its LDLᵀ factor L), for benchmarks.
    pub fn kkt_nonzeros(&self) -> (usize, usize) {
        let info = &self.solver.info.linsolver;
        (info.nnzA, info.nnzL)
    }

    /// v_hw, rad/s.
    pub fn v_hw_rad_s(&self) -> f64 {
        self.v_hw_rad_s
    }

    /// The TCP cap per world axis, m/s.
    pub fn tcp_axis_cap_m_s(&self) -> f64 {
        self.tcp_axis_cap_m_s
    }

    /// Running totals.
    pub fn counters(&self) -> &ProjectionCounters {
        &self.counters
    }

    /// Zeroes the running totals.
    pub fn reset_counters(&mut self) {
        self.counters = ProjectionCounters::default();
    }

    /// The joint-limit bounds of SPEC §5 for one joint at `q_rad` within [`q_min_rad`, `q_max_rad`]: (lower,
    /// upper) on q̇, rad/s — upper = min(v_hw, √(2·a_max·max(q_max − m − q, 0))) and its mirror image — and
    /// which side (if any) is a recovery row (the joint is past the opposite hard limit). Always lower ≤ 0 ≤
    /// upper, so holding is feasible.
    pub fn joint_limit_bounds(&self, q_rad: f64, q_min_rad: f64, q_max_rad: f64) -> (f64, f64, Option<Side>) {
        let (lo, hi, rec) = self.limit_rows(q_rad, q_min_rad, q_max_rad);
        (lo.max(-self.v_hw_rad_s), hi.min(self.v_hw_rad_s), rec)
    }

    /// The limit rows' own bounds, without the min with v_hw: the velocity rows carry v_hw, so leaving it out
    /// here changes nothing in the feasible set but keeps the two rows from binding at the same value (the
    /// reason then names the row that actually limits: the limit only when braking is below v_hw).
    fn limit_rows(&self, q_rad: f64, q_min_rad: f64, q_max_rad: f64) -> (f64, f64, Option<Side>) {
        let c = &self.config;
        let brake = |room: f64| (2.0 * c.ruckig_accel_rad_s2 * room.max(0.0)).sqrt();
        if q_rad > q_max_rad {
            // Past the upper limit: no further out, back in slowly.
            (-c.limit_recovery_speed_rad_s, 0.0, Some(Side::Lower))
        } else if q_rad < q_min_rad {
            (0.0, c.limit_recovery_speed_rad_s, Some(Side::Upper))
        } else {
            let m = c.joint_margin_rad;
            (-brake(q_rad - q_min_rad - m), brake(q_max_rad - m - q_rad), None)
        }
    }

    /// Projects one tick into `out`. On `Err`, `out` holds the fallback (q_cmd = q_sent_prev, q̇ = 0) and the
    /// failure names what went wrong and [`ProjectionFailure::action`] what to do. No allocation in this crate's
    /// code; clarabel's own calls run inside [`inside_solver`]'s flag.
    pub fn project(
        &mut self,
        input: &ProjectionInput<'_>,
        out: &mut ProjectionOutput,
    ) -> Result<(), ProjectionFailure> {
        self.counters.ticks += 1;
        out.active.clear();
        out.ruckig_restart = None;
        out.solver = SolveReport::default();
        out.slack_accel_rad_s = 0.0;
        out.slack_jerk_rad_s = 0.0;
        out.accel_relaxed = false;
        out.jerk_relaxed = false;
        out.swapped_in = 0;
        out.collision_rows_used = 0;
        out.collision_rows_overflow = false;
        out.candidate_count = input.candidates.len();
        let result = self.run(input, out);
        if result.is_err() {
            self.counters.failures += 1;
            out.q_cmd_rad = input.q_sent_prev_rad;
            out.qd_cmd_rad_s = [0.0; JOINTS];
            out.ruckig_restart = None;
            out.projected = true;
        }
        result
    }

    fn run(&mut self, input: &ProjectionInput<'_>, out: &mut ProjectionOutput) -> Result<(), ProjectionFailure> {
        validate(input)?;
        let n = input.candidates.len();
        if n > self.candidates.len() {
            return Err(ProjectionFailure::TooManyCandidates { count: n, capacity: self.candidates.len() });
        }
        let dt = input.dt_s;
        let qd_ref: [f64; JOINTS] = std::array::from_fn(|i| (input.q_ref_rad[i] - input.q_sent_prev_rad[i]) / dt);
        out.qd_ref_rad_s = qd_ref;

        // Hard rows at the last sent configuration.
        for i in 0..JOINTS {
            let (lo, hi, rec) = self.limit_rows(input.q_sent_prev_rad[i], input.q_min_rad[i], input.q_max_rad[i]);
            self.lim_lower_rad_s[i] = lo;
            self.lim_upper_rad_s[i] = hi;
            self.recovery[i] = rec;
        }
        for arm in ArmSide::BOTH {
            let j = input.frames[arm.index()].tcp_jacobian();
            for axis in 0..3 {
                for jj in 0..ARM_JOINTS {
                    self.tcp_rows[arm.index()][axis][jj] = j[(axis, jj)];
                }
            }
        }
        for (k, c) in input.candidates.iter().enumerate() {
            let rate = c.distance_rate_row(input.frames);
            let rate: [f64; JOINTS] = std::array::from_fn(|j| rate[(0, j)]);
            let bound_m_s = c.params.approach_bound_m_s(c.distance_m, dt);
            let row = CandidateRow {
                norm: dot(&rate, &rate).sqrt(),
                bound_m_s,
                margin_m_s: bound_m_s + dot(&rate, &qd_ref),
                rate,
                row: NONE,
            };
            if !(row.norm.is_finite() && row.margin_m_s.is_finite()) {
                return Err(ProjectionFailure::InvalidInput { field: "candidates", index: k, value: c.distance_m });
            }
            self.candidates[k] = row;
        }

        // The bypass: q̇_ref inside every hard row (every candidate, not only those that would get a row).
        if self.hard_rows_hold(&qd_ref, n, self.config.bypass_tolerance) {
            out.q_cmd_rad = input.q_ref_rad;
            out.qd_cmd_rad_s = qd_ref;
            out.projected = false;
            return Ok(());
        }
        out.projected = true;
        self.counters.projected_ticks += 1;

        // Rank by margin, smallest first, into the R dense rows.
        let r = self.layout.collision_rows;
        let order = &mut self.order[..n];
        for (k, o) in order.iter_mut().enumerate() {
            *o = k as u16;
        }
        let cands = &self.candidates;
        let by_margin = |a: &u16, b: &u16| cands[*a as usize].margin_m_s.total_cmp(&cands[*b as usize].margin_m_s);
        if n > r {
            // Partial selection: O(n), and sorting only the R kept (sort_unstable never allocates).
            order.select_nth_unstable_by(r - 1, by_margin);
            order[..r].sort_unstable_by(by_margin);
            out.collision_rows_overflow = true;
            self.counters.collision_rows_overflow_ticks += 1;
        } else {
            order.sort_unstable_by(by_margin);
        }
        let used = n.min(r);
        out.collision_rows_used = used;
        self.row_candidate.fill(NONE);
        self.row_swapped.fill(false);
        for k in 0..used {
            let ci = self.order[k];
            self.row_candidate[k] = ci;
            self.candidates[ci as usize].row = k as u16;
        }

        self.write_static_rows(input, &qd_ref);
        for k in 0..r {
            self.write_collision_row(k);
        }

        let mut qd_star = [0.0; JOINTS];
        let mut slack = [0.0; 2];
        let mut first = true;
        loop {
            self.solve(&mut qd_star, &mut slack, &mut out.solver, first)?;
            first = false;
            self.verify_contained_rows(&qd_star, input.candidates)?;
            // Left-out pairs the solution approaches too fast.
            let tol = self.config.verify_tolerance;
            let worst_out = self.worst_left_out(&qd_star, n, tol);
            let Some(worst) = worst_out else { break };
            if out.solver.solves >= 2 {
                let c = &input.candidates[worst];
                let row = &self.candidates[worst];
                return Err(ProjectionFailure::UncoveredCollision {
                    pair_index: c.pair_index,
                    pair: c.pair,
                    class: c.class,
                    approach_m_s: row.approach(&qd_star),
                    bound_m_s: row.bound_m_s,
                });
            }
            out.swapped_in = self.swap_in(&qd_star, n, tol);
            self.counters.swap_resolves += 1;
        }

        // Output.
        let c = &self.config;
        out.slack_accel_rad_s = slack[0];
        out.slack_jerk_rad_s = slack[1];
        out.accel_relaxed = slack[0] > c.relaxed_slack_threshold_rad_s;
        out.jerk_relaxed = slack[1] > c.relaxed_slack_threshold_rad_s;
        self.counters.accel_relaxed_ticks += u64::from(out.accel_relaxed);
        self.counters.jerk_relaxed_ticks += u64::from(out.jerk_relaxed);
        let a_lim = c.soft_row_factor * c.ruckig_accel_rad_s2;
        let mut restart = RuckigRestart { q_rad: [0.0; JOINTS], qd_rad_s: [0.0; JOINTS], qdd_rad_s2: [0.0; JOINTS] };
        for i in 0..JOINTS {
            let q_cmd = input.q_sent_prev_rad[i] + qd_star[i] * dt;
            let a = ((qd_star[i] - input.qd_sent_prev_rad_s[i]) / dt).clamp(-a_lim, a_lim);
            out.q_cmd_rad[i] = q_cmd;
            restart.q_rad[i] = q_cmd;
            restart.qd_rad_s[i] = qd_star[i] + 0.5 * a * dt;
            restart.qdd_rad_s2[i] = a;
        }
        out.qd_cmd_rad_s = qd_star;
        out.ruckig_restart = Some(restart);
        self.collect_reasons(input, &mut out.active);
        Ok(())
    }

    /// Whether `qd` satisfies every hard row (limits, velocity, TCP cap, every candidate) within `tol`.
    fn hard_rows_hold(&self, qd: &[f64; JOINTS], n: usize, tol: f64) -> bool {
        for i in 0..JOINTS {
            let v = qd[i];
            if v > self.lim_upper_rad_s[i] + tol || v < self.lim_lower_rad_s[i] - tol || v.abs() > self.v_hw_rad_s + tol
            {
                return false;
            }
        }
        for arm in 0..2 {
            let qd_arm: &[f64; ARM_JOINTS] = qd[arm * ARM_JOINTS..][..ARM_JOINTS].try_into().expect("six joints");
            for axis in 0..3 {
                if dot(&self.tcp_rows[arm][axis], qd_arm).abs() > self.tcp_axis_cap_m_s + tol {
                    return false;
                }
            }
        }
        self.candidates[..n].iter().all(|c| c.approach(qd) <= c.bound_m_s + tol)
    }

    /// b and q for everything but the collision rows; the TCP rows' A values.
    fn write_static_rows(&mut self, input: &ProjectionInput<'_>, qd_ref: &[f64; JOINTS]) {
        let l = self.layout;
        let c = &self.config;
        // The objective is halved, ½‖q̇ − q̇_ref‖² + (w/2)·(s_acc + s_jerk), in the solver's slack units.
        let w = 0.5 * c.slack_weight * SLACK_SCALE_RAD_S;
        for i in 0..JOINTS {
            self.q[i] = -qd_ref[i];
        }
        self.q[COL_S_ACC] = w;
        self.q[COL_S_JERK] = w;
        let acc = c.accel_row_bound_rad_s(input.dt_s);
        let jerk = c.jerk_row_bound_rad_s(input.dt_s, input.protective_stop);
        for i in 0..JOINTS {
            self.b[l.limit_upper(i)] = self.lim_upper_rad_s[i];
            self.b[l.limit_lower(i)] = -self.lim_lower_rad_s[i];
            self.b[l.velocity_upper(i)] = self.v_hw_rad_s;
            self.b[l.velocity_lower(i)] = self.v_hw_rad_s;
            let v1 = input.qd_sent_prev_rad_s[i];
            let predicted = 2.0 * v1 - input.qd_sent_prev2_rad_s[i];
            self.b[l.accel_upper(i)] = v1 + acc;
            self.b[l.accel_lower(i)] = -v1 + acc;
            self.b[l.jerk_upper(i)] = predicted + jerk;
            self.b[l.jerk_lower(i)] = -predicted + jerk;
        }
        self.b[l.slack_acc()] = 0.0;
        self.b[l.slack_jerk()] = 0.0;
        for arm in 0..2 {
            for axis in 0..3 {
                let row = &self.tcp_rows[arm][axis];
                let norm = dot(row, row).sqrt();
                let (scale, bound) = if norm < MIN_ROW_NORM {
                    (0.0, 1.0)
                } else {
                    (1.0 / norm, (self.tcp_axis_cap_m_s / norm).min(self.b_cap))
                };
                for negative in [false, true] {
                    let sign = if negative { -scale } else { scale };
                    let local = l.tcp_local(arm, axis, negative);
                    for jj in 0..ARM_JOINTS {
                        self.nzval[self.pattern.tcp_pos[local][jj]] = sign * row[jj];
                    }
                    self.b[l.tcp(arm, axis, negative)] = bound;
                }
            }
        }
    }

    /// A and b of collision row k from its candidate (or the unused row 0·q̇ ≤ 1).
    fn write_collision_row(&mut self, k: usize) {
        let pos = &self.pattern.collision_pos[k];
        let ci = self.row_candidate[k];
        let row = self.layout.collision(k);
        if ci == NONE || self.candidates[ci as usize].norm < MIN_ROW_NORM {
            for p in pos {
                self.nzval[*p] = 0.0;
            }
            self.b[row] = 1.0;
            return;
        }
        let c = &self.candidates[ci as usize];
        // −ḋ ≤ bound, normalized to a unit row.
        let scale = 1.0 / c.norm;
        for (p, r) in pos.iter().zip(&c.rate) {
            self.nzval[*p] = -r * scale;
        }
        self.b[row] = (c.bound_m_s * scale).min(self.b_cap);
    }

    /// One clarabel solve on the current data; status checked, solution finite, box rows enforced exactly.
    fn solve(
        &mut self,
        qd_star: &mut [f64; JOINTS],
        slack: &mut [f64; 2],
        report: &mut SolveReport,
        update_q: bool,
    ) -> Result<(), ProjectionFailure> {
        let (status, iterations) = {
            let _scope = SolverScope::enter();
            if update_q {
                self.solver.update_q(&self.q).map_err(|_| ProjectionFailure::DataUpdate)?;
            }
            self.solver.update_A(&self.nzval).map_err(|_| ProjectionFailure::DataUpdate)?;
            self.solver.update_b(&self.b).map_err(|_| ProjectionFailure::DataUpdate)?;
            self.solver.solve();
            (self.solver.solution.status, self.solver.solution.iterations)
        };
        report.status = QpStatus::from_clarabel(status);
        report.iterations += iterations;
        report.solves += 1;
        if !report.status.usable() {
            return Err(ProjectionFailure::Solver { status: report.status, iterations });
        }
        let x = &self.solver.solution.x;
        if x.len() != VARIABLES || x.iter().any(|v| !v.is_finite()) {
            return Err(ProjectionFailure::NonFiniteSolution);
        }
        for i in 0..JOINTS {
            // The box rows (limits, velocity) are enforced exactly: an interior-point solution may sit 1e-9
            // outside, and a joint on its limit must not creep past it (command sanity rejects that).
            let lo = self.lim_lower_rad_s[i].max(-self.v_hw_rad_s);
            let hi = self.lim_upper_rad_s[i].min(self.v_hw_rad_s);
            qd_star[i] = x[i].clamp(lo, hi);
        }
        slack[0] = (x[COL_S_ACC] * SLACK_SCALE_RAD_S).max(0.0);
        slack[1] = (x[COL_S_JERK] * SLACK_SCALE_RAD_S).max(0.0);
        Ok(())
    }

    /// Checks the TCP rows and the collision rows in the QP at the solution.
    fn verify_contained_rows(&self, qd: &[f64; JOINTS], candidates: &[Candidate]) -> Result<(), ProjectionFailure> {
        let tol = self.config.verify_tolerance;
        for (arm_i, arm) in ArmSide::BOTH.into_iter().enumerate() {
            let qd_arm: &[f64; ARM_JOINTS] = qd[arm_i * ARM_JOINTS..][..ARM_JOINTS].try_into().expect("six joints");
            for (axis_i, axis) in Axis::ALL.into_iter().enumerate() {
                let v = dot(&self.tcp_rows[arm_i][axis_i], qd_arm);
                let excess = v.abs() - self.tcp_axis_cap_m_s;
                if excess > tol {
                    let side = if v > 0.0 { Side::Upper } else { Side::Lower };
                    return Err(ProjectionFailure::SolutionViolatesRow {
                        reason: RowReason::TcpSpeed { arm, axis, side },
                        excess,
                    });
                }
            }
        }
        for (c, row) in candidates.iter().zip(&self.candidates) {
            if row.row == NONE || row.norm < MIN_ROW_NORM {
                continue;
            }
            let excess = row.approach(qd) - row.bound_m_s;
            if excess > tol {
                return Err(ProjectionFailure::SolutionViolatesRow {
                    reason: RowReason::Collision { pair_index: c.pair_index, pair: c.pair, class: c.class },
                    excess,
                });
            }
        }
        Ok(())
    }

    /// The left-out candidate violated most at `qd` (beyond `tol`), if any.
    fn worst_left_out(&self, qd: &[f64; JOINTS], n: usize, tol: f64) -> Option<usize> {
        let mut worst = None;
        let mut worst_excess = tol;
        for (k, c) in self.candidates[..n].iter().enumerate() {
            if c.row != NONE || c.norm < MIN_ROW_NORM {
                continue;
            }
            let excess = c.approach(qd) - c.bound_m_s;
            if excess > worst_excess {
                worst_excess = excess;
                worst = Some(k);
            }
        }
        worst
    }

    /// Swaps every violated left-out pair (most violated first) into the rows with the most slack at `qd`.
    /// Returns how many were swapped.
    fn swap_in(&mut self, qd: &[f64; JOINTS], n: usize, tol: f64) -> usize {
        let r = self.layout.collision_rows;
        let mut swapped = 0;
        while swapped < r {
            let Some(incoming) = self.worst_left_out(qd, n, tol) else { break };
            // The row with the largest slack (bound − approach) at the solution that is not already a swap.
            let mut best: Option<(usize, f64)> = None;
            for k in 0..r {
                if self.row_swapped[k] {
                    continue;
                }
                let slack = match self.row_candidate[k] {
                    NONE => f64::INFINITY,
                    ci => {
                        let c = &self.candidates[ci as usize];
                        c.bound_m_s - c.approach(qd)
                    }
                };
                if best.is_none_or(|(_, s)| slack > s) {
                    best = Some((k, slack));
                }
            }
            let Some((k, _)) = best else { break };
            let outgoing = self.row_candidate[k];
            if outgoing != NONE {
                self.candidates[outgoing as usize].row = NONE;
            }
            self.row_candidate[k] = incoming as u16;
            self.row_swapped[k] = true;
            self.candidates[incoming].row = k as u16;
            self.write_collision_row(k);
            swapped += 1;
        }
        swapped
    }

    /// The rows whose dual exceeds the threshold, as named reasons.
    fn collect_reasons(&self, input: &ProjectionInput<'_>, active: &mut ActiveRows) {
        let l = self.layout;
        let z = &self.solver.solution.z;
        let threshold = self.config.solver.active_row_dual_threshold;
        let hit = |row: usize| z.get(row).is_some_and(|v| *v > threshold);
        let j8 = |i: usize| i as u8;
        for i in 0..JOINTS {
            for (row, side) in [(l.limit_upper(i), Side::Upper), (l.limit_lower(i), Side::Lower)] {
                if hit(row) {
                    active.push(match self.recovery[i] {
                        Some(s) if s == side => RowReason::LimitRecovery { joint: j8(i), side },
                        _ => RowReason::JointLimit { joint: j8(i), side },
                    });
                }
            }
        }
        for i in 0..JOINTS {
            for (row, side) in [(l.velocity_upper(i), Side::Upper), (l.velocity_lower(i), Side::Lower)] {
                if hit(row) {
                    active.push(RowReason::Velocity { joint: j8(i), side });
                }
            }
        }
        for arm in ArmSide::BOTH {
            for (axis_i, axis) in Axis::ALL.into_iter().enumerate() {
                for (negative, side) in [(false, Side::Upper), (true, Side::Lower)] {
                    if hit(l.tcp(arm.index(), axis_i, negative)) {
                        active.push(RowReason::TcpSpeed { arm, axis, side });
                    }
                }
            }
        }
        for k in 0..l.collision_rows {
            let ci = self.row_candidate[k];
            if ci != NONE && hit(l.collision(k)) {
                let c = &input.candidates[ci as usize];
                active.push(RowReason::Collision { pair_index: c.pair_index, pair: c.pair, class: c.class });
            }
        }
        for i in 0..JOINTS {
            for (row, side) in [(l.accel_upper(i), Side::Upper), (l.accel_lower(i), Side::Lower)] {
                if hit(row) {
                    active.push(RowReason::Acceleration { joint: j8(i), side });
                }
            }
        }
        for i in 0..JOINTS {
            for (row, side) in [(l.jerk_upper(i), Side::Upper), (l.jerk_lower(i), Side::Lower)] {
                if hit(row) {
                    active.push(RowReason::Jerk { joint: j8(i), side });
                }
            }
        }
    }
}

fn validate(input: &ProjectionInput<'_>) -> Result<(), ProjectionFailure> {
    let bad = |field, index, value| Err(ProjectionFailure::InvalidInput { field, index, value });
    if !(input.dt_s.is_finite() && input.dt_s > 0.0) {
        return bad("dt_s", 0, input.dt_s);
    }
    for (field, values) in [
        ("q_sent_prev_rad", &input.q_sent_prev_rad),
        ("qd_sent_prev_rad_s", &input.qd_sent_prev_rad_s),
        ("qd_sent_prev2_rad_s", &input.qd_sent_prev2_rad_s),
        ("q_ref_rad", &input.q_ref_rad),
        ("q_min_rad", &input.q_min_rad),
        ("q_max_rad", &input.q_max_rad),
    ] {
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return bad(field, i, *v);
        }
    }
    for i in 0..JOINTS {
        if input.q_min_rad[i] >= input.q_max_rad[i] {
            return bad("q_min_rad", i, input.q_min_rad[i]);
        }
    }
    Ok(())
}
