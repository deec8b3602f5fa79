//! `hvla dataset label DIR [--config CONFIG]`: recomputes what depends on the calibration, `eef_pose_cam_state` (the
//! model's `u`) and the key-action labels, from the joint columns with FK and the calibration in CONFIG, and records
//! the calibration's hash in each episode's `meta/hvla` file.
//!
//! Everything else stays as recorded: the other columns are written back with the values read (the parquet file is
//! rewritten, its contents equal), the videos are not touched. The joints are the recorded float32 values, so a
//! relabel under the recording's own calibration reproduces the recorded `u` to float32 rounding, not bit for bit.
//!
//! Crash safety: every episode is computed in memory first, so a bad episode stops the command before anything is
//! written. Then per episode the data file (temp + fsync + rename), then its `meta/hvla` file, and last the LeRobot
//! meta files. Interrupted, the dataset is valid at every point (each file is old or new, never torn) and running
//! the command again finishes it: it is idempotent.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value, json};

use super::{Recorded, camera_frame_u, episode_models};
use crate::calibrate_cmd::calibration_hash;
use crate::config::Config;
use crate::recorder::format::{self, FeatureStats, Table, table_stats};
use crate::recorder::store::{Dataset, write_atomic};

/// The columns `label` rewrites; every other column is left as recorded.
pub const RELABELED_COLUMNS: [&str; 3] = ["eef_pose_cam_state", "key_action_left", "key_action_right"];

/// What a relabel did.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelSummary {
    pub episodes: usize,
    pub calibration_hash: String,
    /// The largest change of a TCP position in `eef_pose_cam_state` over all frames, m.
    pub max_position_change_m: f64,
}

struct Relabeled {
    episode_index: u64,
    table: Table,
    stats: BTreeMap<String, FeatureStats>,
    sidecar: Value,
}

/// Relabels every episode of `root` under `config`'s calibration.
pub fn label_dataset(root: &Path, config: &Config, firmware: Option<&str>) -> Result<LabelSummary, String> {
    let recorded = Recorded::open(root)?;
    let hash = calibration_hash(config);
    let calibration_text = toml::to_string(&config.calibration)
        .map(|t| format!("# [calibration] as hvla dataset label applied it\n{t}"))
        .map_err(|e| format!("the calibration does not serialize: {e}"))?;
    let mut out = Vec::with_capacity(recorded.episodes.len());
    let mut max_change = 0.0f64;
    for ep in &recorded.episodes {
        let e = ep.episode_index;
        let (side, mut raw) = recorded.sidecar(e)?;
        let mut table = recorded.table(e)?;
        let models = episode_models(config, &side, firmware)?;
        let u = camera_frame_u(&table, config, &models).map_err(|err| format!("episode {e}: {err}"))?;
        for (old, new) in table.cam_u().iter().zip(&u) {
            for arm in [0, 7] {
                let d = (0..3).map(|i| (old[arm + i] - new[arm + i]).powi(2)).sum::<f64>().sqrt();
                max_change = max_change.max(d);
            }
        }
        table.set_cam_u(&u);
        let labels = hvla_policy::labels::label_episode(&u).map_err(|err| format!("episode {e}: {err}"))?;
        table.set_key_actions(&labels.labels);
        let mut stats = side.stats.clone();
        let fresh = table_stats(&table);
        for key in RELABELED_COLUMNS {
            if let Some(s) = fresh.get(key) {
                stats.insert(key.to_owned(), s.clone());
            }
        }
        let previous = side.metadata.calibration_hash.clone();
        raw["metadata"]["calibration_hash"] = json!(hash);
        raw["metadata"]["calibration_text"] = json!(calibration_text);
        raw["stats"] = serde_json::to_value(&stats).map_err(|err| format!("episode {e}: {err}"))?;
        // Why the labels are not the recorder's: kept beside the metadata, which typed readers ignore.
        raw["relabeled"] = json!({
            "by": "hvla dataset label",
            "columns": RELABELED_COLUMNS,
            "previous_calibration_hash": previous,
        });
        out.push(Relabeled { episode_index: e, table, stats, sidecar: raw });
    }

    // Everything computed: now write, each file atomically.
    let mut episode_stats = Vec::with_capacity(out.len());
    let mut episodes = recorded.episodes.clone();
    let video_keys: Vec<String> = recorded.cameras.iter().map(|c| format::video_key(*c)).collect();
    for (r, ep) in out.iter().zip(episodes.iter_mut()) {
        write_atomic(&recorded.data_path(r.episode_index), |f, p| format::write_table(f, p, &r.table))?;
        write_atomic(&recorded.sidecar_path(r.episode_index), |f, p| {
            let text = serde_json::to_string_pretty(&r.sidecar).map_err(|e| format!("{}: {e}", p.display()))?;
            std::io::Write::write_all(&mut &*f, text.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))
        })?;
        ep.stats =
            r.stats.iter().filter(|(k, _)| !video_keys.contains(k)).map(|(k, v)| (k.clone(), v.clone())).collect();
        episode_stats.push(r.stats.clone());
    }
    let videos = match out.first() {
        Some(r) => recorded.sidecar(r.episode_index)?.0.videos,
        None => Vec::new(),
    };
    let dataset = Dataset {
        root: recorded.root.clone(),
        fps: recorded.fps,
        cameras: recorded.cameras.clone(),
        features: recorded.features.clone(),
        tasks: recorded.tasks.clone(),
        episodes,
        episode_stats,
        videos,
    };
    dataset.write_meta()?;
    Ok(LabelSummary { episodes: out.len(), calibration_hash: hash, max_position_change_m: max_change })
}
