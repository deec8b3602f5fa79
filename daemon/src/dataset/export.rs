//! `hvla dataset export DIR --format v2.1 | hdf5 --out OUT`: the recorded v3.0 dataset in the layouts other tools
//! read. The source is only read.
//!
//! **LeRobot v2.1** (ecosystem.md section 1.2; what the RoboCOIN toolkit, a LeRobot 0.3.4 fork, and LeRobot ≤ 0.3
//! load): one data file and one mp4 per camera per episode, as hvla already records them, so both are copied byte
//! for byte under the v2.1 names (`data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`,
//! `videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4`); `info.json` with
//! `codebase_version` v2.1, `total_chunks` and `total_videos`; the metadata as JSON lines (`episodes.jsonl`,
//! `tasks.jsonl`, `episodes_stats.jsonl` with min/max/mean/std/count per feature, from which v2.1 aggregates the
//! global stats at load).
//!
//! **HDF5** (Cobot Magic / ALOHA, ecosystem.md section 1.4): see [`super::hdf5`], behind the `export-hdf5` feature.
//!
//! OUT is built under `OUT.partial` (each file fsync'd) and renamed to OUT at the end, so OUT either is a whole
//! export or does not exist; a failed export removes its `.partial` directory.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use super::Recorded;
use crate::recorder::format::{self, CHUNKS_SIZE};
use crate::recorder::store::{PARTIAL, commit, write_atomic};

/// The LeRobot version of the v2.1 export.
pub const V21_CODEBASE_VERSION: &str = "v2.1";
/// v2.1's path templates (LeRobot 0.3's defaults).
pub const V21_DATA_PATH: &str = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
pub const V21_VIDEO_PATH: &str = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4";

/// The export formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// LeRobot v2.1 (RoboCOIN's toolkit, LeRobot ≤ 0.3).
    #[value(name = "v2.1")]
    V21,
    /// Cobot Magic / ALOHA HDF5, one episode_N.hdf5 per episode (feature export-hdf5).
    Hdf5,
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportSummary {
    pub out: PathBuf,
    pub episodes: usize,
    pub files: usize,
}

/// Exports `root` to `out` in `format`.
pub fn export_dataset(
    root: &Path,
    format: ExportFormat,
    out: &Path,
    ffmpeg: &Path,
    ffprobe: &Path,
) -> Result<ExportSummary, String> {
    let recorded = Recorded::open(root)?;
    if out.exists() {
        return Err(format!("{} exists: export into a new directory (nothing is overwritten)", out.display()));
    }
    let tmp = partial_dir(out);
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| {
            format!("cannot remove {} (left by an earlier export) ({e}); delete it by hand", tmp.display())
        })?;
    }
    fs::create_dir_all(&tmp).map_err(|e| format!("cannot create {} ({e}); check the path", tmp.display()))?;
    let result = match format {
        ExportFormat::V21 => export_v21(&recorded, &tmp),
        ExportFormat::Hdf5 => export_hdf5(&recorded, &tmp, ffmpeg, ffprobe),
    };
    match result {
        Ok(files) => {
            fs::rename(&tmp, out).map_err(|e| format!("cannot rename {} to {} ({e})", tmp.display(), out.display()))?;
            if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
                fs::File::open(parent)
                    .and_then(|d| d.sync_all())
                    .map_err(|e| format!("cannot fsync {} ({e})", parent.display()))?;
            }
            Ok(ExportSummary { out: out.to_path_buf(), episodes: recorded.episodes.len(), files })
        }
        Err(e) => {
            let _ = fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

fn partial_dir(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(PARTIAL);
    PathBuf::from(s)
}

/// Copies `from` to `to` via `to.partial`, fsync'd and renamed.
fn copy_file(from: &Path, to: &Path) -> Result<(), String> {
    let dir = to.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(|e| format!("cannot create {} ({e})", dir.display()))?;
    let tmp = crate::recorder::store::partial_path(to);
    fs::copy(from, &tmp).map_err(|e| format!("cannot copy {} to {} ({e})", from.display(), tmp.display()))?;
    commit(&tmp, to)
}

fn write_text(path: &Path, text: &str) -> Result<(), String> {
    write_atomic(path, |f, p| {
        std::io::Write::write_all(&mut &*f, text.as_bytes()).map_err(|e| format!("{}: {e}", p.display()))
    })
}

/// A stats entry as v2.1's `episodes_stats.jsonl` holds it: min, max, mean, std, count (a video's `(3, 1, 1)`).
fn v21_stats(stats: &format::FeatureStats, video: bool) -> Value {
    let mut full = format::stats_json(stats, video);
    if let Value::Object(m) = &mut full {
        m.retain(|k, _| ["min", "max", "mean", "std", "count"].contains(&k.as_str()));
    }
    full
}

fn export_v21(recorded: &Recorded, out: &Path) -> Result<usize, String> {
    let mut files = 0;
    let video_keys: Vec<String> = recorded.cameras.iter().map(|c| format::video_key(*c)).collect();
    let mut episodes_jsonl = String::new();
    let mut stats_jsonl = String::new();
    for ep in &recorded.episodes {
        let e = ep.episode_index;
        let chunk = e / CHUNKS_SIZE;
        copy_file(&recorded.data_path(e), &out.join(format!("data/chunk-{chunk:03}/episode_{e:06}.parquet")))?;
        files += 1;
        for (camera, key) in recorded.cameras.iter().zip(&video_keys) {
            let to = out.join(format!("videos/chunk-{chunk:03}/{key}/episode_{e:06}.mp4"));
            copy_file(&recorded.video_path(*camera, e), &to)?;
            files += 1;
        }
        episodes_jsonl.push_str(&json!({"episode_index": e, "tasks": ep.tasks, "length": ep.length}).to_string());
        episodes_jsonl.push('\n');
        let (side, _) = recorded.sidecar(e)?;
        let mut stats = serde_json::Map::new();
        // In info.json's feature order, videos included, as LeRobot 0.3 writes them.
        let keys = recorded.features.iter().map(|f| f.key.clone()).chain(video_keys.iter().cloned());
        for key in keys {
            let s = side.stats.get(&key).ok_or_else(|| {
                format!("episode {e}: its meta/hvla file has no stats for {key}; run hvla dataset check")
            })?;
            stats.insert(key.clone(), v21_stats(s, video_keys.contains(&key)));
        }
        stats_jsonl.push_str(&json!({"episode_index": e, "stats": stats}).to_string());
        stats_jsonl.push('\n');
    }
    let tasks_jsonl: String =
        recorded.tasks.iter().enumerate().map(|(i, t)| format!("{}\n", json!({"task_index": i, "task": t}))).collect();
    write_text(&out.join("meta/episodes.jsonl"), &episodes_jsonl)?;
    write_text(&out.join("meta/tasks.jsonl"), &tasks_jsonl)?;
    write_text(&out.join("meta/episodes_stats.jsonl"), &stats_jsonl)?;
    let n = recorded.episodes.len() as u64;
    let mut info = recorded.info.clone();
    if let Value::Object(m) = &mut info {
        m.insert("codebase_version".into(), json!(V21_CODEBASE_VERSION));
        m.insert("total_chunks".into(), json!(n.div_ceil(CHUNKS_SIZE)));
        m.insert("total_videos".into(), json!(n * video_keys.len() as u64));
        m.insert("data_path".into(), json!(V21_DATA_PATH));
        m.insert("video_path".into(), if video_keys.is_empty() { Value::Null } else { json!(V21_VIDEO_PATH) });
        // v3.0's file-size limits have no meaning in a one-file-per-episode layout.
        m.remove("data_files_size_in_mb");
        m.remove("video_files_size_in_mb");
    }
    let text = serde_json::to_string_pretty(&info).map_err(|e| format!("info.json: {e}"))?;
    write_text(&out.join("meta/info.json"), &text)?;
    Ok(files + 4)
}

#[cfg(feature = "export-hdf5")]
fn export_hdf5(recorded: &Recorded, out: &Path, ffmpeg: &Path, ffprobe: &Path) -> Result<usize, String> {
    super::hdf5::export(recorded, out, ffmpeg, ffprobe)
}

#[cfg(not(feature = "export-hdf5"))]
fn export_hdf5(_: &Recorded, _: &Path, _: &Path, _: &Path) -> Result<usize, String> {
    Err(HDF5_MISSING.into())
}

/// What `--format hdf5` says in a build without the feature.
pub const HDF5_MISSING: &str = "this hvla was built without HDF5 export: install the HDF5 C library (Debian: apt-get \
     install libhdf5-dev) and rebuild with `cargo build --release -p hvla-daemon --features export-hdf5`";
