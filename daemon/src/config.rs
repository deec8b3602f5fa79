//! The daemon's configuration: one TOML file plus an included `calibration.toml`, validated with every error naming its key.
//!
//! [`Config::load`] reads the main file and the file its `include` names (relative to the main file), refuses
//! unknown keys (toml's message, with the line), fills every default (SPEC's named values), resolves what is
//! written once but used in two places, and validates the whole: each section's own rules, then the checks that
//! span sections (see `checks.rs`). Every problem found is returned, not just the first
//! ([`ConfigError::Invalid`]); each names the key, the value and what is allowed.
//!
//! Values with two homes are written once:
//! - `[ruckig]` is the source of the projection's `ruckig_*`, `hardware_velocity_max_rad_s` and
//!   `stop_jerk_rad_s3`, and of `ik.v_max_rad_s`; a file that sets one of those to another value is refused,
//!   naming both keys.
//! - `[enable] fresh_feedback_s` is also `supervisor.startup.fresh_feedback_s` (the same rule).
//! - `[shutdown]` (SPEC's `shutdown.park_enabled`, …) is the supervisor's shutdown settings; it is written at
//!   the top level, never as `[supervisor.shutdown]`.
//!
//! Paths in the file (`policy.model_contract`, `policy.replay_path`, `kinematics.urdf_path`) are relative to
//! the main file's folder and are stored resolved; `telemetry.flight_recorder_dir` is where the daemon writes,
//! relative to its working directory.
//!
//! The default config (`assets/config/hvla.toml` + `calibration.toml`: the in-process hil_mock world and the
//! demo policy) is compiled in: [`Config::default_in_process`].

// Frame names follow `a_T_b` (SPEC §3); the capital `T` is deliberate.
#![allow(non_snake_case)]

mod calibration;
mod checks;
mod render;
mod sections;

use std::fmt;
use std::path::{Path, PathBuf};

use hvla_hil_mock::firmware::FollowerConfig;
use hvla_safety::collision::CollisionConfig;
use hvla_safety::ik::IkConfig;
use hvla_safety::kinematics::{ArmModel, ArmSide, KinematicsError, Workcell, ZeroVariant};
use hvla_safety::projection::ProjectionConfig;
use hvla_safety::supervisor::{CommissioningProfile, ShutdownConfig, SupervisorConfig};
use nalgebra::Isometry3;
use serde::Deserialize;

use crate::executor::ExecutorConfig;
use crate::mock_cmd::MockConfig;
use crate::trajectory::RuckigConfig;

pub use calibration::{
    ArmCalibration, CalibrationConfig, PoseConfig, ROTATION_TOLERANCE, ThirdPersonCamera, WristCamera,
};
pub use checks::{Derived, LatencyBudget};
pub use sections::{
    BackendKind, BusesConfig, CameraBackend, CamerasConfig, ControlConfig, DemoScript, EnableSettings,
    GRIPPER_EFFORT_WIRE_MAX_N_M, GRIPPER_STROKE_MAX_M, GripperConfig, KinematicsSettings, MAX_TICK_HZ, MIN_TICK_HZ,
    PolicyConfig, TelemetryConfig, TeleopArmMapping, TeleopConfig, TeleopTopology,
};

/// The default main config (`assets/config/hvla.toml`), compiled in.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../assets/config/hvla.toml");
/// The default calibration (`assets/config/calibration.toml`: hil_mock's simulated workcell), compiled in.
pub const DEFAULT_CALIBRATION_TOML: &str = include_str!("../../assets/config/calibration.toml");
/// The name the default main config includes its calibration by.
pub const DEFAULT_CALIBRATION_NAME: &str = "calibration.toml";
/// The project's URDF (`assets/piper_description.urdf`), compiled in: `[kinematics]` without `urdf_path`.
pub const BUNDLED_URDF: &str = include_str!("../../assets/piper_description.urdf");

/// One refused config value: the dotted key, the value as written, and what is allowed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigKeyError {
    /// Dotted key, e.g. `executor.blend_s`.
    pub key: String,
    /// The value found, as text.
    pub value: String,
    /// What would be accepted.
    pub allowed: String,
}

impl ConfigKeyError {
    /// An error for `key`, whose `value` is not `allowed`.
    pub fn new(key: impl Into<String>, value: impl fmt::Display, allowed: impl Into<String>) -> Self {
        ConfigKeyError { key: key.into(), value: value.to_string(), allowed: allowed.into() }
    }
}

impl fmt::Display for ConfigKeyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {} is not allowed: expected {}", self.key, self.value, self.allowed)
    }
}

impl std::error::Error for ConfigKeyError {}

/// Why a config cannot be used.
#[derive(Debug)]
pub enum ConfigError {
    /// A file (the main one or its include) could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The reason.
        error: std::io::Error,
    },
    /// Not TOML, a key of the wrong type, or an unknown key.
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message (with the line and the key).
        message: String,
    },
    /// Parsed, but values are out of range or disagree: every problem found.
    Invalid(Vec<ConfigKeyError>),
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, error } => write!(
                f,
                "cannot read {}: {error}; check the path (an `include` is relative to the main config file's \
                 folder; `hvla check` without CONFIG prints the default config to start from)",
                path.display()
            ),
            ConfigError::Parse { path, message } => write!(
                f,
                "{} is not a valid hvla config: {}\n(unknown keys are errors; `hvla check` without CONFIG prints \
                 every key with its default)",
                path.display(),
                message.trim_end()
            ),
            ConfigError::Invalid(problems) => {
                write!(f, "the config has {} problem(s):", problems.len())?;
                for p in problems {
                    write!(f, "\n  {p}")?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigError::Io { error, .. } => Some(error),
            _ => None,
        }
    }
}

/// The whole resolved config: every default filled in, the calibration included, duplicated values filled
/// from their one source, relative input paths made relative to the config file's folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// `[control]`.
    pub control: ControlConfig,
    /// `[buses]`.
    pub buses: BusesConfig,
    /// `[mock]`: the in-process hil_mock world (used when the buses are `mem:`); `firmware` and both
    /// `initial_q_rad` are filled with hil_mock's defaults.
    pub mock: MockConfig,
    /// `[policy]`.
    pub policy: PolicyConfig,
    /// `[executor]`.
    pub executor: ExecutorConfig,
    /// `[ruckig]`.
    pub ruckig: RuckigConfig,
    /// `[projection]`, its Ruckig limits filled from `[ruckig]`.
    pub projection: ProjectionConfig,
    /// `[collision]`.
    pub collision: CollisionConfig,
    /// `[ik]`, `v_max_rad_s` filled from `ruckig.velocity_rad_s`.
    pub ik: IkConfig,
    /// `[supervisor]` and `[supervisor.startup]`, with `[shutdown]` in `shutdown` and
    /// `startup.fresh_feedback_s` filled from `enable.fresh_feedback_s`.
    pub supervisor: SupervisorConfig,
    /// `[enable]`.
    pub enable: EnableSettings,
    /// `[gripper]`.
    pub gripper: GripperConfig,
    /// `[telemetry]`.
    pub telemetry: TelemetryConfig,
    /// `[kinematics]`.
    pub kinematics: KinematicsSettings,
    /// `[teleop]`.
    pub teleop: TeleopConfig,
    /// `[cameras]`.
    pub cameras: CamerasConfig,
    /// `[calibration]` (from the included file).
    pub calibration: CalibrationConfig,
    /// `firmware_profile`: the `hvla commission` result (resolved against the config's folder), if given.
    pub firmware_profile: Option<PathBuf>,
    /// What the supervisor reads from it per arm, `[left, right]` (loaded and checked with the config).
    pub commissioning: [Option<CommissioningProfile>; 2],
}

/// The main file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MainFile {
    /// The calibration file, relative to this one.
    include: Option<String>,
    #[serde(default)]
    control: ControlConfig,
    #[serde(default)]
    buses: BusesConfig,
    #[serde(default)]
    mock: MockConfig,
    #[serde(default)]
    policy: PolicyConfig,
    #[serde(default)]
    executor: ExecutorConfig,
    #[serde(default)]
    ruckig: RuckigConfig,
    #[serde(default)]
    projection: ProjectionConfig,
    #[serde(default)]
    collision: CollisionConfig,
    #[serde(default)]
    ik: IkConfig,
    #[serde(default)]
    supervisor: SupervisorConfig,
    #[serde(default)]
    shutdown: ShutdownConfig,
    #[serde(default)]
    enable: EnableSettings,
    #[serde(default)]
    gripper: GripperConfig,
    #[serde(default)]
    telemetry: TelemetryConfig,
    #[serde(default)]
    kinematics: KinematicsSettings,
    #[serde(default)]
    teleop: TeleopConfig,
    #[serde(default)]
    cameras: CamerasConfig,
    /// Inline instead of included (what `hvla check` prints).
    calibration: Option<CalibrationConfig>,
    /// `firmware_profile.toml` written by `hvla commission`, relative to this file.
    firmware_profile: Option<String>,
}

/// The included file: only `[calibration]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFile {
    calibration: CalibrationConfig,
}

/// Reads a file's text, naming it on failure.
fn read_text(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|error| ConfigError::Io { path: path.to_path_buf(), error })
}

/// Parses TOML into `T`; the error keeps toml's text (line, snippet, key).
fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() })
}

/// Where the included file comes from: the disk (next to the main file) or the compiled-in default.
enum Includes<'a> {
    Disk { base_dir: &'a Path },
    CompiledIn,
}

impl Includes<'_> {
    fn calibration(&self, name: &str) -> Result<(PathBuf, String), ConfigError> {
        match self {
            Includes::Disk { base_dir } => {
                let path = base_dir.join(name);
                let text = read_text(&path)?;
                Ok((path, text))
            }
            Includes::CompiledIn if name == DEFAULT_CALIBRATION_NAME => {
                Ok((PathBuf::from(name), DEFAULT_CALIBRATION_TOML.to_owned()))
            }
            Includes::CompiledIn => Err(ConfigError::Invalid(vec![ConfigKeyError::new(
                "include",
                format!("\"{name}\""),
                format!("\"{DEFAULT_CALIBRATION_NAME}\" (the only file compiled into the binary)"),
            )])),
        }
    }

    fn resolve(&self, path: &Path) -> PathBuf {
        match self {
            Includes::Disk { base_dir } => base_dir.join(path),
            Includes::CompiledIn => path.to_path_buf(),
        }
    }
}

/// Whether the dotted `key` is written in the parsed file.
fn is_set(table: &toml::Table, key: &str) -> bool {
    let mut parts = key.split('.');
    let Some(first) = parts.next() else { return false };
    let mut value = table.get(first);
    for part in parts {
        value = value.and_then(|v| v.as_table()).and_then(|t| t.get(part));
    }
    value.is_some()
}

impl Config {
    /// Reads, resolves and validates the main file at `path` and the calibration it includes.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = read_text(path)?;
        let base_dir = match path.parent() {
            Some(dir) if !dir.as_os_str().is_empty() => dir,
            _ => Path::new("."),
        };
        Config::from_toml_str(&text, path, base_dir)
    }

    /// Like [`Config::load`] for a text already read: `path` names it in errors, `base_dir` is where its
    /// `include` and relative paths are looked up.
    pub fn from_toml_str(text: &str, path: &Path, base_dir: &Path) -> Result<Config, ConfigError> {
        Config::resolve(text, path, &Includes::Disk { base_dir })
    }

    /// The compiled-in default: the in-process hil_mock world with the demo policy (`hvla run` without CONFIG).
    pub fn default_in_process() -> Config {
        match Config::resolve(DEFAULT_CONFIG_TOML, Path::new("assets/config/hvla.toml"), &Includes::CompiledIn) {
            Ok(config) => config,
            // Not something a user can cause: the assets are compiled in, and a test loads them.
            Err(e) => panic!("the compiled-in default config is invalid (a build defect): {e}"),
        }
    }

    /// The compiled-in default with `overrides` merged over it table by table (a scenario's inline `[world]`
    /// config: `[world.inline.executor] speed_scale = 0.5` changes that key and keeps every other default).
    pub fn default_in_process_with(overrides: &toml::Table) -> Result<Config, ConfigError> {
        let path = Path::new("scenario [world.inline] over assets/config/hvla.toml");
        let mut table: toml::Table = parse_toml(DEFAULT_CONFIG_TOML, path)?;
        merge_tables(&mut table, overrides);
        let text = toml::to_string(&table)
            .map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        Config::resolve(&text, path, &Includes::CompiledIn)
    }

    fn resolve(text: &str, path: &Path, includes: &Includes) -> Result<Config, ConfigError> {
        let file: MainFile = parse_toml(text, path)?;
        // What the file writes (not what serde defaulted): for the values with two homes.
        let table: toml::Table = parse_toml(text, path)?;
        let mut problems = Vec::new();

        let calibration = match (&file.include, file.calibration) {
            (Some(name), None) => {
                let (cal_path, cal_text) = includes.calibration(name)?;
                parse_toml::<CalibrationFile>(&cal_text, &cal_path)?.calibration
            }
            (None, Some(inline)) => inline,
            (Some(name), Some(_)) => {
                return Err(ConfigError::Invalid(vec![ConfigKeyError::new(
                    "include",
                    format!("\"{name}\""),
                    "either `include` or an inline [calibration] table, not both",
                )]));
            }
            (None, None) => {
                return Err(ConfigError::Invalid(vec![ConfigKeyError::new(
                    "include",
                    "(not set)",
                    "include = \"calibration.toml\" (the workcell's calibration, relative to this file), or an \
                     inline [calibration] table",
                )]));
            }
        };

        let ruckig = file.ruckig;
        let mut projection = file.projection;
        let mut ik = file.ik;
        let mut supervisor = file.supervisor;
        let enable = file.enable;

        // One source per value: a copy written elsewhere must agree with it.
        let mut same = |copy_key: &str, copy: f64, source_key: &str, source: f64| {
            if is_set(&table, copy_key) && copy != source {
                problems.push(ConfigKeyError::new(
                    copy_key,
                    copy,
                    format!(
                        "{source} (the value of {source_key}): both are one setting; write it once, as \
                         {source_key}, and leave {copy_key} out"
                    ),
                ));
            }
        };
        same(
            "projection.ruckig_velocity_rad_s",
            projection.ruckig_velocity_rad_s,
            "ruckig.velocity_rad_s",
            ruckig.velocity_rad_s,
        );
        same(
            "projection.ruckig_accel_rad_s2",
            projection.ruckig_accel_rad_s2,
            "ruckig.accel_rad_s2",
            ruckig.accel_rad_s2,
        );
        same("projection.ruckig_jerk_rad_s3", projection.ruckig_jerk_rad_s3, "ruckig.jerk_rad_s3", ruckig.jerk_rad_s3);
        same(
            "projection.hardware_velocity_max_rad_s",
            projection.hardware_velocity_max_rad_s,
            "ruckig.hardware_velocity_max_rad_s",
            ruckig.hardware_velocity_max_rad_s,
        );
        if let Some(stop_jerk) = projection.stop_jerk_rad_s3 {
            same("projection.stop_jerk_rad_s3", stop_jerk, "ruckig.stop_jerk_rad_s3", ruckig.stop_jerk());
        }
        same("ik.v_max_rad_s", ik.v_max_rad_s, "ruckig.velocity_rad_s", ruckig.velocity_rad_s);
        same(
            "supervisor.startup.fresh_feedback_s",
            supervisor.startup.fresh_feedback_s,
            "enable.fresh_feedback_s",
            enable.fresh_feedback_s,
        );
        if is_set(&table, "supervisor.shutdown") {
            problems.push(ConfigKeyError::new(
                "supervisor.shutdown",
                "(a table)",
                "the shutdown settings at the top level, as [shutdown] (SPEC's shutdown.park_enabled, …)",
            ));
        }

        projection.ruckig_velocity_rad_s = ruckig.velocity_rad_s;
        projection.ruckig_accel_rad_s2 = ruckig.accel_rad_s2;
        projection.ruckig_jerk_rad_s3 = ruckig.jerk_rad_s3;
        projection.hardware_velocity_max_rad_s = ruckig.hardware_velocity_max_rad_s;
        projection.stop_jerk_rad_s3 = ruckig.stop_jerk_rad_s3;
        ik.v_max_rad_s = ruckig.velocity_rad_s;
        supervisor.shutdown = file.shutdown;
        supervisor.startup.fresh_feedback_s = enable.fresh_feedback_s;

        // hil_mock's defaults written out, so the resolved config says what the simulated arms report.
        let mut mock = file.mock;
        let follower = FollowerConfig::default();
        mock.firmware.get_or_insert_with(|| follower.firmware.to_string());
        for arm in [&mut mock.left, &mut mock.right] {
            arm.initial_q_rad.get_or_insert(follower.initial_q_rad);
        }

        let mut policy = file.policy;
        policy.model_contract = policy.model_contract.map(|p| includes.resolve(&p));
        policy.replay_path = policy.replay_path.map(|p| includes.resolve(&p));
        let mut kinematics = file.kinematics;
        kinematics.urdf_path = kinematics.urdf_path.map(|p| includes.resolve(&p));

        // The commissioning profile is read with the config, so that a broken one stops `hvla check` and every
        // start, not only the supervisor's later use of it.
        let firmware_profile = file.firmware_profile.as_ref().map(|p| includes.resolve(Path::new(p)));
        let mut commissioning = [None, None];
        if let Some(path) = &firmware_profile {
            match crate::commission::profile::FirmwareProfileFile::load(path) {
                Ok(f) => {
                    commissioning = [
                        f.left.as_ref().and_then(|a| a.commissioning_profile()),
                        f.right.as_ref().and_then(|a| a.commissioning_profile()),
                    ]
                }
                Err(e) => problems.push(ConfigKeyError::new(
                    "firmware_profile",
                    format!("\"{}\"", path.display()),
                    format!("a firmware profile that loads ({e})"),
                )),
            }
        }

        let config = Config {
            control: file.control,
            buses: file.buses,
            mock,
            policy,
            executor: file.executor,
            ruckig,
            projection,
            collision: file.collision,
            ik,
            supervisor,
            enable,
            gripper: file.gripper,
            telemetry: file.telemetry,
            kinematics,
            teleop: file.teleop,
            cameras: file.cameras,
            calibration,
            firmware_profile,
            commissioning,
        };
        problems.extend(config.problems());
        if problems.is_empty() { Ok(config) } else { Err(ConfigError::Invalid(problems)) }
    }

    /// The commissioning profiles of `[left, right]` (`firmware_profile`), for the supervisor and the start-up gates.
    pub fn commissioning_profiles(&self) -> [Option<CommissioningProfile>; 2] {
        self.commissioning
    }

    /// Every problem of this config (empty when it is valid): each section, then the checks across sections.
    pub fn problems(&self) -> Vec<ConfigKeyError> {
        checks::problems(self)
    }

    /// Validates this config (for one built or changed in code).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let problems = self.problems();
        if problems.is_empty() { Ok(()) } else { Err(ConfigError::Invalid(problems)) }
    }

    /// What the config implies: the tick period, v_hw, the per-class influence distances, the latency budget.
    pub fn derived(&self) -> Result<Derived, ConfigError> {
        checks::derived(self).map_err(|e| ConfigError::Invalid(vec![e]))
    }

    /// The resolved config as TOML (loads back into the same `Config`), with the derived values as comments.
    /// `origin` names where it came from in the header.
    pub fn to_resolved_toml(&self, origin: &str) -> Result<String, String> {
        render::resolved_toml(self, origin)
    }

    /// Both follower buses are in-process (`mem:`): the run builds hil_mock's world from `[mock]`.
    pub fn in_process(&self) -> bool {
        self.buses.in_process()
    }

    /// What the demo backend is told about the buses: only the in-process world is certainly simulated (hvla
    /// cannot tell a socketcand server of `hvla mock` from one in front of real arms).
    pub fn bus_kind(&self) -> hvla_policy::backends::demo::BusKind {
        use hvla_policy::backends::demo::BusKind;
        if self.in_process() { BusKind::Simulated } else { BusKind::Real }
    }

    /// The world in the third-person camera's frame.
    pub fn cam_T_world(&self) -> Isometry3<f64> {
        self.calibration.cam_T_world.isometry()
    }

    /// An arm's base in the world.
    pub fn world_T_base(&self, arm: ArmSide) -> Isometry3<f64> {
        match arm {
            ArmSide::Left => self.calibration.left.world_T_base.isometry(),
            ArmSide::Right => self.calibration.right.world_T_base.isometry(),
        }
    }

    /// An arm's base in the third-person camera's frame (what the action space's poses are relative to).
    pub fn cam_T_base(&self, arm: ArmSide) -> Isometry3<f64> {
        self.cam_T_world() * self.world_T_base(arm)
    }

    /// `cam_T_base` of both arms, `[left, right]` (the policy runner's input).
    pub fn cam_T_bases(&self) -> [Isometry3<f64>; 2] {
        [self.cam_T_base(ArmSide::Left), self.cam_T_base(ArmSide::Right)]
    }

    /// The safety layer's workcell.
    pub fn workcell(&self) -> Workcell {
        Workcell {
            world_T_base: [self.world_T_base(ArmSide::Left), self.world_T_base(ArmSide::Right)],
            cam_T_world: self.cam_T_world(),
        }
    }

    /// The driver's "Entering Holding" settings (the gripper holds at `gripper.close_effort_n_m`).
    pub fn enable_config(&self) -> hvla_drivers::arm::EnableConfig {
        self.enable.to_driver(self.gripper.close_effort_n_m)
    }

    /// The arm model for a zero variant, from `kinematics.urdf_path` or the compiled-in asset.
    pub fn arm_model(&self, variant: ZeroVariant) -> Result<ArmModel, KinematicsError> {
        let kinematics = self.kinematics.kinematics_config();
        match &self.kinematics.urdf_path {
            Some(path) => ArmModel::from_urdf_file(path, variant, &kinematics),
            None => ArmModel::from_urdf_str(BUNDLED_URDF, variant, &kinematics),
        }
    }
}

/// Merges `over` into `base`: tables recursively, every other value replaced.
fn merge_tables(base: &mut toml::Table, over: &toml::Table) {
    for (key, value) in over {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}
