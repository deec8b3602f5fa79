//! The daemon's `ChunkPreparer` (SPEC section 5, "Preparation"): pose targets through `safety::ik`, `joint_abs` targets checked against the hard limits and the branch-jump rule, both into joint waypoints or a named rejection.
//!
//! Runs on the policy runner thread, never the control thread. Who holds what:
//! - the runner owns the [`IkChunkPreparer`] (boxed as `dyn ChunkPreparer`);
//! - the daemon keeps a [`PreparerHandle`] (a cheap `Arc` clone) to set the hard limits once each arm's
//!   firmware limits are known (asset ∩ firmware, [`PreparerHandle::set_arm_hard_limits_rad`]) and to read
//!   the counters ([`PreparerCounters`], `near_singular_chunks` included) for telemetry.
//!
//! The handle is a short mutex: the runner takes it twice per chunk (copy the limits in, copy the counters
//! out), the daemon when it sets limits or reads counters. Neither side is the control thread, and a chunk
//! is milliseconds of IK, so contention is not a concern; a lock-free scheme would buy nothing here.
//!
//! Seeding (SPEC): waypoint 1 is seeded with the observation's joint state at t_obs, each next one with the
//! previous solution; the branch-jump reference of step 1 is that same joint state, for IK and `joint_abs`
//! alike.

use std::fmt;
use std::sync::{Arc, Mutex, PoisonError};

use hvla_policy::prepare::{
    BasePoseTargets, ChunkPreparer, ChunkTargets, JointTargets, JointWaypoints, PrepareRejection, PrepareRequest,
};
use hvla_policy::{Arm, ArmJoints};
use hvla_safety::ik::{ChunkIkInput, IkConfig, IkConfigError, IkCounters, IkPreparer, IkRejection};
use hvla_safety::kinematics::{ArmModel, ArmSide, JOINT_COUNT, JointLimits};

/// Hard limits may exceed the asset's by this much (rad) before they are refused: float noise of an
/// intersection computed elsewhere, not a real disagreement.
const ASSET_SLACK_RAD: f64 = 1e-9;

/// Why the preparer could not be built, or hard limits were refused. Each names what to fix.
#[derive(Clone, Debug, PartialEq)]
pub enum PreparerError {
    /// A bad `[ik]` setting.
    Ik(IkConfigError),
    /// The contract's rate is not a finite positive number.
    BadActionHz {
        /// The rate given, Hz.
        action_hz: f64,
    },
    /// A hard limit pair is not finite, is inverted, or leaves no room inside `ik.joint_margin_rad`.
    BadHardLimits {
        /// The arm.
        arm: ArmSide,
        /// The joint, 0-based.
        joint: usize,
        /// Lower limit, rad.
        lower_rad: f64,
        /// Upper limit, rad.
        upper_rad: f64,
        /// The margin both must leave room for, rad.
        margin_rad: f64,
    },
    /// A hard limit is wider than the arm model's (URDF) limit: the caller did not intersect.
    WiderThanAsset {
        /// The arm.
        arm: ArmSide,
        /// The joint, 0-based.
        joint: usize,
        /// "lower" or "upper".
        bound: &'static str,
        /// The hard limit given, rad.
        hard_rad: f64,
        /// The model's, rad.
        asset_rad: f64,
    },
}

fn side_name(arm: ArmSide) -> &'static str {
    match arm {
        ArmSide::Left => "left",
        ArmSide::Right => "right",
    }
}

impl fmt::Display for PreparerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PreparerError::Ik(e) => e.fmt(f),
            PreparerError::BadActionHz { action_hz } => write!(
                f,
                "chunk preparation needs the contract's action_hz, a finite rate > 0; got {action_hz}: check \
                 model_contract.json"
            ),
            PreparerError::BadHardLimits { arm, joint, lower_rad, upper_rad, margin_rad } => write!(
                f,
                "{} arm J{} hard limits [{lower_rad}, {upper_rad}] rad are not finite, inverted or closer than \
                 2 × ik.joint_margin_rad = {} rad; check the firmware limits (0x473) and the URDF",
                side_name(*arm),
                joint + 1,
                2.0 * margin_rad
            ),
            PreparerError::WiderThanAsset { arm, joint, bound, hard_rad, asset_rad } => write!(
                f,
                "{} arm J{} hard {bound} limit {hard_rad:.6} rad is outside the URDF's {asset_rad:.6} rad; pass \
                 firmware ∩ asset (drivers::arm::startup::hard_limits), not the firmware limits alone",
                side_name(*arm),
                joint + 1
            ),
        }
    }
}

impl std::error::Error for PreparerError {}

impl From<IkConfigError> for PreparerError {
    fn from(e: IkConfigError) -> Self {
        PreparerError::Ik(e)
    }
}

/// Running totals of the preparer, for telemetry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PreparerCounters {
    /// `cam_delta` chunks through IK (`near_singular_chunks`, `ik_unreachable`, `ik_branch_jump` live here).
    pub ik: IkCounters,
    /// `joint_abs` chunks handed to the preparer.
    pub joint_chunks: u64,
    /// `joint_abs` chunks passed on as waypoints.
    pub joint_prepared: u64,
    /// `joint_abs` chunks with a joint past a hard limit (`chunk_invalid`).
    pub joint_out_of_limits: u64,
    /// `joint_abs` chunks with a step over the branch-jump bound (`ik_branch_jump`).
    pub joint_branch_jump: u64,
    /// `joint_abs` chunks with a non-finite joint or seed (`chunk_invalid`).
    pub joint_non_finite: u64,
    /// Chunks of either kind whose action_hz is not the preparer's (`chunk_invalid`; a wiring bug).
    pub rate_mismatch: u64,
}

impl PreparerCounters {
    /// `near_singular_chunks` (SPEC section 5): chunks in which the IK damped near a singularity.
    pub fn near_singular_chunks(&self) -> u64 {
        self.ik.near_singular_chunks
    }
}

#[derive(Debug)]
struct SharedState {
    hard_limits: [JointLimits; 2],
    counters: PreparerCounters,
}

#[derive(Debug)]
struct Shared {
    /// The models' (URDF) limits, to refuse hard limits wider than them.
    asset_limits: [JointLimits; 2],
    margin_rad: f64,
    state: Mutex<SharedState>,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, SharedState> {
        // The state is plain data, whole at every unlock; a panic elsewhere does not make it wrong.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn check(&self, arm: ArmSide, limits: &JointLimits) -> Result<(), PreparerError> {
        let asset = &self.asset_limits[arm.index()];
        for joint in 0..JOINT_COUNT {
            let (lower_rad, upper_rad) = (limits.lower_rad[joint], limits.upper_rad[joint]);
            let m = self.margin_rad;
            // Written so that NaN fails too.
            if !(lower_rad.is_finite() && upper_rad.is_finite() && lower_rad + m < upper_rad - m) {
                return Err(PreparerError::BadHardLimits { arm, joint, lower_rad, upper_rad, margin_rad: m });
            }
            if lower_rad < asset.lower_rad[joint] - ASSET_SLACK_RAD {
                return Err(PreparerError::WiderThanAsset {
                    arm,
                    joint,
                    bound: "lower",
                    hard_rad: lower_rad,
                    asset_rad: asset.lower_rad[joint],
                });
            }
            if upper_rad > asset.upper_rad[joint] + ASSET_SLACK_RAD {
                return Err(PreparerError::WiderThanAsset {
                    arm,
                    joint,
                    bound: "upper",
                    hard_rad: upper_rad,
                    asset_rad: asset.upper_rad[joint],
                });
            }
        }
        Ok(())
    }
}

/// The daemon's side of the preparer: set hard limits after start-up, read counters. Cheap to clone
/// (an `Arc`); every clone talks to the same preparer.
#[derive(Clone, Debug)]
pub struct PreparerHandle {
    shared: Arc<Shared>,
}

impl PreparerHandle {
    /// Replaces both arms' hard limits (firmware ∩ asset, firmware coordinates). Checked first; on an
    /// error nothing changes. The next chunk uses them (a chunk being prepared keeps the ones it started with).
    pub fn set_hard_limits(&self, hard_limits: [JointLimits; 2]) -> Result<(), PreparerError> {
        for arm in ArmSide::BOTH {
            self.shared.check(arm, &hard_limits[arm.index()])?;
        }
        self.shared.lock().hard_limits = hard_limits;
        Ok(())
    }

    /// Replaces one arm's hard limits from `(min, max)` pairs as `drivers::arm::startup::hard_limits` and the
    /// start-up gate's pass give them; the velocity limits stay the model's.
    pub fn set_arm_hard_limits_rad(
        &self,
        arm: ArmSide,
        min_max_rad: &[(f64, f64); JOINT_COUNT],
    ) -> Result<(), PreparerError> {
        let mut limits = self.shared.asset_limits[arm.index()];
        for (joint, &(lower_rad, upper_rad)) in min_max_rad.iter().enumerate() {
            limits.lower_rad[joint] = lower_rad;
            limits.upper_rad[joint] = upper_rad;
        }
        self.shared.check(arm, &limits)?;
        self.shared.lock().hard_limits[arm.index()] = limits;
        Ok(())
    }

    /// The hard limits the next chunk will be prepared with, `[left, right]`.
    pub fn hard_limits(&self) -> [JointLimits; 2] {
        self.shared.lock().hard_limits
    }

    /// A copy of the counters.
    pub fn counters(&self) -> PreparerCounters {
        self.shared.lock().counters
    }
}

/// The [`ChunkPreparer`] over `safety::ik`: one per runner.
#[derive(Debug)]
pub struct IkChunkPreparer {
    ik: IkPreparer,
    action_hz: f64,
    /// branch_jump_factor · v_max / action_hz, rad (the same bound the IK applies).
    jump_limit_rad: f64,
    shared: Arc<Shared>,
}

fn arm_of(side: ArmSide) -> Arm {
    match side {
        ArmSide::Left => Arm::Left,
        ArmSide::Right => Arm::Right,
    }
}

/// The report's rejection for an IK result. Bad input keeps the IK's own words, less its reason prefix
/// (the rejection's display adds "chunk invalid: ").
pub fn rejection_from_ik(rejection: &IkRejection) -> PrepareRejection {
    match *rejection {
        IkRejection::Unreachable { arm, step, residual_m, residual_rad, .. } => {
            PrepareRejection::IkUnreachable { arm: arm_of(arm), step, residual_m, residual_rad }
        }
        IkRejection::BranchJump { arm, step, jump_rad, limit_rad, .. } => {
            PrepareRejection::IkBranchJump { arm: arm_of(arm), step, jump_rad, limit_rad }
        }
        IkRejection::InvalidInput(_) => {
            let text = rejection.to_string();
            let detail = text.strip_prefix("chunk_invalid: ").unwrap_or(&text).to_string();
            PrepareRejection::ChunkInvalid { detail }
        }
    }
}

/// What a `joint_abs` chunk got wrong, before it is a [`PrepareRejection`].
enum JointProblem {
    NonFinite(PrepareRejection),
    OutOfLimits(PrepareRejection),
    Jump(PrepareRejection),
}

impl IkChunkPreparer {
    /// `models` per arm `[left, right]` (each for its arm's zero variant); `hard_limits` per arm (firmware ∩
    /// asset, firmware coordinates: until the firmware limits are known, the models' own limits will do);
    /// `action_hz` the contract's rate. Allocates the IK's solver.
    pub fn new(
        ik: IkConfig,
        models: [ArmModel; 2],
        hard_limits: [JointLimits; 2],
        action_hz: f64,
    ) -> Result<Self, PreparerError> {
        if !(action_hz.is_finite() && action_hz > 0.0) {
            return Err(PreparerError::BadActionHz { action_hz });
        }
        let asset_limits = [*models[0].limits(), *models[1].limits()];
        let margin_rad = ik.joint_margin_rad;
        let jump_limit_rad = ik.branch_jump_limit_rad(action_hz);
        let ik = IkPreparer::new(ik, models)?;
        let shared = Arc::new(Shared {
            asset_limits,
            margin_rad,
            state: Mutex::new(SharedState { hard_limits: asset_limits, counters: PreparerCounters::default() }),
        });
        let preparer = IkChunkPreparer { ik, action_hz, jump_limit_rad, shared };
        preparer.handle().set_hard_limits(hard_limits)?;
        Ok(preparer)
    }

    /// The daemon's handle (limits, counters). Take it before handing the preparer to the runner.
    pub fn handle(&self) -> PreparerHandle {
        PreparerHandle { shared: Arc::clone(&self.shared) }
    }

    /// The rate chunks must have, Hz.
    pub fn action_hz(&self) -> f64 {
        self.action_hz
    }

    /// The branch-jump bound per step, rad.
    pub fn jump_limit_rad(&self) -> f64 {
        self.jump_limit_rad
    }

    fn prepare_poses(
        &mut self,
        targets: &BasePoseTargets,
        seed: &[ArmJoints; 2],
        hard_limits: [JointLimits; 2],
    ) -> Result<JointWaypoints, PrepareRejection> {
        let input =
            ChunkIkInput { base_T_ee: targets.base_T_ee, q_seed_rad: *seed, hard_limits, action_hz: self.action_hz };
        let result = self.ik.prepare(&input);
        let ik_counters = *self.ik.counters();
        self.shared.lock().counters.ik = ik_counters;
        let out = result.map_err(|r| rejection_from_ik(&r))?;
        Ok(JointWaypoints {
            q_rad: [out.arms[0].q_rad, out.arms[1].q_rad],
            near_singular: [out.arms[0].stats.near_singular, out.arms[1].stats.near_singular],
        })
    }

    /// `joint_abs`: finite, inside the hard limits, and no step over the branch-jump bound (step 1 from the
    /// joint state at t_obs). Left arm first, steps in order, as the IK reports.
    fn check_joints(
        &self,
        targets: &JointTargets,
        seed: &[ArmJoints; 2],
        hard_limits: &[JointLimits; 2],
    ) -> Result<JointWaypoints, JointProblem> {
        for side in ArmSide::BOTH {
            let a = side.index();
            let arm = arm_of(side);
            if let Some(joint) = seed[a].iter().position(|q| !q.is_finite()) {
                return Err(JointProblem::NonFinite(PrepareRejection::ChunkInvalid {
                    detail: format!(
                        "{arm} arm's joint state at t_obs has a non-finite J{}; check the feedback",
                        joint + 1
                    ),
                }));
            }
            let limits = &hard_limits[a];
            let mut previous = seed[a];
            for (j, q) in targets.q_rad[a].iter().enumerate() {
                let step = j + 1;
                if let Some(joint) = q.iter().position(|v| !v.is_finite()) {
                    return Err(JointProblem::NonFinite(PrepareRejection::ChunkInvalid {
                        detail: format!("{arm} arm step {step} J{} is {}", joint + 1, q[joint]),
                    }));
                }
                for joint in 0..JOINT_COUNT {
                    let (lo, hi) = (limits.lower_rad[joint], limits.upper_rad[joint]);
                    if q[joint] < lo || q[joint] > hi {
                        return Err(JointProblem::OutOfLimits(PrepareRejection::ChunkInvalid {
                            detail: format!(
                                "{arm} arm step {step} J{} = {:.4} rad is outside the hard limits [{lo:.4}, \
                                 {hi:.4}] rad; the joint_abs policy asks for a pose the arm cannot take",
                                joint + 1,
                                q[joint]
                            ),
                        }));
                    }
                }
                let jump_rad = (0..JOINT_COUNT).map(|i| (q[i] - previous[i]).abs()).fold(0.0, f64::max);
                if jump_rad > self.jump_limit_rad {
                    return Err(JointProblem::Jump(PrepareRejection::IkBranchJump {
                        arm,
                        step,
                        jump_rad,
                        limit_rad: self.jump_limit_rad,
                    }));
                }
                previous = *q;
            }
        }
        Ok(JointWaypoints { q_rad: targets.q_rad, near_singular: [false; 2] })
    }

    fn prepare_joints(
        &mut self,
        targets: &JointTargets,
        seed: &[ArmJoints; 2],
        hard_limits: [JointLimits; 2],
    ) -> Result<JointWaypoints, PrepareRejection> {
        let result = self.check_joints(targets, seed, &hard_limits);
        let mut state = self.shared.lock();
        let c = &mut state.counters;
        c.joint_chunks += 1;
        match result {
            Ok(w) => {
                c.joint_prepared += 1;
                Ok(w)
            }
            Err(JointProblem::NonFinite(r)) => {
                c.joint_non_finite += 1;
                Err(r)
            }
            Err(JointProblem::OutOfLimits(r)) => {
                c.joint_out_of_limits += 1;
                Err(r)
            }
            Err(JointProblem::Jump(r)) => {
                c.joint_branch_jump += 1;
                Err(r)
            }
        }
    }
}

impl ChunkPreparer for IkChunkPreparer {
    fn prepare(&mut self, request: &PrepareRequest<'_>) -> Result<JointWaypoints, PrepareRejection> {
        let chunk_hz = request.chunk.action_hz;
        // The runner validated the rate against its own config; a different one here means the two were
        // configured apart, and the branch-jump bound would be wrong.
        if (chunk_hz - self.action_hz).abs() > 1e-6 || !chunk_hz.is_finite() {
            self.shared.lock().counters.rate_mismatch += 1;
            return Err(PrepareRejection::ChunkInvalid {
                detail: format!(
                    "the chunk is for {chunk_hz} Hz but the preparer was built for {} Hz; build the preparer \
                     with the contract's action_hz",
                    self.action_hz
                ),
            });
        }
        let hard_limits = self.shared.lock().hard_limits;
        // SPEC: waypoint 1 is seeded with the joint state at t_obs.
        let seed = request.observation.joints.q_rad;
        match request.targets {
            ChunkTargets::BasePoses(targets) => self.prepare_poses(targets, &seed, hard_limits),
            ChunkTargets::Joints(targets) => self.prepare_joints(targets, &seed, hard_limits),
        }
    }
}
