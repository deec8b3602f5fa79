//! Validation of the whole config: each section's own rules, then the checks that span sections (the per-class
//! influence distances against the tick period, async feasibility once the latency is known, the model
//! contract against config and calibration, the replay file, the mock's start pose), and the derived values
//! `hvla check` prints.

use hvla_hil_mock::firmware::PIPER_LIMITS_RAD;
use hvla_policy::backends::demo::BusKind;
use hvla_policy::backends::replay::ReplayBackend;
use hvla_policy::contract::{
    CalibrationFacts, CameraConvention, ConfigFacts, ContractError, DeploymentFacts, LeftRight, ModelContract,
};
use hvla_safety::collision::{CollisionConfigError, CollisionScene};
use hvla_safety::kinematics::ZeroVariant;
use hvla_safety::projection::{ClassInfluence, InfluenceError, ProjectionConfigError, check_influence};

use super::sections::Problems;
use super::{Config, ConfigKeyError};
use crate::executor::ExecutionMode;

/// What a config implies, for `hvla check` and the run's start-up log.
#[derive(Clone, Debug, PartialEq)]
pub struct Derived {
    /// dt = 1/control.tick_hz, s.
    pub tick_period_s: f64,
    /// The velocity rows' bound v_hw = min(projection.velocity_row_factor × ruckig.velocity_rad_s,
    /// ruckig.hardware_velocity_max_rad_s), rad/s; command sanity allows 1.01·v_hw·dt per tick.
    pub v_hw_rad_s: f64,
    /// The protective stop's deceleration (ruckig.stop_accel_rad_s2, default a_max), rad/s².
    pub stop_accel_rad_s2: f64,
    /// The protective stop's jerk (ruckig.stop_jerk_rad_s3, default 2·j_max), rad/s³.
    pub stop_jerk_rad_s3: f64,
    /// Per pair class: d_safe, a_sep, v_pair, d_infl and the approach bound at zone entry (= v_pair).
    pub classes: [ClassInfluence; 5],
    /// The execution mode's latency rule.
    pub latency: LatencyBudget,
    /// What the demo backend is told about the buses.
    pub bus_kind: BusKind,
}

/// The latency an execution mode tolerates (SPEC §4 "Rate", §5 "Executor").
#[derive(Clone, Debug, PartialEq)]
pub struct LatencyBudget {
    /// executor.mode.
    pub mode: ExecutionMode,
    /// One chunk's span, H/action_hz, s.
    pub chunk_s: f64,
    /// A chunk is stale this long after its observation, stale_after_steps/action_hz, s.
    pub stale_after_s: f64,
    /// The largest p95 latency (trigger to hand-off) the mode allows, exclusive, s; ≤ 0 when none fits.
    pub max_latency_s: f64,
    /// policy.expected_latency_s, when given.
    pub expected_latency_s: Option<f64>,
    /// The rule, in words with this config's numbers.
    pub rule: String,
}

/// Every problem of `config`: each section, then the checks across sections.
pub(crate) fn problems(config: &Config) -> Vec<ConfigKeyError> {
    let mut p = Vec::new();
    config.control.validate(&mut p);
    config.buses.validate(&mut p);
    config.policy.validate(&mut p);
    config.enable.validate(&mut p);
    config.gripper.validate(&mut p);
    config.telemetry.validate(&mut p);
    config.kinematics.validate(&mut p);
    config.teleop.validate(&mut p);
    config.cameras.validate(&mut p);
    if config.teleop.limit_margin_rad < config.projection.joint_margin_rad {
        p.push(ConfigKeyError::new(
            "teleop.limit_margin_rad",
            config.teleop.limit_margin_rad,
            format!(
                "at least projection.joint_margin_rad ({}): inside it the projection brakes every command",
                config.projection.joint_margin_rad
            ),
        ));
    }
    config.calibration.validate(&mut p);
    // The sections of other modules report their first problem each.
    p.extend(config.executor.validate().err());
    p.extend(config.ruckig.validate().err());
    if let Err(e) = config.projection.validate() {
        p.push(projection_error(&e));
    }
    if let Err(e) = config.ik.validate() {
        p.push(ConfigKeyError::new(format!("ik.{}", e.field), e.value, e.expected));
    }
    if let Err(e) = config.supervisor.validate() {
        p.push(ConfigKeyError::new(e.key, e.value, e.expected));
    }
    mock_problems(config, &mut p);
    latency_problems(config, &mut p);
    contract_problems(config, &mut p);
    replay_problems(config, &mut p);
    if (super::MIN_TICK_HZ..=super::MAX_TICK_HZ).contains(&config.control.tick_hz)
        && let Err(e) = influence(config)
    {
        p.push(e);
    }
    p
}

/// The derived values (the config should be valid; an unusable collision setup or URDF is an error).
pub(crate) fn derived(config: &Config) -> Result<Derived, ConfigKeyError> {
    Ok(Derived {
        tick_period_s: config.control.tick_period_s(),
        v_hw_rad_s: config.projection.v_hw_rad_s(),
        stop_accel_rad_s2: config.ruckig.stop_accel(),
        stop_jerk_rad_s3: config.ruckig.stop_jerk(),
        classes: influence(config)?,
        latency: latency_budget(config),
        bus_kind: config.bus_kind(),
    })
}

fn projection_error(e: &ProjectionConfigError) -> ConfigKeyError {
    match e {
        ProjectionConfigError::BadValue { key, value, requirement } => {
            ConfigKeyError::new(format!("projection.{key}"), value, *requirement)
        }
        ProjectionConfigError::BadTcpCap { value } => {
            ConfigKeyError::new("collision.tcp_speed_cap_m_s", value, "a positive speed in m/s (SPEC 0.5)")
        }
        // Not produced by `validate` (they need a scene or the solver); named generically should that change.
        other => ConfigKeyError::new("projection", "(the section)", other.to_string()),
    }
}

fn collision_error(e: &CollisionConfigError, config: &Config) -> ConfigKeyError {
    let c = &config.collision;
    match e {
        CollisionConfigError::BadValue { key, value, requirement } => {
            ConfigKeyError::new(format!("collision.{key}"), value, *requirement)
        }
        CollisionConfigError::EmptyWorkspace { key, axis } => {
            let ws = if *key == "workspace_left" { &c.workspace_left } else { &c.workspace_right };
            ConfigKeyError::new(
                format!("collision.{key}.min_m[{axis}]"),
                ws.min_m[*axis],
                format!(
                    "a value below collision.{key}.max_m[{axis}] = {} (the box is empty), or enabled = false",
                    ws.max_m[*axis]
                ),
            )
        }
        CollisionConfigError::ZeroTableNormal => ConfigKeyError::new(
            "collision.table.normal",
            format!("{:?}", c.table.normal),
            "the table's upward normal, e.g. [0.0, 0.0, 1.0]",
        ),
        CollisionConfigError::NoFingers => {
            ConfigKeyError::new("collision.exclude.table", format!("{:?}", c.exclude.table), e.to_string())
        }
        CollisionConfigError::TooManyPairs { count } => ConfigKeyError::new(
            "collision.obstacles",
            format!("{} obstacles ({count} pairs)", c.obstacles.len()),
            "at most 65535 pairs in all: use fewer obstacles",
        ),
    }
}

/// The influence distances, checked against the tick period: the collision scene is built from the URDF and
/// `[collision]`, and `check_influence` recomputes d_infl from the config and checks that entering a zone
/// never steps the bound.
fn influence(config: &Config) -> Result<[ClassInfluence; 5], ConfigKeyError> {
    // The scene does not depend on the J2/J3 zero; the firmware override picks it when there is one.
    let variant = match config.buses.firmware {
        Some(v) if !v.has_new_j2_j3_zero() => ZeroVariant::UrdfOriginal,
        _ => ZeroVariant::Shifted2Deg,
    };
    let model = config.arm_model(variant).map_err(|e| {
        let value = match &config.kinematics.urdf_path {
            Some(p) => format!("\"{}\"", p.display()),
            None => "(the compiled-in asset)".to_owned(),
        };
        ConfigKeyError::new("kinematics.urdf_path", value, format!("a PiPER URDF the safety layer can load: {e}"))
    })?;
    let scene = CollisionScene::new(&config.collision, &model).map_err(|e| collision_error(&e, config))?;
    check_influence(&scene, &config.collision, config.control.tick_period_s()).map_err(|e| match e {
        InfluenceError::BoundStepsAtEntry { class, .. } => ConfigKeyError::new(
            format!("collision.{}.a_sep_m_s2", class.config_name()),
            match class {
                hvla_safety::collision::PairClass::ArmArm => config.collision.arm_arm.a_sep_m_s2,
                hvla_safety::collision::PairClass::LinkTable => config.collision.link_table.a_sep_m_s2,
                hvla_safety::collision::PairClass::FingerTable => config.collision.finger_table.a_sep_m_s2,
                hvla_safety::collision::PairClass::Workspace => config.collision.workspace.a_sep_m_s2,
                hvla_safety::collision::PairClass::Obstacle => config.collision.obstacle.a_sep_m_s2,
            },
            format!("a deceleration for which entering the zone does not step the bound at this tick rate: {e}"),
        ),
        other => ConfigKeyError::new("control.tick_hz", config.control.tick_hz, other.to_string()),
    })
}

fn latency_budget(config: &Config) -> LatencyBudget {
    let e = &config.executor;
    let hz = config.policy.action_hz;
    let steps = hvla_policy::CHUNK_STEPS as f64;
    let chunk_s = steps / hz;
    let stale_after_s = f64::from(e.stale_after_steps) / hz;
    let expected_latency_s = config.policy.expected_latency_s;
    let (max_latency_s, rule) = match e.mode {
        ExecutionMode::Async => {
            let window_s = (steps - 1.0) / hz;
            let budget_s = window_s - e.trigger_margin_s - e.blend_s;
            (
                budget_s.min(stale_after_s),
                format!(
                    "async: p95 latency + executor.trigger_margin_s ({}) + executor.blend_s ({}) < (16 − 1)/policy.\
                     action_hz ({window_s:.4} s), and latency < executor.stale_after_steps/policy.action_hz \
                     ({stale_after_s:.4} s): latency below {:.4} s",
                    e.trigger_margin_s,
                    e.blend_s,
                    budget_s.min(stale_after_s)
                ),
            )
        }
        ExecutionMode::Sync => (
            stale_after_s,
            format!(
                "sync: the chunk is observed at rest and must arrive before it is stale: latency < executor.\
                 stale_after_steps/policy.action_hz ({stale_after_s:.4} s); the arm pauses for the latency at \
                 every chunk"
            ),
        ),
        ExecutionMode::Ensemble => {
            let step_s = 1.0 / hz;
            (
                step_s.min(stale_after_s),
                format!(
                    "ensemble: a query every step: latency < 1/policy.action_hz ({:.4} s)",
                    step_s.min(stale_after_s)
                ),
            )
        }
    };
    LatencyBudget { mode: e.mode, chunk_s, stale_after_s, max_latency_s, expected_latency_s, rule }
}

fn mode_name(mode: ExecutionMode) -> &'static str {
    match mode {
        ExecutionMode::Sync => "sync",
        ExecutionMode::Async => "async",
        ExecutionMode::Ensemble => "ensemble",
    }
}

fn latency_problems(config: &Config, p: &mut Problems) {
    let hz = config.policy.action_hz;
    if !(hz.is_finite() && hz > 0.0) {
        return; // reported under policy.action_hz
    }
    let b = latency_budget(config);
    let e = &config.executor;
    if b.max_latency_s <= 0.0 {
        // Not even an instant policy fits: the margins alone use up the chunk.
        p.push(ConfigKeyError::new(
            "executor.blend_s",
            e.blend_s,
            format!(
                "a blend that leaves time for inference in executor.mode = \"{}\" at policy.action_hz = {hz}: {}; \
                 lower executor.blend_s or executor.trigger_margin_s, or use executor.mode = \"sync\"",
                mode_name(e.mode),
                b.rule
            ),
        ));
        return;
    }
    if let Some(l) = b.expected_latency_s
        && l.is_finite()
        && l >= b.max_latency_s
    {
        let fix = match e.mode {
            ExecutionMode::Async => "use executor.mode = \"sync\", a faster backend (CUDA, remote), or a lower blend",
            ExecutionMode::Sync => "use a faster backend, or raise executor.stale_after_steps (at most 16)",
            ExecutionMode::Ensemble => "use executor.mode = \"async\" or \"sync\" for a policy this slow",
        };
        p.push(ConfigKeyError::new(
            "policy.expected_latency_s",
            l,
            format!(
                "a latency below {:.4} s for executor.mode = \"{}\" ({}); {fix}",
                b.max_latency_s,
                mode_name(e.mode),
                b.rule
            ),
        ));
    }
}

/// The config key a contract mismatch is fixed at.
fn contract_key(contract_key: &str) -> &'static str {
    match contract_key {
        "action_hz" => "policy.action_hz",
        "gripper.threshold" => "gripper.threshold",
        "camera.convention" => "calibration.cam_T_world",
        "tcp_offset_m" => "kinematics.tcp_offset_m",
        // horizon (hvla executes 16-step chunks), left_right (hvla's are as seen from behind the robot).
        _ => "policy.model_contract",
    }
}

/// The deployment as the model contract sees it.
pub(crate) fn deployment_facts(config: &Config) -> DeploymentFacts {
    DeploymentFacts {
        config: ConfigFacts {
            action_hz: config.policy.action_hz,
            horizon: hvla_policy::CHUNK_STEPS,
            // SPEC §1: left and right as seen from behind the robot; fixed by the buses' names.
            left_right: LeftRight::SeenFromBehindRobot,
            gripper_threshold: config.gripper.threshold,
        },
        calibration: CalibrationFacts {
            // `calibration.cam_T_world` is defined in OpenCV axes (SPEC §3).
            camera_convention: CameraConvention::Opencv,
            tcp_offset_m: config.kinematics.tcp_offset_m,
        },
        dataset: None,
    }
}

fn contract_problems(config: &Config, p: &mut Problems) {
    let Some(path) = &config.policy.model_contract else { return };
    let shown = format!("\"{}\"", path.display());
    let contract = match ModelContract::from_path(path) {
        Ok(c) => c,
        Err(e) => {
            p.push(ConfigKeyError::new(
                "policy.model_contract",
                shown,
                format!("a readable, valid model contract: {e}"),
            ));
            return;
        }
    };
    match contract.check(&deployment_facts(config)) {
        Ok(()) => {}
        Err(ContractError::Mismatch { mismatches }) => {
            for m in mismatches {
                let key = contract_key(m.key);
                let value = if key == "policy.model_contract" {
                    format!("{shown} ({})", m.deployed_value)
                } else {
                    m.deployed_value
                };
                p.push(ConfigKeyError::new(
                    key,
                    value,
                    format!(
                        "{}, what the model contract {shown} says (its key `{}`); fix the {} or use weights trained \
                         for this setup",
                        m.contract_value,
                        m.key,
                        m.source.name()
                    ),
                ));
            }
        }
        Err(other) => p.push(ConfigKeyError::new("policy.model_contract", shown, other.to_string())),
    }
}

fn replay_problems(config: &Config, p: &mut Problems) {
    if config.policy.backend != super::BackendKind::Replay {
        return;
    }
    let Some(path) = &config.policy.replay_path else { return };
    if let Err(e) = ReplayBackend::from_path(path, config.policy.replay_loop) {
        p.push(ConfigKeyError::new(
            "policy.replay_path",
            format!("\"{}\"", path.display()),
            format!("a readable replay file (JSON lines, one chunk per line): {e}"),
        ));
    }
}

fn mock_problems(config: &Config, p: &mut Problems) {
    let mock = &config.mock;
    for (key, leader) in [("mock.left_leader", &mock.left_leader), ("mock.right_leader", &mock.right_leader)] {
        if let Some(Err(e)) = leader.as_ref().map(|l| l.leader_config(key)) {
            p.push(ConfigKeyError::new(key, "(a table)", e));
        }
    }
    if let Err(e) = mock.firmware_version() {
        let written = mock.firmware.as_deref().unwrap_or("");
        p.push(ConfigKeyError::new(
            "mock.firmware",
            format!("\"{written}\""),
            format!("a PiPER firmware version such as \"S-V1.8-6\" ({e})"),
        ));
    }
    for (name, arm) in [("left", &mock.left), ("right", &mock.right)] {
        let Some(q) = arm.initial_q_rad else { continue };
        for (i, (&v, &(lo, hi))) in q.iter().zip(PIPER_LIMITS_RAD.iter()).enumerate() {
            // A start outside the limits would report status 0x04 at once and refuse every target.
            if !(v.is_finite() && v >= lo && v <= hi) {
                p.push(ConfigKeyError::new(
                    format!("mock.{name}.initial_q_rad[{i}]"),
                    v,
                    format!("an angle within joint {}'s firmware limits [{lo}, {hi}] rad", i + 1),
                ));
            }
        }
    }
}
