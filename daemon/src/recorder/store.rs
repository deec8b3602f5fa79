//! The dataset directory and its crash safety (SPEC section 8): every file is written under a temp name
//! (`….partial`), fsync'd and renamed; an episode's commit point is the rename of its data file, and the meta files
//! are rewritten after it. On opening, leftovers of a crash are recovered or deleted, and logged.
//!
//! The order of one save: each camera's mp4 `.partial` → fsync → rename; the episode's `meta/hvla` file; the data
//! parquet `.partial` → fsync → rename (from here on the episode is saved); then `tasks.parquet`, the episodes
//! parquet, `stats.json` and `info.json`, each temp + fsync + rename. So after a crash at any point:
//! - a final data file not in the episodes parquet has its videos and its `meta/hvla` file: it is added back;
//! - a `.partial` data file with a valid footer whose videos and `meta/hvla` file exist is finalized the same way;
//! - anything else of an episode that is not saved (partial or orphaned videos, a torn data file) is deleted.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};

use hvla_drivers::camera::CameraName;
use serde::{Deserialize, Serialize};

use super::format::{
    self, EpisodeRow, Feature, FeatureStats, Table, VideoInfo, VideoRef, aggregate_stats, chunk_file, stats_json,
};
use super::records::{EpisodeMetadata, RolloutRecord};

/// The suffix of files not yet committed.
pub const PARTIAL: &str = ".partial";

/// One camera's accounting for one episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraEpisodeStats {
    pub camera: String,
    /// Grid slots filled with the previous frame again (no frame within ±0.5/fps).
    pub dup_frames: u64,
    /// Frames delivered (or lost by the camera: sequence gaps) in the episode that no slot used.
    pub dropped_frames: u64,
    /// Frames the recorder never saw because the camera ring was full.
    pub ring_dropped: u64,
}

/// `meta/hvla/episode-NNNNNN.json`: what LeRobot's files have no place for, and what recovery needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSidecar {
    pub episode_index: u64,
    pub task: String,
    pub length: u64,
    pub fps: u32,
    pub t_start_ns: u64,
    /// The global `index` of the episode's first row.
    pub dataset_from_index: u64,
    pub cameras: Vec<CameraEpisodeStats>,
    /// State records lost because the state ring was full.
    pub state_ring_dropped: u64,
    /// Rollout records lost because their ring was full.
    pub rollout_ring_dropped: u64,
    pub metadata: EpisodeMetadata,
    /// For rollouts: each chunk's obs_id, sequence, time and key-action.
    pub rollout: Vec<RolloutRecord>,
    pub videos: Vec<VideoInfo>,
    /// Every feature's statistics, videos included.
    pub stats: BTreeMap<String, FeatureStats>,
}

/// Writes `path` via `path.partial`: `write` fills the file, which is fsync'd, renamed and its directory fsync'd.
pub fn write_atomic(path: &Path, write: impl FnOnce(&File, &Path) -> Result<(), String>) -> Result<(), String> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let tmp = partial_path(path);
    let file = File::create(&tmp)
        .map_err(|e| format!("cannot create {}: {e}; check the disk and permissions", tmp.display()))?;
    write(&file, &tmp)?;
    file.sync_all().map_err(|e| format!("cannot fsync {}: {e}", tmp.display()))?;
    drop(file);
    commit(&tmp, path)
}

/// `path` + `.partial`.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(PARTIAL);
    PathBuf::from(s)
}

/// fsyncs `tmp`, renames it to `path` and fsyncs the directory, so the rename survives a power loss.
pub fn commit(tmp: &Path, path: &Path) -> Result<(), String> {
    File::open(tmp).and_then(|f| f.sync_all()).map_err(|e| format!("cannot fsync {}: {e}", tmp.display()))?;
    fs::rename(tmp, path).map_err(|e| format!("cannot rename {} to {}: {e}", tmp.display(), path.display()))?;
    if let Some(dir) = path.parent() {
        File::open(dir).and_then(|d| d.sync_all()).map_err(|e| format!("cannot fsync {}: {e}", dir.display()))?;
    }
    Ok(())
}

/// A dataset being recorded into.
#[derive(Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub fps: u32,
    pub cameras: Vec<CameraName>,
    pub features: Vec<Feature>,
    pub tasks: Vec<String>,
    pub episodes: Vec<EpisodeRow>,
    /// Per episode (same order), every feature's stats, videos included.
    pub episode_stats: Vec<BTreeMap<String, FeatureStats>>,
    pub videos: Vec<VideoInfo>,
}

/// What opening found and did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Recovery {
    /// Episodes whose data was saved but whose meta files were not rewritten: added back.
    pub recovered: Vec<u64>,
    /// Files of unsaved episodes that were deleted.
    pub deleted: Vec<PathBuf>,
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, String> {
    let text = fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{} is not valid: {e}", path.display()))
}

/// All files under `dir` (recursively), sorted.
fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, out);
        } else {
            out.push(p);
        }
    }
    out.sort();
}

/// The episode index a `…/chunk-CCC/file-FFF.ext` path names.
fn episode_of(path: &Path) -> Option<u64> {
    let name = path.file_name()?.to_str()?;
    let file: u64 = name.strip_prefix("file-")?.split('.').next()?.parse().ok()?;
    let chunk: u64 = path.parent()?.file_name()?.to_str()?.strip_prefix("chunk-")?.parse().ok()?;
    Some(chunk * format::CHUNKS_SIZE + file)
}

impl Dataset {
    /// Opens `root` (creating it if needed), checks it was recorded with this fps and these cameras, and recovers
    /// what a crash left.
    pub fn open(root: &Path, fps: u32, cameras: &[CameraName]) -> Result<(Dataset, Recovery), String> {
        fs::create_dir_all(root.join("meta")).map_err(|e| {
            format!("cannot create the dataset at {}: {e}; check the path and permissions", root.display())
        })?;
        let mut ds = Dataset {
            root: root.to_path_buf(),
            fps,
            cameras: cameras.to_vec(),
            features: format::features(cameras),
            tasks: Vec::new(),
            episodes: Vec::new(),
            episode_stats: Vec::new(),
            videos: Vec::new(),
        };
        let info_path = root.join("meta/info.json");
        if info_path.exists() {
            let info: serde_json::Value = read_json(&info_path)?;
            let their_fps = info.get("fps").and_then(serde_json::Value::as_u64);
            if their_fps != Some(u64::from(fps)) {
                return Err(format!(
                    "{} was recorded at {their_fps:?} fps, not {fps}: record into another directory or set fps to match",
                    root.display()
                ));
            }
            let episodes_path = root.join("meta/episodes/chunk-000/file-000.parquet");
            if episodes_path.exists() {
                ds.episodes = format::read_episodes(&episodes_path)?;
            }
            for c in cameras {
                let key = format::video_key(*c);
                let declared = info.get("features").and_then(|f| f.get(&key)).is_some();
                if !ds.episodes.is_empty() && !declared {
                    return Err(format!(
                        "{} has no {key}: it was recorded with other cameras; record into another directory",
                        root.display()
                    ));
                }
            }
            let tasks_path = root.join("meta/tasks.parquet");
            if tasks_path.exists() {
                ds.tasks = format::read_tasks(&tasks_path)?;
            }
            let video_keys: Vec<String> = cameras.iter().map(|c| format::video_key(*c)).collect();
            for ep in &mut ds.episodes {
                let side: EpisodeSidecar = read_json(&root.join(format::episode_meta_rel_path(ep.episode_index)))?;
                if ds.videos.is_empty() {
                    ds.videos = side.videos.clone();
                }
                // The episodes parquet's stats columns are not read back; without them the next write_meta would
                // drop them, so they come from the meta/hvla file (which has them all).
                ep.stats = side
                    .stats
                    .iter()
                    .filter(|(k, _)| !video_keys.contains(k))
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect();
                ds.episode_stats.push(side.stats);
            }
        }
        let recovery = ds.recover()?;
        if !recovery.recovered.is_empty() || !info_path.exists() {
            ds.write_meta()?;
        }
        Ok((ds, recovery))
    }

    /// The index the next episode gets.
    pub fn next_episode_index(&self) -> u64 {
        self.episodes.len() as u64
    }

    /// Rows in the dataset (the next episode's first global `index`).
    pub fn total_frames(&self) -> u64 {
        self.episodes.iter().map(|e| e.length).sum()
    }

    /// The task's index, adding it if new.
    pub fn task_index(&mut self, task: &str) -> u64 {
        match self.tasks.iter().position(|t| t == task) {
            Some(i) => i as u64,
            None => {
                self.tasks.push(task.to_owned());
                (self.tasks.len() - 1) as u64
            }
        }
    }

    fn recover(&mut self) -> Result<Recovery, String> {
        let mut rec = Recovery::default();
        let mut files = Vec::new();
        walk(&self.root.join("data"), &mut files);
        let next = self.next_episode_index();
        // Data files of episodes after the last one in the meta files, in index order.
        let mut candidates: Vec<(u64, PathBuf)> = files
            .iter()
            .filter_map(|p| {
                let e = episode_of(p)?;
                (e >= next).then(|| (e, p.clone()))
            })
            .collect();
        candidates.sort();
        for (e, path) in candidates {
            if e != self.next_episode_index() {
                continue; // a gap: never happens with sequential saves; left for the cleanup below
            }
            match self.try_recover(e, &path) {
                Ok(()) => {
                    tracing::warn!(
                        episode = e,
                        "recovered episode {e}: its data was saved but the meta files were not updated"
                    );
                    rec.recovered.push(e);
                }
                Err(why) => tracing::warn!(episode = e, "episode {e} cannot be recovered ({why}); deleting its files"),
            }
        }
        // Whatever now belongs to no saved episode goes.
        let saved = self.next_episode_index();
        let mut all = Vec::new();
        for dir in ["data", "videos", "meta"] {
            walk(&self.root.join(dir), &mut all);
        }
        for p in all {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let orphan = if name.ends_with(PARTIAL) {
                true
            } else if p.starts_with(self.root.join("meta/hvla")) {
                name.strip_prefix("episode-")
                    .and_then(|s| s.strip_suffix(".json"))
                    .and_then(|s| s.parse::<u64>().ok())
                    .is_some_and(|e| e >= saved)
            } else if p.starts_with(self.root.join("data")) || p.starts_with(self.root.join("videos")) {
                episode_of(&p).is_some_and(|e| e >= saved)
            } else {
                false
            };
            if orphan {
                match fs::remove_file(&p) {
                    Ok(()) => {
                        tracing::warn!(path = %p.display(), "deleted {} (left by an episode that was not saved)", p.display());
                        rec.deleted.push(p);
                    }
                    Err(e) => return Err(format!("cannot delete {}: {e}; delete it by hand", p.display())),
                }
            }
        }
        Ok(rec)
    }

    fn try_recover(&mut self, e: u64, path: &Path) -> Result<(), String> {
        let side: EpisodeSidecar = read_json(&self.root.join(format::episode_meta_rel_path(e)))?;
        let (table, _) = format::read_table(path)?;
        if table.rows() as u64 != side.length {
            return Err(format!(
                "{} has {} rows, its meta/hvla file says {}",
                path.display(),
                table.rows(),
                side.length
            ));
        }
        let mut video_tmp = Vec::new();
        for c in &self.cameras {
            let v = self.root.join(format::video_rel_path(&format::video_key(*c), e));
            if !v.exists() {
                let tmp = partial_path(&v);
                if !tmp.exists() {
                    return Err(format!("{} is missing", v.display()));
                }
                video_tmp.push((tmp, v));
            }
        }
        for (tmp, v) in video_tmp {
            commit(&tmp, &v)?;
        }
        if path.to_string_lossy().ends_with(PARTIAL) {
            let final_path = PathBuf::from(path.to_string_lossy().trim_end_matches(PARTIAL).to_owned());
            commit(path, &final_path)?;
        }
        let task_index = self.task_index(&side.task);
        let _ = task_index;
        if self.videos.is_empty() {
            self.videos = side.videos.clone();
        }
        self.push_episode(&side);
        Ok(())
    }

    fn push_episode(&mut self, side: &EpisodeSidecar) {
        let (chunk, file) = chunk_file(side.episode_index);
        let to_s = side.length as f64 / f64::from(self.fps);
        let videos = self
            .cameras
            .iter()
            .map(|c| VideoRef {
                key: format::video_key(*c),
                chunk_index: chunk,
                file_index: file,
                from_timestamp: 0.0,
                to_timestamp: to_s,
            })
            .collect();
        let video_keys: Vec<String> = self.cameras.iter().map(|c| format::video_key(*c)).collect();
        self.episodes.push(EpisodeRow {
            episode_index: side.episode_index,
            tasks: vec![side.task.clone()],
            length: side.length,
            data_chunk_index: chunk,
            data_file_index: file,
            dataset_from_index: side.dataset_from_index,
            dataset_to_index: side.dataset_from_index + side.length,
            videos,
            stats: side
                .stats
                .iter()
                .filter(|(k, _)| !video_keys.contains(k))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect(),
        });
        self.episode_stats.push(side.stats.clone());
    }

    /// Commits one episode: its videos (already encoded under temp names), the `meta/hvla` file, the data file,
    /// then the meta files.
    pub fn commit_episode(
        &mut self,
        side: EpisodeSidecar,
        table: &Table,
        videos: &[(CameraName, PathBuf)],
    ) -> Result<(), String> {
        let e = side.episode_index;
        for (camera, tmp) in videos {
            let path = self.root.join(format::video_rel_path(&format::video_key(*camera), e));
            commit(tmp, &path)?;
        }
        write_atomic(&self.root.join(format::episode_meta_rel_path(e)), |f, p| {
            let text = serde_json::to_string_pretty(&side).map_err(|e| format!("{}: {e}", p.display()))?;
            std::io::Write::write_all(&mut &*f, text.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))
        })?;
        write_atomic(&self.root.join(format::data_rel_path(e)), |f, p| format::write_table(f, p, table))?;
        // Saved from here on; the meta files follow.
        self.task_index(&side.task);
        if self.videos.is_empty() {
            self.videos = side.videos.clone();
        }
        self.push_episode(&side);
        self.write_meta()
    }

    /// Rewrites `tasks.parquet`, the episodes parquet, `stats.json` and `info.json` from what is in memory.
    pub fn write_meta(&self) -> Result<(), String> {
        let meta = self.root.join("meta");
        write_atomic(&meta.join("tasks.parquet"), |f, p| format::write_tasks(f, p, &self.tasks))?;
        if !self.episodes.is_empty() {
            write_atomic(&meta.join("episodes/chunk-000/file-000.parquet"), |f, p| {
                format::write_episodes(f, p, &self.episodes)
            })?;
        }
        let mut stats = serde_json::Map::new();
        let video_keys: Vec<String> = self.cameras.iter().map(|c| format::video_key(*c)).collect();
        let keys: Vec<String> = self.episode_stats.first().map(|s| s.keys().cloned().collect()).unwrap_or_default();
        for key in keys {
            let parts: Vec<&FeatureStats> = self.episode_stats.iter().filter_map(|s| s.get(&key)).collect();
            if let Some(agg) = aggregate_stats(&parts) {
                stats.insert(key.clone(), stats_json(&agg, video_keys.contains(&key)));
            }
        }
        write_json(&meta.join("stats.json"), &serde_json::Value::Object(stats))?;
        let info = format::info_json(
            self.fps,
            &self.features,
            &self.videos,
            self.episodes.len() as u64,
            self.total_frames(),
            self.tasks.len() as u64,
        );
        write_json(&meta.join("info.json"), &info)
    }
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), String> {
    write_atomic(path, |f, p| {
        let text = serde_json::to_string_pretty(value).map_err(|e| format!("{}: {e}", p.display()))?;
        std::io::Write::write_all(&mut &*f, text.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))
    })
}
