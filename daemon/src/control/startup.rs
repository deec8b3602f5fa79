//! Start-up of the control loop (allocation allowed): the firmware and limit queries, the arm models, the QP, the executor, Ruckig — everything the first tick needs.

#![allow(non_snake_case)] // frame names: world_T_base, base_T_ee, cam_T_base

use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use hvla_drivers::arm::{EnableConfig, QueryConfig, QueryResults, StartupQueries, Step, hard_limits};
use hvla_drivers::protocol::FirmwareProfile;
use hvla_policy::frames::StateSampleSender;
use hvla_policy::handoff::ChunkConsumer;
use hvla_safety::collision::{CandidateBuffer, CollisionConfig, CollisionScene};
use hvla_safety::kinematics::{ArmModel, ArmSide, ZeroVariant};
use hvla_safety::projection::{ProjectionConfig, ProjectionOutput, Projector};
use hvla_safety::supervisor::{EnableReport, Motion, Supervisor, SupervisorConfig, SupervisorInput};
use nalgebra::Isometry3;

use super::arm_io::ArmIo;
use super::gripper::{GripperSettings, GripperState};
use super::pacer::Pacer;
use super::{
    ArmGate, CANDIDATES, ControlLoop, InferenceRequests, JOINTS, LoopCounters, LoopSettings, SharedFlags, TickRecord,
};
use crate::executor::{Executor, ExecutorConfig};
use crate::trajectory::{ArmTrajectory, RuckigConfig};

/// The gripper section, resolved (SPEC section 5 "Gripper").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperPlan {
    pub threshold: f64,
    /// `None`: the arm's max stroke from 0x47E.
    pub open_m: Option<f64>,
    pub close_effort_n_m: f64,
    pub max_effort_n_m: f64,
    pub min_dwell_s: f64,
}

/// Everything the loop is built from (the daemon's config, resolved).
#[derive(Clone, Debug)]
pub struct LoopConfig {
    pub tick_hz: f64,
    pub supervisor: SupervisorConfig,
    pub projection: ProjectionConfig,
    pub collision: CollisionConfig,
    pub executor: ExecutorConfig,
    pub ruckig: RuckigConfig,
    pub enable: EnableConfig,
    pub gripper: GripperPlan,
    pub world_T_base: [Isometry3<f64>; 2],
    pub queries: QueryConfig,
    /// The limit tolerance between firmware and asset (SPEC: 1°), rad.
    pub limits_tolerance_rad: f64,
    /// 0x151 speed while streaming targets (MOVE J), %.
    pub stream_speed_pct: u8,
    /// The `firmware_profile` offsets, `[left, right]` (`hvla commission`).
    pub commissioning: [Option<hvla_safety::supervisor::CommissioningProfile>; 2],
}

impl LoopConfig {
    /// The loop's settings from the daemon config.
    pub fn from_config(config: &crate::config::Config) -> LoopConfig {
        let g = &config.gripper;
        LoopConfig {
            tick_hz: f64::from(config.control.tick_hz),
            supervisor: config.supervisor.clone(),
            projection: config.projection.clone(),
            collision: config.collision.clone(),
            executor: config.executor.clone(),
            ruckig: config.ruckig.clone(),
            enable: config.enable.to_driver(g.close_effort_n_m.min(g.max_effort_n_m)),
            gripper: GripperPlan {
                threshold: g.threshold,
                open_m: g.open_m,
                close_effort_n_m: g.close_effort_n_m,
                max_effort_n_m: g.max_effort_n_m,
                min_dwell_s: g.min_dwell_s,
            },
            world_T_base: config.workcell().world_T_base,
            queries: Default::default(),
            limits_tolerance_rad: config.supervisor.startup.limits_tolerance_rad,
            stream_speed_pct: config.control.stream_speed_pct,
            commissioning: config.commissioning_profiles(),
        }
    }
}

/// What the start-up queries learned per arm, and what was built from it.
#[derive(Clone, Debug)]
pub struct ArmFacts {
    pub results: QueryResults,
    /// Asset ∩ firmware, firmware coordinates, rad.
    pub hard_limits: [(f64, f64); 6],
    pub zero_variant: ZeroVariant,
}

/// Why the loop could not start; each says what to do.
#[derive(Debug)]
pub enum StartupError {
    /// An arm did not answer the start-up queries.
    NoAnswer { arm: &'static str, detail: String },
    /// The firmware limits are unusable.
    Limits { arm: &'static str, detail: String },
    /// The two arms run firmware on different sides of S-V1.6-3 (the joint zeros differ).
    MixedZeroVariants { left: String, right: String },
    /// The arm model (URDF) did not load.
    Model { detail: String },
    /// A config section is invalid.
    Config { detail: String },
    /// The collision scene has more pairs than the loop's candidate buffer.
    TooManyPairs { pairs: usize, capacity: usize },
}

impl fmt::Display for StartupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StartupError::NoAnswer { arm, detail } => write!(f, "{arm} arm: {detail}"),
            StartupError::Limits { arm, detail } => write!(f, "{arm} arm: {detail}"),
            StartupError::MixedZeroVariants { left, right } => write!(
                f,
                "the arms run firmware {left} (left) and {right} (right), on different sides of S-V1.6-3 (different \
                 J2/J3 zeros); update both to the same firmware line"
            ),
            StartupError::Model { detail } => write!(f, "the arm model did not load: {detail}"),
            StartupError::Config { detail } => write!(f, "{detail}"),
            StartupError::TooManyPairs { pairs, capacity } => write!(
                f,
                "the collision scene has {pairs} pairs; the control loop holds {capacity}. Add exclusions or fewer \
                 obstacles under [collision]"
            ),
        }
    }
}

impl std::error::Error for StartupError {}

const ARM_NAMES: [&str; 2] = ["left", "right"];

/// Runs the start-up queries (firmware version, joint limits, accelerations, gripper parameters) on both arms,
/// one period at a time on `pacer`, until both answered or one timed out.
pub fn query_arms(
    arms: &mut [ArmIo; 2],
    pacer: &mut dyn Pacer,
    config: &LoopConfig,
) -> Result<[QueryResults; 2], StartupError> {
    let period = Duration::from_secs_f64(1.0 / config.tick_hz);
    let mut queries = [StartupQueries::new(config.queries), StartupQueries::new(config.queries)];
    let mut results: [Option<QueryResults>; 2] = [None, None];
    let mut deadline = pacer.now();
    loop {
        let now = pacer.now();
        for (i, arm) in arms.iter_mut().enumerate() {
            arm.drain();
            if results[i].is_some() {
                continue;
            }
            match queries[i].step(now, &arm.feedback, &mut arm.batch) {
                Ok(Step::Pending) => {}
                Ok(Step::Done(r)) => {
                    // The codec units follow the firmware from here on.
                    arm.profile = FirmwareProfile::for_version(r.firmware);
                    results[i] = Some(r);
                }
                Ok(Step::Failed(timeout)) => {
                    return Err(StartupError::NoAnswer { arm: ARM_NAMES[i], detail: timeout.to_string() });
                }
                Err(e) => return Err(StartupError::NoAnswer { arm: ARM_NAMES[i], detail: e.to_string() }),
            }
            arm.flush();
        }
        if let [Some(l), Some(r)] = results {
            return Ok([l, r]);
        }
        deadline = deadline + period;
        pacer.wait_until(deadline);
    }
}

/// The zero variant a firmware version implies (safety's own parse of the version string).
pub fn zero_variant_of(results: &QueryResults) -> Result<ZeroVariant, StartupError> {
    let text = results.firmware.to_string();
    let version: hvla_safety::firmware::FirmwareVersion =
        text.parse().map_err(|e| StartupError::Config { detail: format!("firmware version {text}: {e}") })?;
    Ok(ZeroVariant::for_firmware(version))
}

/// Loads the arm model for `variant` from the config's URDF (the bundled one by default).
pub fn load_model(config: &crate::config::Config, variant: ZeroVariant) -> Result<ArmModel, StartupError> {
    config.arm_model(variant).map_err(|e| StartupError::Model { detail: e.to_string() })
}

/// The start-up gates of both arms (the supervisor's `StartupGate` behind the driver's `EnableGate`), reading
/// `clock` for their feedback ages.
pub fn gates(
    config: &crate::config::Config,
    clock: Arc<dyn hvla_drivers::time::Clock>,
) -> Result<[Box<ArmGate>; 2], StartupError> {
    let models = [load_model(config, ZeroVariant::UrdfOriginal)?, load_model(config, ZeroVariant::Shifted2Deg)?];
    let profiles = config.commissioning_profiles();
    let make = |arm| -> Result<Box<ArmGate>, StartupError> {
        let gate = crate::gate::SupervisorEnableGate::new(
            arm,
            &config.supervisor.startup,
            profiles[if arm == ArmSide::Left { 0 } else { 1 }],
            models.clone(),
            crate::gate::ZeroVariantChoice::FromFirmware,
            clock.clone(),
        )
        .map_err(|e| StartupError::Config { detail: e.to_string() })?;
        Ok(Box::new(gate))
    };
    Ok([make(ArmSide::Left)?, make(ArmSide::Right)?])
}

/// Hard limits and zero variants from the query results.
pub fn arm_facts(
    results: &[QueryResults; 2],
    config: &LoopConfig,
    load: &dyn Fn(ZeroVariant) -> Result<ArmModel, StartupError>,
) -> Result<([ArmFacts; 2], ArmModel), StartupError> {
    let variants = [zero_variant_of(&results[0])?, zero_variant_of(&results[1])?];
    if variants[0] != variants[1] {
        return Err(StartupError::MixedZeroVariants {
            left: results[0].firmware.to_string(),
            right: results[1].firmware.to_string(),
        });
    }
    let model = load(variants[0])?;
    let l = *model.limits();
    let asset: [(f64, f64); 6] = std::array::from_fn(|j| (l.lower_rad[j], l.upper_rad[j]));
    let mut facts = Vec::with_capacity(2);
    for i in 0..2 {
        let limits = hard_limits(&results[i].limits, &asset, config.limits_tolerance_rad)
            .map_err(|e| StartupError::Limits { arm: ARM_NAMES[i], detail: e.to_string() })?;
        facts.push(ArmFacts { results: results[i], hard_limits: limits, zero_variant: variants[i] });
    }
    let right = facts.pop().expect("two arms");
    let left = facts.pop().expect("two arms");
    Ok(([left, right], model))
}

/// The channels between the loop and the rest of the daemon.
pub struct LoopLinks {
    pub consumer: ChunkConsumer,
    pub trigger: Box<dyn InferenceRequests>,
    pub state_tx: Option<StateSampleSender>,
    pub telemetry: Option<rtrb::Producer<TickRecord>>,
    pub flags: Arc<SharedFlags>,
}

impl fmt::Debug for LoopLinks {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LoopLinks").finish_non_exhaustive()
    }
}

/// Builds the loop (every allocation of the run happens here or before).
pub fn build(
    config: &LoopConfig,
    arms: [ArmIo; 2],
    facts: &[ArmFacts; 2],
    model: ArmModel,
    gates: [Box<ArmGate>; 2],
    links: LoopLinks,
) -> Result<ControlLoop, StartupError> {
    let dt_s = 1.0 / config.tick_hz;
    let cfg_err = |detail: String| StartupError::Config { detail };
    // The supervisor takes one profile for the pair: only when both arms' offsets agree to the motor feedback's
    // 0.001 rad step (else the start-up gates still check each arm, and the pre-flight note says the watchdog is off).
    let pair_profile = match config.commissioning {
        [Some(l), Some(r)]
            if (0..6).all(|j| (l.joint_minus_motor_rad[j] - r.joint_minus_motor_rad[j]).abs() <= 1e-3) =>
        {
            Some(l)
        }
        _ => None,
    };
    let supervisor = Supervisor::new(config.supervisor.clone(), pair_profile).map_err(|e| cfg_err(e.to_string()))?;
    let scene = CollisionScene::new(&config.collision, &model).map_err(|e| cfg_err(e.to_string()))?;
    if scene.pair_count() > CANDIDATES {
        return Err(StartupError::TooManyPairs { pairs: scene.pair_count(), capacity: CANDIDATES });
    }
    let projector =
        Projector::new(&config.projection, &config.collision, &scene).map_err(|e| cfg_err(e.to_string()))?;
    let executor = Executor::new(&config.executor, dt_s).map_err(|e| cfg_err(e.to_string()))?;
    let otg = [
        ArmTrajectory::new(&config.ruckig, dt_s).map_err(|e| cfg_err(e.to_string()))?,
        ArmTrajectory::new(&config.ruckig, dt_s).map_err(|e| cfg_err(e.to_string()))?,
    ];
    let mut q_min_rad = [0.0; JOINTS];
    let mut q_max_rad = [0.0; JOINTS];
    for i in 0..2 {
        for j in 0..6 {
            (q_min_rad[6 * i + j], q_max_rad[6 * i + j]) = facts[i].hard_limits[j];
        }
    }
    let g = config.gripper;
    let grippers: [GripperState; 2] = std::array::from_fn(|i| {
        let settings = GripperSettings {
            threshold: g.threshold,
            open_m: g.open_m.unwrap_or(facts[i].results.gripper_max_stroke_m),
            close_effort_n_m: g.close_effort_n_m.min(g.max_effort_n_m),
            min_dwell_ns: (g.min_dwell_s * 1e9) as u64,
        };
        GripperState::new(settings, 0.0)
    });
    let shutdown = &config.supervisor.shutdown;
    let settings = LoopSettings {
        dt_s,
        lookahead_s: config.executor.lookahead_s,
        velocity_rad_s: config.ruckig.velocity_rad_s,
        accel_rad_s2: config.ruckig.accel_rad_s2,
        jerk_rad_s3: config.ruckig.jerk_rad_s3,
        v_hw_rad_s: projector.v_hw_rad_s(),
        park_pose_rad: shutdown.park_pose_rad,
        park_speed_rad_s: shutdown.park_speed_rad_s,
        park_margin_rad: shutdown.park_margin_rad,
        // SPEC: the rest-side band is approached at ≤ 0.05 rad/s.
        park_band_speed_rad_s: 0.05,
        joint_margin_rad: config.projection.joint_margin_rad,
        enable: config.enable,
        follow_speed_pct: config.stream_speed_pct,
        reset_settle_s: 0.5,
    };
    let normals = scene.new_pair_normals();
    let normals_measured = scene.new_pair_normals();
    Ok(ControlLoop {
        s: settings,
        arms,
        gates,
        models: [model.clone(), model],
        world_T_base: config.world_T_base,
        hard_limits: [facts[0].hard_limits, facts[1].hard_limits],
        q_min_rad,
        q_max_rad,
        supervisor,
        sup_input: SupervisorInput::default(),
        executor,
        otg,
        projector,
        projection: ProjectionOutput::default(),
        scene,
        normals,
        normals_measured,
        candidates: Box::new(CandidateBuffer::new()),
        consumer: links.consumer,
        trigger: links.trigger,
        state_tx: links.state_tx,
        telemetry: links.telemetry,
        flags: links.flags,
        grippers,
        q_sent_rad: [0.0; JOINTS],
        qd_sent_prev_rad_s: [0.0; JOINTS],
        qd_sent_prev2_rad_s: [0.0; JOINTS],
        hold_rad: [0.0; JOINTS],
        enabling: [None, None],
        resetting: [None, None],
        enable_report: [EnableReport::Pending; 2],
        enable_started: false,
        last_motion: Motion::Nothing,
        last_starved: false,
        last_solver_failed: false,
        solver_failure_injected: false,
        last_sanity_rejected: [false; 2],
        last_projected: false,
        record: TickRecord::EMPTY,
        counters: LoopCounters::default(),
        teleop: None,
        teleop_out: [None; 2],
    })
}

/// Seeds the sent state with the measured joints before the first tick (so the first supervisor input and the
/// projection's linearization point are the real pose, not zeros).
pub fn seed_from_feedback(ctl: &mut ControlLoop) {
    for i in 0..2 {
        if let Some(j) = ctl.arms[i].feedback.joint_state() {
            for k in 0..6 {
                ctl.q_sent_rad[6 * i + k] = j.q_rad[k];
                ctl.hold_rad[6 * i + k] = j.q_rad[k];
            }
        }
    }
}

/// Attaches the leaders on `buses` to the loop (`hvla teleop`, and simulated teleop runs): from now on Running
/// follows them through the same Ruckig, projection and sanity checks as a chunk.
pub fn attach_leaders(
    ctl: &mut ControlLoop,
    teleop: &crate::config::TeleopConfig,
    gripper_max_effort_n_m: f64,
    buses: [Box<dyn hvla_drivers::bus::Bus>; 2],
    profile: FirmwareProfile,
) {
    let [left, right] = buses;
    let arms = std::array::from_fn(|i| {
        crate::teleop::TeleopArm::new(teleop, teleop.mapping(i), gripper_max_effort_n_m, ctl.grippers[i].open_m())
    });
    ctl.attach_teleop(super::teleop_io::TeleopLink {
        config: *teleop,
        leaders: [super::teleop_io::LeaderIo::new(left, profile), super::teleop_io::LeaderIo::new(right, profile)],
        arms,
        homing: super::teleop_io::LeaderHoming::Idle,
        pending: None,
        home_requested: false,
        counters: Default::default(),
    });
}
