//! The resolved config as TOML (what `hvla check` prints): every section with every default filled in, the
//! calibration inline, and the derived values as a commented `[derived]` table after it.
//!
//! The text loads back into the same [`Config`]: `[shutdown]` is written at the top level (not inside
//! `[supervisor]`), the values with two homes appear in both with the one value, and the derived table is
//! commented out because it is not a setting (remove the `# ` to read it as TOML).

use serde::Serialize;

use super::{
    BusesConfig, CalibrationConfig, Config, ControlConfig, EnableSettings, GripperConfig, KinematicsSettings,
    PolicyConfig, TelemetryConfig,
};
use crate::executor::ExecutorConfig;
use crate::trajectory::RuckigConfig;
use hvla_policy::backends::demo::BusKind;
use hvla_safety::collision::CollisionConfig;
use hvla_safety::ik::IkConfig;
use hvla_safety::projection::ProjectionConfig;
use hvla_safety::supervisor::ShutdownConfig;

/// `[mock]` as written (`MockConfig` only reads).
#[derive(Serialize)]
struct MockOut<'a> {
    seed: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    firmware: Option<&'a str>,
    left: MockArmOut,
    right: MockArmOut,
    #[serde(skip_serializing_if = "Option::is_none")]
    left_leader: Option<&'a crate::mock_cmd::MockLeaderConfig>,
    #[serde(skip_serializing_if = "Option::is_none")]
    right_leader: Option<&'a crate::mock_cmd::MockLeaderConfig>,
}

#[derive(Serialize)]
struct MockArmOut {
    #[serde(skip_serializing_if = "Option::is_none")]
    initial_q_rad: Option<[f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    variant: Option<crate::mock_cmd::MockVariantConfig>,
}

/// The main file's layout, calibration inline.
#[derive(Serialize)]
struct ResolvedFile<'a> {
    /// First: a plain value, which TOML must have before the tables.
    #[serde(skip_serializing_if = "Option::is_none")]
    firmware_profile: Option<String>,
    control: &'a ControlConfig,
    buses: &'a BusesConfig,
    mock: MockOut<'a>,
    policy: &'a PolicyConfig,
    executor: &'a ExecutorConfig,
    ruckig: &'a RuckigConfig,
    projection: &'a ProjectionConfig,
    collision: &'a CollisionConfig,
    ik: &'a IkConfig,
    /// `[supervisor]` without its `shutdown`, which is written as `[shutdown]`.
    supervisor: serde_json::Value,
    shutdown: &'a ShutdownConfig,
    enable: &'a EnableSettings,
    gripper: &'a GripperConfig,
    telemetry: &'a TelemetryConfig,
    kinematics: &'a KinematicsSettings,
    teleop: &'a crate::config::TeleopConfig,
    cameras: &'a crate::config::CamerasConfig,
    calibration: &'a CalibrationConfig,
}

#[derive(Serialize)]
struct ClassOut {
    d_safe_m: f64,
    a_sep_m_s2: f64,
    v_pair_m_s: f64,
    d_infl_m: f64,
    bound_at_entry_m_s: f64,
}

#[derive(Serialize)]
struct LatencyOut<'a> {
    mode: &'a str,
    chunk_s: f64,
    stale_after_s: f64,
    max_latency_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    expected_latency_s: Option<f64>,
    /// Unknown (absent) until a latency is given; the daemon measures it during warm-up.
    #[serde(skip_serializing_if = "Option::is_none")]
    feasible: Option<bool>,
    rule: &'a str,
}

#[derive(Serialize)]
struct DerivedOut<'a> {
    tick_period_s: f64,
    v_hw_rad_s: f64,
    /// Command sanity: at most this joint step per tick, 1.01·v_hw·dt.
    sanity_step_max_rad: f64,
    stop_accel_rad_s2: f64,
    stop_jerk_rad_s3: f64,
    bus_kind: &'a str,
    latency: LatencyOut<'a>,
    /// Per pair class, in SPEC order.
    collision: serde_json::Map<String, serde_json::Value>,
}

/// The resolved TOML of `config`; `origin` names where it came from.
pub(crate) fn resolved_toml(config: &Config, origin: &str) -> Result<String, String> {
    let mut supervisor = serde_json::to_value(&config.supervisor).map_err(|e| format!("[supervisor]: {e}"))?;
    if let Some(table) = supervisor.as_object_mut() {
        table.remove("shutdown");
    }
    let arm =
        |a: &crate::mock_cmd::ArmConfig| MockArmOut { initial_q_rad: a.initial_q_rad, variant: a.variant.clone() };
    let file = ResolvedFile {
        firmware_profile: config.firmware_profile.as_ref().map(|p| p.display().to_string()),
        control: &config.control,
        buses: &config.buses,
        mock: MockOut {
            seed: config.mock.seed,
            firmware: config.mock.firmware.as_deref(),
            left: arm(&config.mock.left),
            right: arm(&config.mock.right),
            left_leader: config.mock.left_leader.as_ref(),
            right_leader: config.mock.right_leader.as_ref(),
        },
        policy: &config.policy,
        executor: &config.executor,
        ruckig: &config.ruckig,
        projection: &config.projection,
        collision: &config.collision,
        ik: &config.ik,
        supervisor,
        shutdown: &config.supervisor.shutdown,
        enable: &config.enable,
        gripper: &config.gripper,
        telemetry: &config.telemetry,
        kinematics: &config.kinematics,
        teleop: &config.teleop,
        cameras: &config.cameras,
        calibration: &config.calibration,
    };
    let body = toml::to_string(&file).map_err(|e| format!("cannot write the config as TOML: {e}"))?;

    let derived = config.derived().map_err(|e| e.to_string())?;
    let mut collision = serde_json::Map::new();
    for c in &derived.classes {
        let out = ClassOut {
            d_safe_m: c.params.d_safe_m,
            a_sep_m_s2: c.params.a_sep_m_s2,
            v_pair_m_s: c.params.v_pair_m_s,
            d_infl_m: c.params.d_infl_m,
            bound_at_entry_m_s: c.bound_at_entry_m_s,
        };
        let value = serde_json::to_value(out).map_err(|e| e.to_string())?;
        collision.insert(c.class.config_name().to_owned(), value);
    }
    let l = &derived.latency;
    let mode = match l.mode {
        crate::executor::ExecutionMode::Sync => "sync",
        crate::executor::ExecutionMode::Async => "async",
        crate::executor::ExecutionMode::Ensemble => "ensemble",
    };
    let out = DerivedOut {
        tick_period_s: derived.tick_period_s,
        v_hw_rad_s: derived.v_hw_rad_s,
        sanity_step_max_rad: 1.01 * derived.v_hw_rad_s * derived.tick_period_s,
        stop_accel_rad_s2: derived.stop_accel_rad_s2,
        stop_jerk_rad_s3: derived.stop_jerk_rad_s3,
        bus_kind: match derived.bus_kind {
            BusKind::Simulated => "simulated",
            BusKind::Real => "real",
        },
        latency: LatencyOut {
            mode,
            chunk_s: l.chunk_s,
            stale_after_s: l.stale_after_s,
            max_latency_s: l.max_latency_s,
            expected_latency_s: l.expected_latency_s,
            feasible: l.expected_latency_s.map(|x| x < l.max_latency_s),
            rule: &l.rule,
        },
        collision,
    };
    #[derive(Serialize)]
    struct Wrapper<'a> {
        derived: DerivedOut<'a>,
    }
    let derived_text =
        toml::to_string(&Wrapper { derived: out }).map_err(|e| format!("cannot write the derived values: {e}"))?;

    let mut text = String::new();
    text.push_str(&format!(
        "# hvla check: the resolved config of {origin}.\n\
         # Every default is filled in, the calibration is inline, and each value used in two places is written\n\
         # in both. It loads as it is.\n\n"
    ));
    text.push_str(&body);
    text.push_str(
        "\n# Derived from the settings above on every load; not settings (remove the \"# \" to read them as TOML).\n",
    );
    for line in derived_text.lines() {
        if line.is_empty() {
            text.push_str("#\n");
        } else {
            text.push_str("# ");
            text.push_str(line);
            text.push('\n');
        }
    }
    Ok(text)
}
