//! Jerk-limited joint trajectories for the control thread: rsruckig per arm (SPEC section 5 "Per tick" step 1).
//!
//! One [`ArmTrajectory`] per arm. Each tick the control loop calls [`ArmTrajectory::track`] with the
//! executor's lookahead target (r, ṙ, 0) and gets Ruckig's state one control period later; during a
//! protective stop it calls [`ArmTrajectory::stop`] instead. After a projected tick, and at enable, it
//! overwrites the state with [`ArmTrajectory::reset`]. `track` runs Ruckig in joint space with
//! synchronization Time and duration discretization Continuous, and gives it no position limits (they
//! belong to the projection).
//!
//! Why rsruckig and how it is driven: it is the pure-Rust port of Ruckig with fixed-size (stack) storage
//! for a compile-time DoF count, so a 6-DoF calculation allocates nothing. We call its `calculate` and
//! sample the trajectory at `dt` ourselves rather than use `Ruckig::update`: every tick has a new input
//! anyway, and `update` would compare the whole input and read the wall clock for its own timing
//! statistics, neither of which the control thread needs. rsruckig is checked against the official Ruckig
//! (`daemon/tests/ruckig_oracle.rs`, `daemon/tests/ruckig_min_duration.rs`).
//!
//! Two guards against rsruckig 3.0.1 defects found by that oracle (details in the oracle test):
//! - Its time-synchronized *velocity* interface (`VelocityThirdOrderStep2::time_none`) lacks upstream's
//!   |jerk| ≤ j_max check and returns profiles that jump in acceleration (in ~15 % of random stops). The
//!   protective stop therefore uses synchronization None: each joint stops in its own minimum time, which
//!   only needs the per-joint (step 1) solution that agrees with upstream, and is also the shortest stop for
//!   every joint.
//! - Its position step 2 (`time_acc0_acc1`, `time_none`) lacks the same check in four places; no random
//!   case has reached them, but every plan is checked anyway: a profile with a jerk beyond the limit is
//!   refused as [`TrajectoryError::JerkLimitExceeded`] instead of being commanded.

use std::fmt;

use rsruckig::error::{RuckigError, RuckigErrorHandler};
use rsruckig::input_parameter::{ControlInterface, DurationDiscretization, InputParameter, Synchronization};
use rsruckig::result::RuckigResult;
use rsruckig::ruckig::Ruckig;
use rsruckig::trajectory::Trajectory;
use rsruckig::util::DataArrayOrVec;
use serde::{Deserialize, Serialize};

use crate::config::ConfigKeyError;

/// `[ruckig]`: the limits Ruckig gets per joint (the projection's rows use the same values), SPEC defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuckigConfig {
    /// Velocity limit, rad/s (SPEC 1.5; hardware max 3).
    pub velocity_rad_s: f64,
    /// Acceleration limit a_max, rad/s² (SPEC 4; max 5).
    pub accel_rad_s2: f64,
    /// Jerk limit j_max, rad/s³ (SPEC 50).
    pub jerk_rad_s3: f64,
    /// The motors' velocity maximum, rad/s.
    pub hardware_velocity_max_rad_s: f64,
    /// The motors' acceleration maximum, rad/s².
    pub hardware_accel_max_rad_s2: f64,
    /// Protective stop deceleration [stop_accel_rad_s2]; `None` = a_max.
    pub stop_accel_rad_s2: Option<f64>,
    /// Protective stop jerk [stop_jerk_rad_s3]; `None` = 2·j_max.
    pub stop_jerk_rad_s3: Option<f64>,
}

impl Default for RuckigConfig {
    fn default() -> Self {
        RuckigConfig {
            velocity_rad_s: 1.5,
            accel_rad_s2: 4.0,
            jerk_rad_s3: 50.0,
            hardware_velocity_max_rad_s: 3.0,
            hardware_accel_max_rad_s2: 5.0,
            stop_accel_rad_s2: None,
            stop_jerk_rad_s3: None,
        }
    }
}

impl RuckigConfig {
    /// The protective stop's deceleration, rad/s².
    pub fn stop_accel(&self) -> f64 {
        self.stop_accel_rad_s2.unwrap_or(self.accel_rad_s2)
    }

    /// The protective stop's jerk, rad/s³.
    pub fn stop_jerk(&self) -> f64 {
        self.stop_jerk_rad_s3.unwrap_or(2.0 * self.jerk_rad_s3)
    }

    /// Checks every value; the error names the key (under `ruckig.`), the value and what is allowed.
    pub fn validate(&self) -> Result<(), ConfigKeyError> {
        let checks = [
            ("ruckig.hardware_velocity_max_rad_s", self.hardware_velocity_max_rad_s, f64::MAX),
            ("ruckig.hardware_accel_max_rad_s2", self.hardware_accel_max_rad_s2, f64::MAX),
            ("ruckig.velocity_rad_s", self.velocity_rad_s, self.hardware_velocity_max_rad_s),
            ("ruckig.accel_rad_s2", self.accel_rad_s2, self.hardware_accel_max_rad_s2),
            ("ruckig.jerk_rad_s3", self.jerk_rad_s3, f64::MAX),
            ("ruckig.stop_accel_rad_s2", self.stop_accel(), self.hardware_accel_max_rad_s2),
            ("ruckig.stop_jerk_rad_s3", self.stop_jerk(), f64::MAX),
        ];
        for (key, value, max) in checks {
            if !(value.is_finite() && value > 0.0 && value <= max) {
                let allowed =
                    if max == f64::MAX { "a finite number > 0".to_owned() } else { format!("> 0 and ≤ {max}") };
                return Err(ConfigKeyError::new(key, value, allowed));
            }
        }
        Ok(())
    }
}

/// Joints per arm (the PiPER's six; the gripper is not Ruckig's).
pub const ARM_JOINTS: usize = 6;

/// Position, velocity, acceleration of one arm's six joints.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct JointMotion {
    /// Joint angles, rad.
    pub q_rad: [f64; ARM_JOINTS],
    /// Joint velocities, rad/s.
    pub qd_rad_s: [f64; ARM_JOINTS],
    /// Joint accelerations, rad/s².
    pub qdd_rad_s2: [f64; ARM_JOINTS],
}

/// Why a [`ArmTrajectory::track`] or [`ArmTrajectory::stop`] produced no new state. On every error the
/// state is unchanged; the control loop answers with a protective stop (and, if `stop` itself fails,
/// repeats the last sent target), and the flight recorder keeps the input. Nothing is allocated on the way
/// to an error, except where rsruckig itself reports one through its error handler (`RuckigRefusedInput`,
/// and `Ruckig` codes −100, −102, −104, −110, −111): rsruckig `format!`s its message first (one `String`,
/// dropped at once). Our checks run before rsruckig, so inputs that reach it are ones it accepts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrajectoryError {
    /// A target or the current state held NaN or ±∞. `what` names the array (`target_q_rad`,
    /// `target_qd_rad_s`, `state.q_rad`, `state.qd_rad_s`, `state.qdd_rad_s2`), `joint` the index 0..6
    /// (J1 = 0). A non-finite state comes from `reset` (the projection's restart state).
    NonFiniteInput {
        /// Which input array.
        what: &'static str,
        /// Joint index, 0-based (J1 = 0).
        joint: usize,
    },
    /// `min_duration_s` was negative or not finite.
    InvalidMinDuration {
        /// The value passed.
        min_duration_s: f64,
    },
    /// `velocity_limit_rad_s` was not in (0, `ruckig.velocity_rad_s`].
    VelocityLimitOutOfRange {
        /// The value passed.
        velocity_limit_rad_s: f64,
        /// `ruckig.velocity_rad_s`, the most it may be.
        max_rad_s: f64,
    },
    /// rsruckig's own input validation refused the input. Our checks come first, so this means a case
    /// they do not cover: a bug to report with the flight recorder's input.
    RuckigRefusedInput,
    /// rsruckig returned a plan whose jerk on `joint` exceeds the limit (an rsruckig defect, see the module
    /// doc); nothing was commanded from it.
    JerkLimitExceeded {
        /// Joint index, 0-based (J1 = 0).
        joint: usize,
        /// The largest |jerk| in that joint's plan, rad/s³.
        jerk_rad_s3: f64,
        /// The limit it had, rad/s³.
        limit_rad_s3: f64,
    },
    /// rsruckig found no trajectory; `result_code` is Ruckig's `Result` value (e.g. −101 when the
    /// trajectory would be longer than Ruckig's 7600 s limit: a target absurdly far away), `name` its name.
    Ruckig {
        /// Ruckig's result code (negative).
        result_code: i32,
        /// The code's name in Ruckig (`ErrorTrajectoryDuration`, …).
        name: &'static str,
    },
}

impl fmt::Display for TrajectoryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TrajectoryError::NonFiniteInput { what, joint } => write!(
                f,
                "trajectory input {what}[{joint}] (J{}) is not a finite number; the tick's target or the \
                 projection's restart state is broken: protective stop, and report the flight recorder",
                joint + 1
            ),
            TrajectoryError::InvalidMinDuration { min_duration_s } => write!(
                f,
                "trajectory minimum duration {min_duration_s} s is not a finite number ≥ 0 \
                 (the executor's lookahead_s should be)"
            ),
            TrajectoryError::VelocityLimitOutOfRange { velocity_limit_rad_s, max_rad_s } => write!(
                f,
                "trajectory velocity limit {velocity_limit_rad_s} rad/s is not > 0 and ≤ \
                 ruckig.velocity_rad_s = {max_rad_s} rad/s (the park speed must not exceed it)"
            ),
            TrajectoryError::RuckigRefusedInput => write!(
                f,
                "rsruckig refused the trajectory input although hvla's checks passed: protective stop, \
                 and report the flight recorder's input"
            ),
            TrajectoryError::JerkLimitExceeded { joint, jerk_rad_s3, limit_rad_s3 } => write!(
                f,
                "rsruckig planned a jerk of {jerk_rad_s3} rad/s³ on J{} beyond its limit {limit_rad_s3} rad/s³ \
                 (an rsruckig defect; the plan was not used): protective stop, and report the flight recorder",
                joint + 1
            ),
            TrajectoryError::Ruckig { result_code, name } => write!(
                f,
                "rsruckig found no trajectory ({name}, code {result_code}): protective stop; \
                 a target thousands of radians away gives ErrorTrajectoryDuration"
            ),
        }
    }
}

impl std::error::Error for TrajectoryError {}

/// rsruckig's error handler for the control thread. rsruckig formats its message with `format!` before
/// any handler sees it (so every rsruckig error path allocates one `String`, dropped at once); this
/// handler adds nothing: no copy of the message, no logging. Validation errors become an `Err` with an
/// empty (non-allocating) message; calculation errors return `Ok` so rsruckig hands back its
/// `RuckigResult` code, which names the failure better than the text would.
#[derive(Debug, Default)]
struct ControlThreadErrors;

impl RuckigErrorHandler for ControlThreadErrors {
    fn handle_validation_error(_message: &str) -> Result<(), RuckigError> {
        Err(RuckigError::ValidationError(String::new()))
    }

    fn handle_calculator_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
}

/// Ruckig's result code and its name, for an error.
fn result_error(result: &RuckigResult) -> TrajectoryError {
    let (result_code, name) = match result {
        RuckigResult::Working => (0, "Working"),
        RuckigResult::Finished => (1, "Finished"),
        RuckigResult::Error => (-1, "Error"),
        RuckigResult::ErrorInvalidInput => (-100, "ErrorInvalidInput"),
        RuckigResult::ErrorTrajectoryDuration => (-101, "ErrorTrajectoryDuration"),
        RuckigResult::ErrorPositionalLimits => (-102, "ErrorPositionalLimits"),
        RuckigResult::ErrorZeroLimits => (-104, "ErrorZeroLimits"),
        RuckigResult::ErrorExecutionTimeCalculation => (-110, "ErrorExecutionTimeCalculation"),
        RuckigResult::ErrorSynchronizationCalculation => (-111, "ErrorSynchronizationCalculation"),
    };
    TrajectoryError::Ruckig { result_code, name }
}

/// The first non-finite entry of `values`, as an error naming `what`.
fn check_finite(what: &'static str, values: &[f64; ARM_JOINTS]) -> Result<(), TrajectoryError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(joint) => Err(TrajectoryError::NonFiniteInput { what, joint }),
        None => Ok(()),
    }
}

/// Refuses a plan whose jerk exceeds the input's limit on some joint (the guard rsruckig 3.0.1 lacks in a
/// few step-2 solutions, see the module doc). Phases of zero length carry no jerk and are skipped; the
/// relative slack covers rounding in Ruckig's own jerk (its `j_eps` is 1e-12 absolute).
fn check_jerk(trajectory: &Trajectory<ARM_JOINTS>, input: &InputParameter<ARM_JOINTS>) -> Result<(), TrajectoryError> {
    for (joint, profile) in trajectory.profiles[0].iter().enumerate() {
        let limit_rad_s3 = input.max_jerk[joint];
        let allowed = limit_rad_s3 * (1.0 + 1e-9) + 1e-9;
        let phases = profile.t.iter().zip(&profile.j);
        let brake = profile.brake.t.iter().zip(&profile.brake.j);
        let jerk_rad_s3 =
            phases.chain(brake).filter(|(t, _)| **t > 0.0).fold(0.0_f64, |m, (_, jerk)| m.max(jerk.abs()));
        if jerk_rad_s3 > allowed {
            return Err(TrajectoryError::JerkLimitExceeded { joint, jerk_rad_s3, limit_rad_s3 });
        }
    }
    Ok(())
}

/// The rsruckig state kept per arm: the generator (fixed 6-DoF storage) and its input and output.
/// Boxed because rsruckig's per-DoF profile storage makes it about 33 KB; it is allocated once in `new`.
struct Generator {
    otg: Ruckig<ARM_JOINTS, ControlThreadErrors>,
    input: InputParameter<ARM_JOINTS>,
    trajectory: Trajectory<ARM_JOINTS>,
}

/// One arm's Ruckig in joint space (SPEC section 5 step 1): its current state, the limits, and the last
/// planned trajectory. Start-up allocates it once ([`ArmTrajectory::new`]); after that no method allocates
/// on its normal path.
pub struct ArmTrajectory {
    generator: Box<Generator>,
    state: JointMotion,
    dt_s: f64,
    velocity_max_rad_s: f64,
    accel_rad_s2: f64,
    jerk_rad_s3: f64,
    stop_accel_rad_s2: f64,
    stop_jerk_rad_s3: f64,
    /// Whether `generator.trajectory` is a successful plan from `plan_start` (cleared by `reset` and by
    /// a failed plan).
    plan_valid: bool,
    /// The state the last successful plan started from.
    plan_start: JointMotion,
}

impl fmt::Debug for ArmTrajectory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // rsruckig's own Debug would print every profile of every joint; the limits and state say enough.
        f.debug_struct("ArmTrajectory")
            .field("state", &self.state)
            .field("dt_s", &self.dt_s)
            .field("velocity_max_rad_s", &self.velocity_max_rad_s)
            .field("accel_rad_s2", &self.accel_rad_s2)
            .field("jerk_rad_s3", &self.jerk_rad_s3)
            .field("stop_accel_rad_s2", &self.stop_accel_rad_s2)
            .field("stop_jerk_rad_s3", &self.stop_jerk_rad_s3)
            .field("planned_duration_s", &self.planned_duration_s())
            .finish()
    }
}

impl ArmTrajectory {
    /// Start-up only (may allocate). `dt_s` = the control period (0.005). The state starts at zero; the
    /// control loop sets it at enable with [`ArmTrajectory::reset`] to (q_meas, q̇_meas, 0).
    pub fn new(config: &RuckigConfig, dt_s: f64) -> Result<Self, ConfigKeyError> {
        config.validate()?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ConfigKeyError::new("control period dt_s", dt_s, "a finite number of seconds > 0"));
        }
        let mut input = InputParameter::<ARM_JOINTS>::new(None);
        input.synchronization = Synchronization::Time;
        input.duration_discretization = DurationDiscretization::Continuous;
        input.control_interface = ControlInterface::Position;
        // No position limits: they belong to the projection (SPEC section 5 step 1).
        input.max_position = None;
        input.min_position = None;
        let generator = Box::new(Generator { otg: Ruckig::new(None, dt_s), input, trajectory: Trajectory::new(None) });
        Ok(ArmTrajectory {
            generator,
            state: JointMotion::default(),
            dt_s,
            velocity_max_rad_s: config.velocity_rad_s,
            accel_rad_s2: config.accel_rad_s2,
            jerk_rad_s3: config.jerk_rad_s3,
            stop_accel_rad_s2: config.stop_accel(),
            stop_jerk_rad_s3: config.stop_jerk(),
            plan_valid: false,
            plan_start: JointMotion::default(),
        })
    }

    /// The current state (what the last call produced, or what `reset` set).
    pub fn state(&self) -> &JointMotion {
        &self.state
    }

    /// The control period this generator steps by, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The velocity limit `track` may be given at most (`ruckig.velocity_rad_s`), rad/s.
    pub fn velocity_max_rad_s(&self) -> f64 {
        self.velocity_max_rad_s
    }

    /// The protective stop's deceleration and jerk limits (rad/s², rad/s³).
    pub fn stop_limits(&self) -> (f64, f64) {
        (self.stop_accel_rad_s2, self.stop_jerk_rad_s3)
    }

    /// Overwrite the state (enable: (q_meas, q̇_meas, 0); after a projected tick: the projection's restart
    /// state). Not checked here: a non-finite value is refused by the next `track` or `stop`, by name.
    /// Allocation-free.
    pub fn reset(&mut self, state: &JointMotion) {
        self.state = *state;
        self.plan_valid = false;
    }

    /// One control period toward (`target_q_rad`, `target_qd_rad_s`, 0) with minimum duration
    /// `min_duration_s` (0 = none) and velocity limit `velocity_limit_rad_s` for every joint (≤ the
    /// config's `velocity_rad_s`; the park speed while parking). A target velocity beyond
    /// ±`velocity_limit_rad_s` is clamped to it: Ruckig refuses a target state outside its limits, and
    /// the limit is the one that must hold (a paused or parking reference only gets slower). A current
    /// velocity or acceleration beyond the limits (the projection's restart state may carry up to
    /// 1.2·a_max) is allowed: Ruckig brakes into the limits first. Returns the new state after dt and
    /// keeps it as the current one. Allocation-free.
    ///
    /// Ruckig's own behaviour, the same in the official release (see the fixture tests): the minimum
    /// duration can make a plan much longer than it, when some joint cannot reach its target in exactly the
    /// times just above it (a "blocked interval": fixture cases with T_la = 0.02 s and a 0.0199 s
    /// time-optimal plan give 0.44 s to 3.6 s); and holding a static target jitters by up to ~2.5e-6 rad
    /// (4e-4 rad/s), below the 0.001° CAN quantization.
    pub fn track(
        &mut self,
        target_q_rad: &[f64; ARM_JOINTS],
        target_qd_rad_s: &[f64; ARM_JOINTS],
        min_duration_s: f64,
        velocity_limit_rad_s: f64,
    ) -> Result<JointMotion, TrajectoryError> {
        self.plan(target_q_rad, target_qd_rad_s, min_duration_s, velocity_limit_rad_s)?;
        Ok(self.advance())
    }

    /// One control period of the protective stop: velocity interface, target velocity 0, acceleration 0,
    /// at the stop limits (`stop_accel_rad_s2`, `stop_jerk_rad_s3`), synchronization None: each joint
    /// stops in its own minimum time (shortest stop per joint; see the module doc for why not Time). Once
    /// at rest the state holds. Returns the new state after dt and keeps it. Allocation-free.
    pub fn stop(&mut self) -> Result<JointMotion, TrajectoryError> {
        self.plan_stop()?;
        Ok(self.advance())
    }

    /// Plans what `track` would, from the current state, without advancing it; returns the trajectory's
    /// duration, s. For tests and diagnostics ([`ArmTrajectory::sample`] reads the plan). Allocation-free.
    pub fn plan(
        &mut self,
        target_q_rad: &[f64; ARM_JOINTS],
        target_qd_rad_s: &[f64; ARM_JOINTS],
        min_duration_s: f64,
        velocity_limit_rad_s: f64,
    ) -> Result<f64, TrajectoryError> {
        self.plan_valid = false;
        check_finite("target_q_rad", target_q_rad)?;
        check_finite("target_qd_rad_s", target_qd_rad_s)?;
        self.check_state()?;
        if !(min_duration_s.is_finite() && min_duration_s >= 0.0) {
            return Err(TrajectoryError::InvalidMinDuration { min_duration_s });
        }
        if !(velocity_limit_rad_s.is_finite()
            && velocity_limit_rad_s > 0.0
            && velocity_limit_rad_s <= self.velocity_max_rad_s)
        {
            return Err(TrajectoryError::VelocityLimitOutOfRange {
                velocity_limit_rad_s,
                max_rad_s: self.velocity_max_rad_s,
            });
        }
        let input = &mut self.generator.input;
        input.control_interface = ControlInterface::Position;
        input.synchronization = Synchronization::Time;
        // Zero means "no minimum": Ruckig's own default, rather than a 0 s candidate in its synchronization.
        input.minimum_duration = if min_duration_s > 0.0 { Some(min_duration_s) } else { None };
        for j in 0..ARM_JOINTS {
            input.target_position[j] = target_q_rad[j];
            input.target_velocity[j] = target_qd_rad_s[j].clamp(-velocity_limit_rad_s, velocity_limit_rad_s);
            input.target_acceleration[j] = 0.0;
            input.max_velocity[j] = velocity_limit_rad_s;
            input.max_acceleration[j] = self.accel_rad_s2;
            input.max_jerk[j] = self.jerk_rad_s3;
        }
        self.calculate()
    }

    /// Plans what `stop` would, from the current state, without advancing it; returns the stop's
    /// duration, s. For tests and diagnostics. Allocation-free.
    pub fn plan_stop(&mut self) -> Result<f64, TrajectoryError> {
        self.plan_valid = false;
        self.check_state()?;
        let input = &mut self.generator.input;
        input.control_interface = ControlInterface::Velocity;
        input.synchronization = Synchronization::None;
        input.minimum_duration = None;
        for j in 0..ARM_JOINTS {
            // The velocity interface ignores the target position and the velocity limit; both are set so
            // the input stays meaningful in a dump.
            input.target_position[j] = self.state.q_rad[j];
            input.target_velocity[j] = 0.0;
            input.target_acceleration[j] = 0.0;
            input.max_velocity[j] = self.velocity_max_rad_s;
            input.max_acceleration[j] = self.stop_accel_rad_s2;
            input.max_jerk[j] = self.stop_jerk_rad_s3;
        }
        self.calculate()
    }

    /// The duration of the last successful plan (`track`, `stop`, `plan`, `plan_stop`), s; `None` after
    /// `reset` or a failed plan.
    pub fn planned_duration_s(&self) -> Option<f64> {
        self.plan_valid.then(|| self.generator.trajectory.get_duration())
    }

    /// The last successful plan's state `t_s` seconds after the state it started from (beyond its duration
    /// Ruckig continues at the target velocity, acceleration 0); `None` after `reset` or a failed plan.
    /// Allocation-free.
    pub fn sample(&self, t_s: f64) -> Option<JointMotion> {
        self.plan_valid.then(|| self.sample_plan(t_s))
    }

    /// The state the last successful plan started from; `None` after `reset` or a failed plan.
    pub fn plan_start(&self) -> Option<&JointMotion> {
        self.plan_valid.then_some(&self.plan_start)
    }

    fn check_state(&self) -> Result<(), TrajectoryError> {
        check_finite("state.q_rad", &self.state.q_rad)?;
        check_finite("state.qd_rad_s", &self.state.qd_rad_s)?;
        check_finite("state.qdd_rad_s2", &self.state.qdd_rad_s2)
    }

    /// Runs rsruckig on `generator.input` (targets and limits already set) from the current state.
    fn calculate(&mut self) -> Result<f64, TrajectoryError> {
        let generator = &mut *self.generator;
        for j in 0..ARM_JOINTS {
            generator.input.current_position[j] = self.state.q_rad[j];
            generator.input.current_velocity[j] = self.state.qd_rad_s[j];
            generator.input.current_acceleration[j] = self.state.qdd_rad_s2[j];
        }
        match generator.otg.calculate(&generator.input, &mut generator.trajectory) {
            Ok(RuckigResult::Working) => {
                check_jerk(&generator.trajectory, &generator.input)?;
                self.plan_valid = true;
                self.plan_start = self.state;
                Ok(generator.trajectory.get_duration())
            }
            Ok(other) => Err(result_error(&other)),
            Err(_) => Err(TrajectoryError::RuckigRefusedInput),
        }
    }

    /// Moves the state one period along the plan just made and returns it.
    fn advance(&mut self) -> JointMotion {
        self.state = self.sample_plan(self.dt_s);
        self.state
    }

    fn sample_plan(&self, t_s: f64) -> JointMotion {
        let mut q = DataArrayOrVec::<f64, ARM_JOINTS>::Stack([0.0; ARM_JOINTS]);
        let mut qd = DataArrayOrVec::<f64, ARM_JOINTS>::Stack([0.0; ARM_JOINTS]);
        let mut qdd = DataArrayOrVec::<f64, ARM_JOINTS>::Stack([0.0; ARM_JOINTS]);
        let mut section = None;
        self.generator.trajectory.at_time(
            t_s,
            &mut Some(&mut q),
            &mut Some(&mut qd),
            &mut Some(&mut qdd),
            &mut None,
            &mut section,
        );
        let mut motion = JointMotion::default();
        for j in 0..ARM_JOINTS {
            motion.q_rad[j] = q[j];
            motion.qd_rad_s[j] = qd[j];
            motion.qdd_rad_s2[j] = qdd[j];
        }
        motion
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT_S: f64 = 0.005;
    const LOOKAHEAD_S: f64 = 0.02;
    const PARK_SPEED_RAD_S: f64 = 0.3;

    fn arm() -> ArmTrajectory {
        ArmTrajectory::new(&RuckigConfig::default(), DT_S).expect("the SPEC defaults are valid")
    }

    fn moving_state() -> JointMotion {
        JointMotion {
            q_rad: [0.1, -0.4, 0.9, 0.0, 1.2, -2.0],
            qd_rad_s: [1.5, -1.2, 0.8, 0.0, 0.5, -1.5],
            qdd_rad_s2: [4.0, -2.0, 0.0, 1.0, -4.8, 3.0],
        }
    }

    fn max_abs(values: &[f64; ARM_JOINTS]) -> f64 {
        values.iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    #[test]
    fn target_velocity_beyond_the_limit_is_clamped_to_it() {
        let mut a = arm();
        let mut b = arm();
        // Inside the limits (v0 + a0²/(2j) ≤ v), so no overshoot is inevitable from the start.
        let start = JointMotion {
            q_rad: [0.1, -0.4, 0.9, 0.0, 1.2, -2.0],
            qd_rad_s: [1.2, -1.0, 0.8, 0.0, 0.5, -1.4],
            qdd_rad_s2: [0.5, -0.5, 0.0, 0.2, -0.3, 0.0],
        };
        a.reset(&start);
        b.reset(&start);
        let target_q = [1.0, -1.0, 1.5, 0.3, 1.0, -2.5];
        let too_fast = [5.0, -5.0, 1.6, -1.6, 0.2, f64::MAX];
        let clamped = [1.5, -1.5, 1.5, -1.5, 0.2, 1.5];
        let da = a.plan(&target_q, &too_fast, LOOKAHEAD_S, 1.5).expect("a clamped target plans");
        let db = b.plan(&target_q, &clamped, LOOKAHEAD_S, 1.5).expect("the same target within limits plans");
        assert_eq!(da, db, "the clamped target is the one Ruckig got");
        for t_s in [DT_S, 0.5 * da, da, da + 0.1] {
            assert_eq!(a.sample(t_s), b.sample(t_s), "at {t_s} s");
        }
        // The end state moves at the clamped velocity, and a run of ticks never exceeds the limit.
        let end = a.sample(da).expect("planned");
        assert!((end.qd_rad_s[0] - 1.5).abs() < 1e-12 && (end.qd_rad_s[1] + 1.5).abs() < 1e-12, "{end:?}");
        let mut target_q = target_q;
        for _ in 0..400 {
            for j in 0..ARM_JOINTS {
                target_q[j] += clamped[j] * DT_S;
            }
            let s = a.track(&target_q, &too_fast, LOOKAHEAD_S, 1.5).expect("tracking a too-fast target");
            assert!(max_abs(&s.qd_rad_s) <= 1.5 + 1e-9, "velocity {:?}", s.qd_rad_s);
        }
    }

    #[test]
    fn parking_velocity_limit_is_respected_from_rest_and_after_braking() {
        // From rest: never above the park speed, and the park pose is reached.
        let mut a = arm();
        a.reset(&JointMotion { q_rad: [1.0, 2.0, -1.5, 0.5, -1.0, 2.5], ..JointMotion::default() });
        let park = [0.0; ARM_JOINTS];
        let mut reached = None;
        for tick in 0..3000 {
            let s = a.track(&park, &[0.0; ARM_JOINTS], LOOKAHEAD_S, PARK_SPEED_RAD_S).expect("parking");
            assert!(max_abs(&s.qd_rad_s) <= PARK_SPEED_RAD_S + 1e-12, "tick {tick}: {:?}", s.qd_rad_s);
            if reached.is_none() && max_abs(&s.q_rad) < 1e-4 {
                reached = Some(tick);
            }
        }
        // 2.5 rad at 0.3 rad/s is 8.3 s plus the ramps (well inside the SPEC's 0.02 rad park tolerance).
        let tick = reached.expect("the park pose is reached");
        assert!((1650..1750).contains(&tick), "reached after {tick} ticks");

        // From 1.5 rad/s: Ruckig brakes into the lowered limit first (never faster than it started), then stays.
        let mut b = arm();
        let start = moving_state();
        b.reset(&start);
        let mut peak = max_abs(&start.qd_rad_s);
        for tick in 0..2000 {
            let s = b.track(&park, &[0.0; ARM_JOINTS], LOOKAHEAD_S, PARK_SPEED_RAD_S).expect("parking");
            let speed = max_abs(&s.qd_rad_s);
            // The 1.2·a_max start acceleration may raise a joint's speed briefly, never past v + a0²/(2j).
            assert!(speed <= 1.5 + 4.8 * 4.8 / (2.0 * 50.0) + 1e-9, "tick {tick}: {speed}");
            if tick as f64 * DT_S > 0.6 {
                assert!(speed <= PARK_SPEED_RAD_S + 1e-12, "tick {tick}: {speed} after braking");
            }
            peak = peak.max(speed);
        }
        assert!(max_abs(&b.state().q_rad) < 1e-5, "parked: {:?}", b.state());
        assert!(peak < 1.8, "peak {peak}");
    }

    #[test]
    fn stop_reaches_zero_velocity_within_the_stop_jerk_and_holds() {
        let mut a = arm();
        let (stop_accel, stop_jerk) = a.stop_limits();
        assert_eq!((stop_accel, stop_jerk), (4.0, 100.0), "SPEC: a_max and 2·j_max");
        let start = moving_state();
        a.reset(&start);
        let duration = a.plan_stop().expect("a stop plans");
        let mut prev = start;
        let mut at_rest = None;
        for tick in 1..=200 {
            let s = a.stop().expect("stopping");
            for j in 0..ARM_JOINTS {
                // Jerk is piecewise constant within a tick, so the mean over one tick is bounded by the limit.
                let jerk = (s.qdd_rad_s2[j] - prev.qdd_rad_s2[j]) / DT_S;
                assert!(jerk.abs() <= stop_jerk * (1.0 + 1e-9), "tick {tick} joint {j}: jerk {jerk}");
                // Never harder than the stop deceleration once the start acceleration (4.8 > 4) is shed.
                assert!(s.qdd_rad_s2[j].abs() <= 4.8 + 1e-9, "tick {tick} joint {j}: {}", s.qdd_rad_s2[j]);
            }
            // At rest to rounding at the planned end (1e-17 rad/s, 1e-7 rad/s² left from re-planning each tick),
            // exactly 0 a few ticks later.
            if let Some(rest_tick) = at_rest {
                assert!(max_abs(&s.qd_rad_s) < 1e-12, "tick {tick}: still moving {:?}", s.qd_rad_s);
                for j in 0..ARM_JOINTS {
                    let drift = (s.q_rad[j] - prev.q_rad[j]).abs();
                    assert!(drift < 1e-14, "tick {tick} (rest at {rest_tick}) joint {j}: the held pose drifts {drift}");
                }
            } else if max_abs(&s.qd_rad_s) < 1e-12 && max_abs(&s.qdd_rad_s2) < 1e-6 {
                at_rest = Some(tick);
            }
            prev = s;
        }
        let rest_tick = at_rest.expect("the stop reaches rest");
        assert_eq!(rest_tick, (duration / DT_S).round() as usize, "rest at the planned end, {duration} s");
        assert_eq!(prev.qd_rad_s, [0.0; ARM_JOINTS], "exactly at rest after 200 ticks");
    }

    #[test]
    fn non_finite_input_is_refused_by_name_and_the_state_is_kept() {
        let mut a = arm();
        let start = moving_state();
        a.reset(&start);
        let ok_q = start.q_rad;
        let ok_qd = [0.0; ARM_JOINTS];
        let mut bad_q = ok_q;
        bad_q[2] = f64::NAN;
        assert_eq!(
            a.track(&bad_q, &ok_qd, LOOKAHEAD_S, 1.5),
            Err(TrajectoryError::NonFiniteInput { what: "target_q_rad", joint: 2 })
        );
        let mut bad_qd = ok_qd;
        bad_qd[5] = f64::INFINITY;
        assert_eq!(
            a.track(&ok_q, &bad_qd, LOOKAHEAD_S, 1.5),
            Err(TrajectoryError::NonFiniteInput { what: "target_qd_rad_s", joint: 5 })
        );
        assert!(matches!(
            a.track(&ok_q, &ok_qd, f64::NAN, 1.5),
            Err(TrajectoryError::InvalidMinDuration { min_duration_s }) if min_duration_s.is_nan()
        ));
        assert_eq!(a.state(), &start, "refused input leaves the state");
        assert_eq!(a.planned_duration_s(), None, "and no plan to sample");

        // A broken restart state (from `reset`) is refused by the next track and stop, by name.
        let mut broken = start;
        broken.qdd_rad_s2[0] = f64::NAN;
        a.reset(&broken);
        let err = a.track(&ok_q, &ok_qd, LOOKAHEAD_S, 1.5).expect_err("NaN state");
        assert_eq!(err, TrajectoryError::NonFiniteInput { what: "state.qdd_rad_s2", joint: 0 });
        assert_eq!(a.stop(), Err(err));
        let text = err.to_string();
        assert!(text.contains("state.qdd_rad_s2[0] (J1)") && text.contains("protective stop"), "{text}");
        assert_eq!(a.state().q_rad, broken.q_rad);
    }

    #[test]
    fn arguments_out_of_range_are_named_errors() {
        let mut a = arm();
        let q = [0.0; ARM_JOINTS];
        assert_eq!(a.track(&q, &q, -0.02, 1.5), Err(TrajectoryError::InvalidMinDuration { min_duration_s: -0.02 }));
        for limit in [0.0, -0.3, 1.5 + 1e-9, f64::NAN] {
            match a.track(&q, &q, LOOKAHEAD_S, limit) {
                Err(TrajectoryError::VelocityLimitOutOfRange { max_rad_s, .. }) => assert_eq!(max_rad_s, 1.5),
                other => panic!("limit {limit}: {other:?}"),
            }
        }
        // A target absurdly far away: Ruckig's 7600 s duration limit, its own code and name.
        let start = moving_state();
        a.reset(&start);
        let far = [2.0e4; ARM_JOINTS];
        assert_eq!(
            a.track(&far, &q, LOOKAHEAD_S, 1.5),
            Err(TrajectoryError::Ruckig { result_code: -101, name: "ErrorTrajectoryDuration" })
        );
        assert_eq!(a.state(), &start);
        assert!(a.sample(DT_S).is_none(), "a failed plan is not sampled");
    }

    #[test]
    fn new_refuses_a_bad_config_or_period() {
        let bad = RuckigConfig { velocity_rad_s: 3.5, ..RuckigConfig::default() };
        assert_eq!(ArmTrajectory::new(&bad, DT_S).expect_err("above the hardware").key, "ruckig.velocity_rad_s");
        for dt in [0.0, -0.005, f64::NAN] {
            let err = ArmTrajectory::new(&RuckigConfig::default(), dt).expect_err("bad period");
            assert!(err.key.contains("dt_s"), "{err}");
        }
    }

    #[test]
    fn minimum_duration_binds_for_small_steps_and_rest_holds() {
        let mut a = arm();
        let start = JointMotion { q_rad: [0.3; ARM_JOINTS], ..JointMotion::default() };
        a.reset(&start);
        // At rest on the target: a motionless trajectory of exactly the minimum duration, the pose held.
        let d = a.plan(&start.q_rad, &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5).expect("hold");
        assert_eq!(d, LOOKAHEAD_S);
        let s = a.track(&start.q_rad, &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5).expect("hold");
        assert_eq!(s, start);
        // A tiny step: time-optimal is far below T_la, so T_la sets the duration.
        let mut target = start.q_rad;
        target[1] += 1e-5;
        let natural = a.plan(&target, &[0.0; ARM_JOINTS], 0.0, 1.5).expect("plans");
        assert!(natural < LOOKAHEAD_S, "{natural}");
        let d = a.plan(&target, &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5).expect("plans");
        assert!((d - LOOKAHEAD_S).abs() < 1e-12, "{d}");
        assert_eq!(a.plan_start(), Some(&start));
        let end = a.sample(d).expect("planned");
        assert!((end.q_rad[1] - target[1]).abs() < 1e-12);
    }

    #[test]
    fn holding_a_static_target_jitters_below_the_can_quantization() {
        // Official Ruckig does the same (tools' closed loop, bit for bit to 7 digits): once the remaining
        // distance is ~1e-13 rad, its minimum-duration profile for it steps out by up to ~2.5e-6 rad and comes
        // back. Below the 0.001° (1.75e-5 rad) CAN quantization, within every limit; documented, not hidden.
        let mut a = arm();
        let target = [0.2, -1.0, 0.7, 1.9, -0.3, 0.0];
        let mut start = JointMotion { q_rad: target, ..JointMotion::default() };
        start.q_rad[5] += 0.01;
        start.q_rad[0] -= 0.03;
        a.reset(&start);
        let (mut worst_q, mut worst_qd) = (0.0_f64, 0.0_f64);
        let mut prev = start;
        for tick in 0..4000 {
            let s = a.track(&target, &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5).expect("holding");
            for j in 0..ARM_JOINTS {
                let jerk = (s.qdd_rad_s2[j] - prev.qdd_rad_s2[j]) / DT_S;
                assert!(jerk.abs() <= 50.0 * (1.0 + 1e-9), "tick {tick}: jerk {jerk}");
                if tick > 400 {
                    worst_q = worst_q.max((s.q_rad[j] - target[j]).abs());
                    worst_qd = worst_qd.max(s.qd_rad_s[j].abs());
                }
            }
            prev = s;
        }
        assert!(worst_q < 1e-5 && worst_qd < 2e-3, "hold jitter {worst_q} rad, {worst_qd} rad/s");
    }

    #[test]
    fn a_plan_beyond_the_jerk_limit_is_refused() {
        // rsruckig 3.0.1 can return such a plan (module doc); simulate it by corrupting a good one.
        let mut a = arm();
        a.reset(&moving_state());
        a.plan(&[0.5; ARM_JOINTS], &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5).expect("plans");
        assert_eq!(check_jerk(&a.generator.trajectory, &a.generator.input), Ok(()), "a real plan passes");
        let profile = &mut a.generator.trajectory.profiles[0][3];
        let phase = profile.t.iter().position(|t| *t > 0.0).expect("joint 3 moves");
        profile.j[phase] = 1261.6;
        assert_eq!(
            check_jerk(&a.generator.trajectory, &a.generator.input),
            Err(TrajectoryError::JerkLimitExceeded { joint: 3, jerk_rad_s3: 1261.6, limit_rad_s3: 50.0 })
        );
        // A zero-length phase carries no jerk, whatever its value.
        let profile = &mut a.generator.trajectory.profiles[0][3];
        profile.j[phase] = 0.0;
        if let Some(idle) = profile.t.iter().position(|t| *t == 0.0) {
            profile.j[idle] = 1e6;
        }
        assert_eq!(check_jerk(&a.generator.trajectory, &a.generator.input), Ok(()));
        let text = TrajectoryError::JerkLimitExceeded { joint: 3, jerk_rad_s3: 1261.6, limit_rad_s3: 50.0 }.to_string();
        assert!(text.contains("J4") && text.contains("protective stop"), "{text}");
    }

    #[test]
    fn debug_shows_the_limits_not_rsruckig_internals() {
        let text = format!("{:?}", arm());
        assert!(text.contains("velocity_max_rad_s: 1.5") && text.contains("stop_jerk_rad_s3: 100.0"), "{text}");
        assert!(text.len() < 1000, "{} characters", text.len());
    }
}

/// Distance travelled (along +v) while going from velocity `v0` and acceleration `a0` to velocity `vt ≥ v0` and
/// acceleration 0 as fast as the limits allow (jerk ±`jerk`, |acceleration| ≤ `accel`): the run-up a target
/// velocity needs. `a0` is clamped into [0, accel]: a negative one only lengthens the run-up, and leaving it out
/// keeps the estimate on the short side (the cap below then errs towards leaving the target alone).
fn run_up_m(v0: f64, a0: f64, vt: f64, accel: f64, jerk: f64) -> f64 {
    let a0 = a0.clamp(0.0, accel);
    let dv = vt - v0;
    // The velocity the acceleration already "carries" while it ramps down to 0.
    let carried = a0 * a0 / (2.0 * jerk);
    if dv <= carried {
        // Reaching vt without overshooting its velocity is impossible anyway; treat it as reachable now.
        return 0.0;
    }
    // Peak acceleration of the triangular profile, capped by `accel` (then a plateau).
    let a_peak = ((2.0 * jerk * dv + a0 * a0) / 2.0).sqrt().min(accel);
    let t1 = (a_peak - a0) / jerk;
    let v1 = v0 + a0 * t1 + 0.5 * jerk * t1 * t1;
    let d1 = v0 * t1 + 0.5 * a0 * t1 * t1 + jerk * t1 * t1 * t1 / 6.0;
    let t3 = a_peak / jerk;
    let t2 = ((vt - v1 - a_peak * a_peak / (2.0 * jerk)) / a_peak).max(0.0);
    let d2 = v1 * t2 + 0.5 * a_peak * t2 * t2;
    let v2 = v1 + a_peak * t2;
    let d3 = v2 * t3 + 0.5 * a_peak * t3 * t3 - jerk * t3 * t3 * t3 / 6.0;
    d1 + d2 + d3
}

/// The target velocity Ruckig can actually meet at the target position: per joint, the largest |v| ≤ |v_t| (same
/// sign) whose jerk- and acceleration-limited run-up from the current state fits in the gap to the target.
///
/// Why: Ruckig is time-optimal from state to state. A reference that accelerates faster than the limits (a chunk
/// starting at speed, a steep blend) puts the target a few mm ahead at a speed that cannot be reached over those
/// mm; the time-optimal way there is to back up first and take a run-up, so the arm would start by moving *away*
/// from where the policy wants it. With the target velocity capped to what the gap allows, Ruckig accelerates
/// toward the reference and catches up instead. When the run-up fits (steady tracking, decelerating) v_t is
/// returned unchanged. Allocation-free: a fixed 24-step bisection per joint that needs it.
pub fn reachable_target_velocity(
    state: &JointMotion,
    target_q_rad: &[f64; ARM_JOINTS],
    target_qd_rad_s: &[f64; ARM_JOINTS],
    accel_rad_s2: f64,
    jerk_rad_s3: f64,
) -> [f64; ARM_JOINTS] {
    std::array::from_fn(|j| {
        let vt = target_qd_rad_s[j];
        if vt == 0.0 || !vt.is_finite() {
            return vt;
        }
        // Work along +v_t.
        let sign = vt.signum();
        let (v0, a0, vt_abs) = (state.qd_rad_s[j] * sign, state.qdd_rad_s2[j] * sign, vt.abs());
        let gap = (target_q_rad[j] - state.q_rad[j]) * sign;
        let fits = |v: f64| run_up_m(v0, a0, v, accel_rad_s2, jerk_rad_s3) <= gap.max(0.0);
        if vt_abs <= v0 || fits(vt_abs) {
            return vt;
        }
        // The largest reachable speed in [lo, |v_t|]; lo = the current speed along v_t (or 0), which needs no run-up.
        let (mut lo, mut hi) = (v0.max(0.0), vt_abs);
        if !fits(lo) {
            return sign * lo;
        }
        for _ in 0..24 {
            let mid = 0.5 * (lo + hi);
            if fits(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        sign * lo
    })
}

#[cfg(test)]
mod reachable_tests {
    use super::*;

    #[test]
    fn the_cap_only_acts_when_the_run_up_does_not_fit() {
        let at_rest = JointMotion::default();
        let target = [0.0028, 0.0, -0.5, 0.0, 0.0, 0.0];
        let v = reachable_target_velocity(&at_rest, &target, &[0.28, 0.0, 0.5, 0.0, 0.0, 0.0], 4.0, 50.0);
        // From rest, jerk-limited only: d = Δv^1.5/√j → Δv = (d·√j)^(2/3) = (0.0028·√50)^(2/3).
        let expected = (0.0028f64 * 50f64.sqrt()).powf(2.0 / 3.0);
        assert!((v[0] - expected).abs() < 1e-6, "{v:?} vs {expected}");
        assert!((run_up_m(0.0, 0.0, v[0], 4.0, 50.0) - 0.0028).abs() < 1e-6);
        // A target behind the arm: no run-up toward it, so its velocity must vanish from rest.
        assert_eq!(v[2], 0.0);
        // Steady tracking at 1.4 rad/s, target T_la = 0.02 s ahead at the same speed: untouched.
        let moving = JointMotion { qd_rad_s: [1.4, 0.0, 0.0, 0.0, 0.0, 0.0], ..JointMotion::default() };
        let v = reachable_target_velocity(
            &moving,
            &[0.028, 0.0, 0.0, 0.0, 0.0, 0.0],
            &[1.4, 0.0, 0.0, 0.0, 0.0, 0.0],
            4.0,
            50.0,
        );
        assert_eq!(v[0], 1.4);
        // Decelerating is never capped.
        let v = reachable_target_velocity(
            &moving,
            &[0.001, 0.0, 0.0, 0.0, 0.0, 0.0],
            &[0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
            4.0,
            50.0,
        );
        assert_eq!(v[0], 0.5);
    }

    #[test]
    fn the_run_up_matches_a_numerical_integration() {
        // Integrate the same three-phase profile finely and compare.
        for &(v0, a0, vt) in &[(0.0, 0.0, 1.0), (0.3, 2.0, 1.2), (-0.2, 0.0, 0.5), (0.0, 0.0, 0.05)] {
            let (a_max, j_max) = (4.0, 50.0);
            let (mut v, mut a, mut d, dt) = (v0, f64::max(a0, 0.0), 0.0, 1e-6);
            // Ramp up, hold, ramp down when the remaining ramp-down would reach vt.
            while v + a * a / (2.0 * j_max) < vt {
                a = (a + j_max * dt).min(a_max);
                v += a * dt;
                d += v * dt;
            }
            while a > 0.0 {
                a = (a - j_max * dt).max(0.0);
                v += a * dt;
                d += v * dt;
            }
            let analytic = run_up_m(v0, a0, vt, a_max, j_max);
            assert!((analytic - d).abs() < 2e-4, "{v0} {a0} {vt}: {analytic} vs {d}");
        }
    }
}
