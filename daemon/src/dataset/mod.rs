//! `hvla dataset label | project | export` on a recorded LeRobot v3.0 dataset: the read side they share (info.json,
//! the episodes, each episode's data file and `meta/hvla` file) and the camera-frame state recomputed from the
//! joint columns with FK and a calibration.
//!
//! The recorder's files are the source of truth and these tools never lose them: `label` rewrites files only via
//! temp + fsync + rename, after every episode has been computed in memory; `project` and `export` only read.

pub mod export;
pub mod frames;
#[cfg(feature = "export-hdf5")]
pub mod hdf5;
pub mod label;
pub mod project;

use std::path::{Path, PathBuf};

use hvla_drivers::camera::CameraName;
use hvla_policy::DualVector;
use hvla_policy::action::{arm_u_from_base, dual};
use hvla_safety::firmware::FirmwareVersion;
use hvla_safety::kinematics::{ArmModel, ArmSide, ZeroVariant};
use serde_json::Value;

use crate::config::Config;
use crate::recorder::format::{self, Dtype, EpisodeRow, Feature, Table, Values};
use crate::recorder::store::{EpisodeSidecar, PARTIAL};

/// A recorded dataset as the tools read it (nothing is written by opening it).
#[derive(Debug)]
pub struct Recorded {
    pub root: PathBuf,
    pub info: Value,
    pub fps: u32,
    /// The cameras with a video feature, in [`CameraName::ALL`] order.
    pub cameras: Vec<CameraName>,
    /// The non-video features as `info.json` declares them (names included).
    pub features: Vec<Feature>,
    pub tasks: Vec<String>,
    pub episodes: Vec<EpisodeRow>,
}

impl Recorded {
    /// Reads `root`'s meta files. Refuses a directory with leftovers of an interrupted write (a recorder may still
    /// be writing it, or it needs recovery first).
    pub fn open(root: &Path) -> Result<Recorded, String> {
        let info_path = root.join("meta/info.json");
        let text = std::fs::read_to_string(&info_path).map_err(|e| {
            format!("cannot read {} ({e}): is {} a dataset recorded by hvla?", info_path.display(), root.display())
        })?;
        let info: Value =
            serde_json::from_str(&text).map_err(|e| format!("{} is not valid JSON: {e}", info_path.display()))?;
        if info.get("codebase_version").and_then(Value::as_str) != Some(format::CODEBASE_VERSION) {
            return Err(format!(
                "{} is codebase_version {:?}; these tools read the LeRobot v3.0 datasets hvla records",
                info_path.display(),
                info.get("codebase_version")
            ));
        }
        let fps = info.get("fps").and_then(Value::as_u64).and_then(|f| u32::try_from(f).ok()).unwrap_or(0);
        if fps == 0 {
            return Err(format!("{}: fps is missing or 0", info_path.display()));
        }
        let mut partials = Vec::new();
        for dir in ["data", "videos", "meta"] {
            find_partials(&root.join(dir), &mut partials);
        }
        if let Some(p) = partials.first() {
            return Err(format!(
                "{} is a leftover of an interrupted write ({} in all): if no recorder is writing {}, start the \
                 recorder on it once to recover or delete it, then run this again",
                p.display(),
                partials.len(),
                root.display()
            ));
        }
        let empty = serde_json::Map::new();
        let feats = info.get("features").and_then(Value::as_object).unwrap_or(&empty);
        let cameras: Vec<CameraName> =
            CameraName::ALL.into_iter().filter(|c| feats.contains_key(&format::video_key(*c))).collect();
        let mut features = Vec::new();
        for (key, f) in feats {
            let dtype = match f.get("dtype").and_then(Value::as_str) {
                Some("video") => continue,
                Some("float32") => Dtype::F32,
                Some("int64") => Dtype::I64,
                Some("bool") => Dtype::Bool,
                other => return Err(format!("{}: feature {key} has dtype {other:?}", info_path.display())),
            };
            let names: Vec<String> = f
                .get("names")
                .and_then(Value::as_array)
                .map(|n| n.iter().map(|x| x.as_str().unwrap_or_default().to_owned()).collect())
                .unwrap_or_default();
            features.push(Feature { key: key.clone(), dtype, names });
        }
        let tasks = format::read_tasks(&root.join("meta/tasks.parquet"))?;
        let episodes_path = root.join("meta/episodes/chunk-000/file-000.parquet");
        let episodes = if episodes_path.exists() { format::read_episodes(&episodes_path)? } else { Vec::new() };
        Ok(Recorded { root: root.to_path_buf(), info, fps, cameras, features, tasks, episodes })
    }

    /// The episode with index `e`.
    pub fn episode(&self, e: u64) -> Result<&EpisodeRow, String> {
        self.episodes.iter().find(|ep| ep.episode_index == e).ok_or_else(|| {
            format!("{} has no episode {e} (it has {} episodes, 0 to n−1)", self.root.display(), self.episodes.len())
        })
    }

    /// An episode's data file.
    pub fn data_path(&self, e: u64) -> PathBuf {
        self.root.join(format::data_rel_path(e))
    }

    /// An episode's video of `camera`.
    pub fn video_path(&self, camera: CameraName, e: u64) -> PathBuf {
        self.root.join(format::video_rel_path(&format::video_key(camera), e))
    }

    /// An episode's `meta/hvla` file path.
    pub fn sidecar_path(&self, e: u64) -> PathBuf {
        self.root.join(format::episode_meta_rel_path(e))
    }

    /// An episode's `meta/hvla` file, typed, and as JSON (so that a rewrite keeps keys hvla does not know).
    pub fn sidecar(&self, e: u64) -> Result<(EpisodeSidecar, Value), String> {
        let path = self.sidecar_path(e);
        let text = std::fs::read_to_string(&path).map_err(|err| format!("cannot read {} ({err})", path.display()))?;
        let raw: Value = serde_json::from_str(&text).map_err(|err| format!("{} is not JSON: {err}", path.display()))?;
        let typed: EpisodeSidecar =
            serde_json::from_value(raw.clone()).map_err(|err| format!("{} is not valid: {err}", path.display()))?;
        Ok((typed, raw))
    }

    /// An episode's data file as a table. Refuses a file with columns hvla cannot read back (a rewrite would lose
    /// them).
    pub fn table(&self, e: u64) -> Result<Table, String> {
        let path = self.data_path(e);
        let (table, skipped) = format::read_table(&path)?;
        if !skipped.is_empty() {
            return Err(format!(
                "{} has columns of types hvla does not handle ({}); it was not written by hvla's recorder",
                path.display(),
                skipped.join(", ")
            ));
        }
        Ok(table)
    }
}

fn find_partials(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let path = e.path();
        if path.is_dir() {
            find_partials(&path, out);
        } else if path.to_string_lossy().ends_with(PARTIAL) {
            out.push(path);
        }
    }
}

/// A column's f32 values (`dim` per row), or why not.
pub fn f32_column<'t>(table: &'t Table, key: &str, dim: usize) -> Result<&'t [f32], String> {
    match table.column(key) {
        Some((f, Values::F32(v))) if f.dim() == dim => Ok(v),
        Some((f, _)) => Err(format!("column {key} is {:?} × {}, expected float32 × {dim}", f.dtype, f.dim())),
        None => Err(format!("the data file has no column {key}")),
    }
}

/// The arm models for one episode, `[left, right]`: each arm's J2/J3 zero from the firmware version the episode
/// recorded, else `firmware` (the command's `--firmware`), else the in-process mock's firmware.
pub fn episode_models(config: &Config, side: &EpisodeSidecar, firmware: Option<&str>) -> Result<[ArmModel; 2], String> {
    let model = |arm: ArmSide| -> Result<ArmModel, String> {
        let version = side.metadata.firmware_versions[arm.index()]
            .clone()
            .or_else(|| firmware.map(str::to_owned))
            .or_else(|| config.in_process().then(|| config.mock.firmware.clone()).flatten())
            .ok_or_else(|| {
                format!(
                    "episode {} records no firmware version for the {} arm: pass --firmware VERSION (e.g. \
                     S-V1.8-6, what the arms ran when it was recorded); it selects the J2/J3 zero of the joint angles",
                    side.episode_index,
                    if arm == ArmSide::Left { "left" } else { "right" }
                )
            })?;
        let parsed: FirmwareVersion = version.parse().map_err(|e| format!("firmware version {version:?}: {e}"))?;
        config.arm_model(ZeroVariant::for_firmware(parsed)).map_err(|e| format!("the arm model did not load: {e}"))
    };
    Ok([model(ArmSide::Left)?, model(ArmSide::Right)?])
}

/// Each row's joints `[left q1..q6, right q1..q6]` from `observation.state` (joints then gripper per arm).
pub fn joints(table: &Table) -> Result<Vec<[[f64; 6]; 2]>, String> {
    let state = f32_column(table, "observation.state", 14)?;
    Ok(state
        .chunks_exact(14)
        .map(|r| [std::array::from_fn(|j| f64::from(r[j])), std::array::from_fn(|j| f64::from(r[7 + j]))])
        .collect())
}

/// The camera-frame state `u` of every row from the joints, FK and the calibration in `config`
/// (`cam_T_world · world_T_base · base_T_ee(q)`); the commanded gripper states are kept from the recorded
/// `eef_pose_cam_state` (they are the leader's command, not a function of the calibration).
#[allow(non_snake_case)] // cam_T_base: a frame name
pub fn camera_frame_u(table: &Table, config: &Config, models: &[ArmModel; 2]) -> Result<Vec<DualVector>, String> {
    let q = joints(table)?;
    let recorded = f32_column(table, "eef_pose_cam_state", 14)?;
    let cam_T_base = config.cam_T_bases();
    Ok(q.iter()
        .zip(recorded.chunks_exact(14))
        .map(|(q, old)| {
            let arm = |a: usize, g: f32| arm_u_from_base(&cam_T_base[a], &models[a].base_T_ee(&q[a]), f64::from(g));
            dual(&arm(0, old[6]), &arm(1, old[13]))
        })
        .collect())
}

/// The config named on the command line, or the compiled-in default (hil_mock's workcell).
pub fn load_config(path: Option<&Path>) -> Result<Config, String> {
    match path {
        Some(p) => Config::load(p).map_err(|e| e.to_string()),
        None => Ok(Config::default_in_process()),
    }
}
