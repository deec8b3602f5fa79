//! `hvla dataset check | label | project | export`: the recorded LeRobot v3.0 dataset checked against the rules its
//! loader relies on (here), relabeled under a new calibration, drawn on, exported (`crate::dataset`).
//!
//! The rules (ecosystem.md section 1.1): `timestamp = frame_index / fps` exactly, `frame_index` from 0 per episode,
//! `index` global and contiguous, the episodes parquet agreeing with the data files and `info.json`'s totals, one
//! video frame per row at a constant frame rate from PTS 0, and stats for every feature with the quantiles. Videos
//! are probed with `ffprobe` (a child process).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Subcommand};
use serde_json::Value;

use crate::dataset::export::{ExportFormat, export_dataset};
use crate::dataset::label::label_dataset;
use crate::dataset::load_config;
use crate::dataset::project::{ProjectOptions, project_episode};
use crate::recorder::format::{self, QUANTILES, Values};
use crate::recorder::store::PARTIAL;
use crate::recorder::video;

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Check a LeRobot v3.0 dataset: timestamps, frame counts (rows vs video frames), constant frame rate, stats,
    /// missing files, index contiguity, the episodes parquet vs the data files.
    ///
    /// Exit 0 when clean (prints a summary on stdout); exit 1 with each problem on its own line on stderr.
    Check(CheckArgs),
    /// Recompute the camera-frame state (eef_pose_cam_state, the model's u) and the key-action labels from the joint
    /// columns with FK and CONFIG's calibration, in place; records the calibration hash in each episode's
    /// meta/hvla file. Every other column and the videos stay as recorded. Not while a recorder writes to DIR.
    Label(LabelArgs),
    /// Draw the key-action targets and the TCP trail (from the joints, FK and CONFIG's calibration) on an episode's
    /// cam_high frames, one PNG per frame into PNG_DIR.
    Project(ProjectArgs),
    /// Export to LeRobot v2.1 (what the RoboCOIN toolkit reads) or the Cobot Magic / ALOHA HDF5 layout (builds with
    /// the export-hdf5 feature). OUT must not exist; DIR is only read.
    Export(ExportArgs),
}

#[derive(Debug, Args)]
pub struct LabelArgs {
    /// The dataset's root directory.
    pub dir: PathBuf,
    /// The daemon config whose calibration applies (default: the compiled-in in-process config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The arms' firmware version for episodes that recorded none (selects the J2/J3 zero), e.g. S-V1.8-6.
    #[arg(long)]
    pub firmware: Option<String>,
}

#[derive(Debug, Args)]
pub struct ProjectArgs {
    /// The dataset's root directory.
    pub dir: PathBuf,
    /// The episode index.
    #[arg(long)]
    pub episode: u64,
    /// Where the PNGs go (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// The daemon config whose calibration applies (default: the compiled-in in-process config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write every Nth frame.
    #[arg(long, default_value_t = 1)]
    pub step: usize,
    /// The arms' firmware version if the episode recorded none, e.g. S-V1.8-6.
    #[arg(long)]
    pub firmware: Option<String>,
    #[arg(long, default_value = "ffmpeg")]
    pub ffmpeg: PathBuf,
    #[arg(long, default_value = "ffprobe")]
    pub ffprobe: PathBuf,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The dataset's root directory.
    pub dir: PathBuf,
    #[arg(long, value_enum)]
    pub format: ExportFormat,
    /// The export's directory (must not exist).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value = "ffmpeg")]
    pub ffmpeg: PathBuf,
    #[arg(long, default_value = "ffprobe")]
    pub ffprobe: PathBuf,
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The dataset's root directory (the one holding meta/, data/ and videos/).
    pub dir: PathBuf,
    /// The ffprobe program used to count video frames.
    #[arg(long, default_value = "ffprobe")]
    pub ffprobe: PathBuf,
}

/// Runs `hvla dataset …`.
pub fn run(command: &DatasetCommand) -> ExitCode {
    match command {
        DatasetCommand::Check(args) => {
            let (summary, problems) = check_dataset(&args.dir, &args.ffprobe);
            if problems.is_empty() {
                println!("{}: ok ({summary})", args.dir.display());
                ExitCode::SUCCESS
            } else {
                for p in &problems {
                    eprintln!("{p}");
                }
                eprintln!("{}: {} problem(s)", args.dir.display(), problems.len());
                ExitCode::FAILURE
            }
        }
        DatasetCommand::Label(args) => report(
            "label",
            load_config(args.config.as_deref())
                .and_then(|config| label_dataset(&args.dir, &config, args.firmware.as_deref()))
                .map(|s| {
                    format!(
                        "{}: relabeled {} episodes under calibration {} (TCP positions moved by up to {:.1} mm)",
                        args.dir.display(),
                        s.episodes,
                        s.calibration_hash,
                        s.max_position_change_m * 1e3
                    )
                }),
        ),
        DatasetCommand::Project(args) => {
            let options = ProjectOptions {
                episode: args.episode,
                out: args.out.clone(),
                step: args.step,
                firmware: args.firmware.clone(),
                ffmpeg: args.ffmpeg.clone(),
                ffprobe: args.ffprobe.clone(),
            };
            report(
                "project",
                load_config(args.config.as_deref())
                    .and_then(|config| project_episode(&args.dir, &config, &options))
                    .map(|s| {
                        if s.stored_label_error_m > 1e-3 {
                            eprintln!(
                                "hvla dataset project: the stored key-action labels are up to {:.1} mm from this \
                                 calibration's: run hvla dataset label {} with this config",
                                s.stored_label_error_m * 1e3,
                                args.dir.display()
                            );
                        }
                        format!("wrote {} PNGs of episode {} to {}", s.pngs.len(), args.episode, args.out.display())
                    }),
            )
        }
        DatasetCommand::Export(args) => report(
            "export",
            export_dataset(&args.dir, args.format, &args.out, &args.ffmpeg, &args.ffprobe)
                .map(|s| format!("exported {} episodes ({} files) to {}", s.episodes, s.files, s.out.display())),
        ),
    }
}

fn report(what: &str, result: Result<String, String>) -> ExitCode {
    match result {
        Ok(line) => {
            println!("{line}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("hvla dataset {what}: {e}");
            ExitCode::FAILURE
        }
    }
}

fn fill_template(template: &str, chunk: u64, file: u64, video_key: &str) -> String {
    template
        .replace("{chunk_index:03d}", &format!("{chunk:03}"))
        .replace("{file_index:03d}", &format!("{file:03}"))
        .replace("{video_key}", video_key)
}

/// Checks the dataset at `root`; returns a one-line summary and the problems found (empty: clean).
pub fn check_dataset(root: &Path, ffprobe: &Path) -> (String, Vec<String>) {
    let mut p: Vec<String> = Vec::new();
    let info_path = root.join("meta/info.json");
    let info: Value = match std::fs::read_to_string(&info_path).map(|t| serde_json::from_str(&t)) {
        Ok(Ok(v)) => v,
        Ok(Err(e)) => return (String::new(), vec![format!("meta/info.json is not valid JSON: {e}")]),
        Err(e) => {
            return (
                String::new(),
                vec![format!("meta/info.json cannot be read ({e}): is {} a dataset?", root.display())],
            );
        }
    };
    if info.get("codebase_version").and_then(Value::as_str) != Some(format::CODEBASE_VERSION) {
        p.push(format!("meta/info.json: codebase_version is {:?}, expected \"v3.0\"", info.get("codebase_version")));
    }
    let fps = info.get("fps").and_then(Value::as_u64).unwrap_or(0);
    if fps == 0 {
        p.push("meta/info.json: fps is missing or 0".into());
        return (String::new(), p);
    }
    let empty = serde_json::Map::new();
    let features = info.get("features").and_then(Value::as_object).unwrap_or(&empty);
    for key in ["timestamp", "frame_index", "episode_index", "index", "task_index"] {
        if !features.contains_key(key) {
            p.push(format!("meta/info.json: the default feature {key} is not declared"));
        }
    }
    let video_keys: Vec<String> = features
        .iter()
        .filter(|(_, f)| f.get("dtype").and_then(Value::as_str) == Some("video"))
        .map(|(k, _)| k.clone())
        .collect();
    let data_template = info.get("data_path").and_then(Value::as_str).unwrap_or(format::DATA_PATH).to_owned();
    let video_template = info.get("video_path").and_then(Value::as_str).unwrap_or(format::VIDEO_PATH).to_owned();

    let tasks = match format::read_tasks(&root.join("meta/tasks.parquet")) {
        Ok(t) => t,
        Err(e) => {
            p.push(format!("meta/tasks.parquet: {e}"));
            Vec::new()
        }
    };
    let episodes_path = root.join("meta/episodes/chunk-000/file-000.parquet");
    let episodes = if episodes_path.exists() {
        format::read_episodes(&episodes_path).unwrap_or_else(|e| {
            p.push(format!("meta/episodes: {e}"));
            Vec::new()
        })
    } else {
        if info.get("total_episodes").and_then(Value::as_u64).unwrap_or(0) > 0 {
            p.push("meta/episodes/chunk-000/file-000.parquet is missing".into());
        }
        Vec::new()
    };
    let total_frames: u64 = episodes.iter().map(|e| e.length).sum();
    for (name, want) in
        [("total_episodes", episodes.len() as u64), ("total_frames", total_frames), ("total_tasks", tasks.len() as u64)]
    {
        let have = info.get(name).and_then(Value::as_u64);
        if have != Some(want) {
            p.push(format!("meta/info.json: {name} is {have:?} but the meta files hold {want}"));
        }
    }

    let mut expected_from = 0u64;
    for (i, ep) in episodes.iter().enumerate() {
        let e = ep.episode_index;
        let name = format!("episode {e}");
        if e != i as u64 {
            p.push(format!(
                "{name}: episode_index {e} at row {i} of meta/episodes (expected {i}: indices must be 0, 1, 2, …)"
            ));
        }
        if ep.dataset_from_index != expected_from {
            p.push(format!(
                "{name}: dataset_from_index is {} but the previous episode ends at {expected_from}",
                ep.dataset_from_index
            ));
        }
        if ep.dataset_to_index != ep.dataset_from_index + ep.length {
            p.push(format!(
                "{name}: dataset_to_index {} ≠ dataset_from_index {} + length {}",
                ep.dataset_to_index, ep.dataset_from_index, ep.length
            ));
        }
        expected_from = ep.dataset_to_index;
        let rel = fill_template(&data_template, ep.data_chunk_index, ep.data_file_index, "");
        let data_path = root.join(&rel);
        match format::read_table(&data_path) {
            Err(e) => p.push(format!("{name}: {rel}: {e}")),
            Ok((table, _)) => check_rows(&mut p, &name, &rel, &table, ep, fps, tasks.len(), features),
        }
        for key in &video_keys {
            let Some(v) = ep.videos.iter().find(|v| &v.key == key) else {
                p.push(format!("{name}: meta/episodes has no videos/{key}/… columns"));
                continue;
            };
            let vrel = fill_template(&video_template, v.chunk_index, v.file_index, key);
            let vpath = root.join(&vrel);
            if !vpath.exists() {
                p.push(format!("{name}: {vrel} is missing"));
                continue;
            }
            let want_to = ep.length as f64 / fps as f64;
            if v.from_timestamp.abs() > 1e-9 || (v.to_timestamp - want_to).abs() > 1e-6 {
                p.push(format!(
                    "{name}: {key} spans {}..{} s in its mp4, expected 0..{want_to} (one episode per file)",
                    v.from_timestamp, v.to_timestamp
                ));
            }
            match video::probe_video(ffprobe, &vpath) {
                Err(e) => p.push(format!("{name}: {vrel}: {e}")),
                Ok(probe) => {
                    if probe.frames != ep.length {
                        p.push(format!(
                            "{name}: {vrel} has {} frames but the episode has {} rows (one frame per row)",
                            probe.frames, ep.length
                        ));
                    }
                    let bad = probe.pts_s.iter().enumerate().find(|(k, t)| (**t - *k as f64 / fps as f64).abs() > 1e-4);
                    if let Some((k, t)) = bad {
                        p.push(format!(
                            "{name}: {vrel} is not constant frame rate from 0: frame {k} at {t} s, expected {} s",
                            k as f64 / fps as f64
                        ));
                    }
                    let shape = features.get(key).and_then(|f| f.get("shape")).and_then(Value::as_array);
                    let hw: Vec<u64> = shape.map(|s| s.iter().filter_map(Value::as_u64).collect()).unwrap_or_default();
                    if hw.len() >= 2 && (hw[0], hw[1]) != (u64::from(probe.height_px), u64::from(probe.width_px)) {
                        p.push(format!(
                            "{name}: {vrel} is {}x{} but info.json declares {}x{}",
                            probe.width_px, probe.height_px, hw[1], hw[0]
                        ));
                    }
                }
            }
        }
    }

    check_stats(&mut p, root, features, total_frames);

    let mut stray = Vec::new();
    for dir in ["data", "videos", "meta"] {
        collect_partials(&root.join(dir), &mut stray);
    }
    for s in stray {
        p.push(format!("{} is a leftover of an interrupted write: start the recorder on this directory to recover it, or delete it", s.display()));
    }
    let summary = format!(
        "{} episodes, {total_frames} frames, {} tasks, {} videos per episode",
        episodes.len(),
        tasks.len(),
        video_keys.len()
    );
    (summary, p)
}

fn collect_partials(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let path = e.path();
        if path.is_dir() {
            collect_partials(&path, out);
        } else if path.to_string_lossy().ends_with(PARTIAL) {
            out.push(path);
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn check_rows(
    p: &mut Vec<String>,
    name: &str,
    rel: &str,
    table: &format::Table,
    ep: &format::EpisodeRow,
    fps: u64,
    n_tasks: usize,
    features: &serde_json::Map<String, Value>,
) {
    let rows = table.rows() as u64;
    if rows != ep.length {
        p.push(format!("{name}: {rel} has {rows} rows but meta/episodes says length {}", ep.length));
    }
    for (key, f) in features {
        if f.get("dtype").and_then(Value::as_str) == Some("video") {
            continue;
        }
        match table.column(key) {
            None => p.push(format!("{name}: {rel} has no column {key} (declared in info.json)")),
            Some((feat, _)) => {
                let shape = f.get("shape").and_then(|s| s.get(0)).and_then(Value::as_u64);
                if shape != Some(feat.dim() as u64) {
                    p.push(format!(
                        "{name}: {rel} column {key} has {} values per row, info.json declares {shape:?}",
                        feat.dim()
                    ));
                }
            }
        }
    }
    let ints = |key: &str| match table.column(key) {
        Some((_, Values::I64(v))) => Some(v.clone()),
        _ => None,
    };
    let (Some(frame_index), Some(episode_index), Some(index), Some(task_index)) =
        (ints("frame_index"), ints("episode_index"), ints("index"), ints("task_index"))
    else {
        p.push(format!("{name}: {rel} lacks an int64 frame_index, episode_index, index or task_index"));
        return;
    };
    let timestamp = match table.column("timestamp") {
        Some((_, Values::F32(v))) => v.clone(),
        _ => {
            p.push(format!("{name}: {rel} has no float32 timestamp"));
            return;
        }
    };
    for r in 0..rows as usize {
        let fi = frame_index[r];
        if fi != r as i64 {
            p.push(format!("{name}: {rel} row {r} has frame_index {fi}, expected {r} (0, 1, 2, … per episode)"));
            break;
        }
        let want = (fi as f64 / fps as f64) as f32;
        if timestamp[r] != want {
            p.push(format!("{name}: {rel} row {r}: timestamp {} ≠ frame_index / fps = {want}", timestamp[r]));
            break;
        }
        if episode_index[r] != ep.episode_index as i64 {
            p.push(format!("{name}: {rel} row {r} has episode_index {}", episode_index[r]));
            break;
        }
        if index[r] != (ep.dataset_from_index + r as u64) as i64 {
            p.push(format!(
                "{name}: {rel} row {r} has index {}, expected {} (global and contiguous)",
                index[r],
                ep.dataset_from_index + r as u64
            ));
            break;
        }
        if task_index[r] < 0 || task_index[r] as usize >= n_tasks {
            p.push(format!("{name}: {rel} row {r} has task_index {} but tasks.parquet holds {n_tasks}", task_index[r]));
            break;
        }
    }
}

fn check_stats(p: &mut Vec<String>, root: &Path, features: &serde_json::Map<String, Value>, total_frames: u64) {
    let stats: Value = match std::fs::read_to_string(root.join("meta/stats.json")).map(|t| serde_json::from_str(&t)) {
        Ok(Ok(v)) => v,
        _ => {
            p.push("meta/stats.json is missing or not JSON: every normalising policy needs it".into());
            return;
        }
    };
    if total_frames == 0 {
        return;
    }
    let flat = |v: &Value| -> Vec<f64> {
        fn go(v: &Value, out: &mut Vec<f64>) {
            match v {
                Value::Array(a) => a.iter().for_each(|x| go(x, out)),
                Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
                _ => out.push(f64::NAN),
            }
        }
        let mut out = Vec::new();
        go(v, &mut out);
        out
    };
    for (key, f) in features {
        let video = f.get("dtype").and_then(Value::as_str) == Some("video");
        let dim =
            if video { 3 } else { f.get("shape").and_then(|s| s.get(0)).and_then(Value::as_u64).unwrap_or(1) as usize };
        let Some(s) = stats.get(key) else {
            p.push(format!("meta/stats.json has no entry for {key}"));
            continue;
        };
        let mut names = vec!["min", "max", "mean", "std"];
        names.extend(QUANTILES.iter().map(|(n, _)| *n));
        let mut vals = std::collections::BTreeMap::new();
        for n in &names {
            match s.get(*n).map(flat) {
                Some(v) if v.len() == dim && v.iter().all(|x| x.is_finite()) => {
                    vals.insert(*n, v);
                }
                Some(v) => p.push(format!("meta/stats.json: {key}.{n} has {} values (want {dim} finite)", v.len())),
                None => p.push(format!("meta/stats.json: {key} has no {n}")),
            }
        }
        let count = s.get("count").map(flat).and_then(|c| c.first().copied());
        if !video && count != Some(total_frames as f64) {
            p.push(format!("meta/stats.json: {key}.count is {count:?} but the dataset has {total_frames} frames"));
        }
        if let (Some(min), Some(max), Some(mean)) = (vals.get("min"), vals.get("max"), vals.get("mean")) {
            for d in 0..dim {
                let tol = 1e-6 * (1.0 + max[d].abs());
                if min[d] > mean[d] + tol || mean[d] > max[d] + tol {
                    p.push(format!(
                        "meta/stats.json: {key}[{d}]: min {} ≤ mean {} ≤ max {} does not hold",
                        min[d], mean[d], max[d]
                    ));
                }
            }
        }
    }
}
