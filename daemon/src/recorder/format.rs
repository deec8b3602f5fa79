//! The LeRobot v3.0 layout as hvla writes it: the feature table (RoboCOIN names), an episode's columns, their
//! statistics, and the parquet files (data, tasks, episodes) with arrow-rs, plus reading them back for recovery and
//! `hvla dataset check`.
//!
//! What LeRobot 0.6 checks (ecosystem.md section 1.1) shapes this file: vectors are `FixedSizeList<float32, N>`
//! (HF `datasets` reads them as `Sequence(length=N)`), shape-[1] features are plain scalars, the five default
//! columns are always there, `tasks.parquet` carries the pandas index metadata (without it every task string
//! silently becomes 0), and the stats carry q01/q10/q50/q90/q99.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch,
    StringArray,
};
use arrow_schema::{DataType, Field, Schema};
use hvla_drivers::camera::CameraName;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};

use super::records::StateRecord;

/// The LeRobot on-disk version written.
pub const CODEBASE_VERSION: &str = "v3.0";
/// The `robot_type` other projects key this robot on (ecosystem.md section 1.3).
pub const ROBOT_TYPE: &str = "agilex_cobot_magic";
/// Files per chunk directory (LeRobot's default).
pub const CHUNKS_SIZE: u64 = 1000;
/// `info.json`'s data path template (LeRobot 0.6's default; readers follow it).
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// `info.json`'s video path template.
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// The quantiles LeRobot 0.6 expects in the stats, with their keys.
pub const QUANTILES: [(&str, f64); 5] = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)];

/// The element type of a feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F32,
    I64,
    Bool,
}

impl Dtype {
    pub fn as_str(self) -> &'static str {
        match self {
            Dtype::F32 => "float32",
            Dtype::I64 => "int64",
            Dtype::Bool => "bool",
        }
    }
}

/// One non-video column: its key, element type and per-dimension names (the length is the shape).
#[derive(Clone, Debug, PartialEq)]
pub struct Feature {
    pub key: String,
    pub dtype: Dtype,
    pub names: Vec<String>,
}

impl Feature {
    fn new(key: &str, dtype: Dtype, names: Vec<String>) -> Feature {
        Feature { key: key.to_owned(), dtype, names }
    }

    pub fn dim(&self) -> usize {
        self.names.len()
    }
}

/// The video feature key of a camera (`observation.images.cam_high`).
pub fn video_key(camera: CameraName) -> String {
    format!("observation.images.{}", camera.as_str())
}

/// The capture-time column of a camera (`cam_high_capture_time_ns`).
pub fn capture_time_key(camera: CameraName) -> String {
    format!("{}_capture_time_ns", camera.as_str())
}

fn arm_joint_names(suffix: &str) -> Vec<String> {
    ["left", "right"].iter().flat_map(|arm| (1..=6).map(move |j| format!("{arm}_arm_joint_{j}_{suffix}"))).collect()
}

/// `left_arm_joint_1_rad … left_arm_joint_6_rad, left_gripper_stroke_m, right_…`: left before right, gripper last.
fn joints_and_gripper_names() -> Vec<String> {
    let mut out = Vec::with_capacity(14);
    for arm in ["left", "right"] {
        out.extend((1..=6).map(|j| format!("{arm}_arm_joint_{j}_rad")));
        out.push(format!("{arm}_gripper_stroke_m"));
    }
    out
}

fn pose_names(arms: &[&str], with_gripper: bool) -> Vec<String> {
    let mut out = Vec::new();
    for arm in arms {
        for axis in ["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"] {
            out.push(format!("{arm}_tcp_{axis}"));
        }
        if with_gripper {
            out.push(format!("{arm}_gripper_open"));
        }
    }
    out
}

/// Every non-video column of a data file, in order. Extra columns have no `observation.` / `action` prefix so that
/// LeRobot's policies, which take every `observation.*` key as an input and every `action*` key as an output, see
/// only `observation.state`, the images and `action` (the RoboCOIN convention for extra columns, e.g.
/// `eef_sim_pose_state`).
pub fn features(cameras: &[CameraName]) -> Vec<Feature> {
    let one = |n: &str| vec![n.to_owned()];
    let mut f = vec![
        // The follower's joints and gripper strokes: the policy's state.
        Feature::new("observation.state", Dtype::F32, joints_and_gripper_names()),
        // The leader's command at t_k: what teleop asked for (ALOHA/Cobot Magic's `/action`).
        Feature::new("action", Dtype::F32, joints_and_gripper_names()),
        // What was actually sent to the followers after shaping and the safety projection.
        Feature::new("sent_action", Dtype::F32, joints_and_gripper_names()),
        Feature::new("projected", Dtype::Bool, one("projected")),
        Feature::new("joint_velocity_state", Dtype::F32, arm_joint_names("rad_s")),
        Feature::new(
            "gripper_stroke_state",
            Dtype::F32,
            vec!["left_gripper_stroke_m".into(), "right_gripper_stroke_m".into()],
        ),
        Feature::new(
            "gripper_stroke_action",
            Dtype::F32,
            vec!["left_gripper_stroke_m".into(), "right_gripper_stroke_m".into()],
        ),
        // base_T_tcp per arm; and the model's u (camera frame, binary commanded gripper).
        Feature::new("eef_pose_base_state", Dtype::F32, pose_names(&["left", "right"], false)),
        Feature::new("eef_pose_cam_state", Dtype::F32, pose_names(&["left", "right"], true)),
        Feature::new("key_action_left", Dtype::F32, pose_names(&["left"], true)),
        Feature::new("key_action_right", Dtype::F32, pose_names(&["right"], true)),
        Feature::new("grid_time_ns", Dtype::I64, one("grid_time_ns")),
    ];
    for &camera in cameras {
        f.push(Feature::new(&capture_time_key(camera), Dtype::I64, one("capture_time_ns")));
    }
    for key in ["timestamp", "frame_index", "episode_index", "index", "task_index"] {
        let dtype = if key == "timestamp" { Dtype::F32 } else { Dtype::I64 };
        f.push(Feature::new(key, dtype, one(key)));
    }
    f
}

/// One column's values, row-major (`dim` values per row).
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    F32(Vec<f32>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
}

impl Values {
    fn new(dtype: Dtype) -> Values {
        match dtype {
            Dtype::F32 => Values::F32(Vec::new()),
            Dtype::I64 => Values::I64(Vec::new()),
            Dtype::Bool => Values::Bool(Vec::new()),
        }
    }

    fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::Bool(v) => v.len(),
        }
    }

    /// Value `i` as f64 (for statistics).
    pub fn get_f64(&self, i: usize) -> f64 {
        match self {
            Values::F32(v) => f64::from(v[i]),
            Values::I64(v) => v[i] as f64,
            Values::Bool(v) => f64::from(u8::from(v[i])),
        }
    }
}

/// An episode's (or a data file's) columns, in [`features`] order.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    pub features: Vec<Feature>,
    pub columns: Vec<Values>,
}

impl Table {
    pub fn new(features: Vec<Feature>) -> Table {
        let columns = features.iter().map(|f| Values::new(f.dtype)).collect();
        Table { features, columns }
    }

    /// Rows so far.
    pub fn rows(&self) -> usize {
        match (self.features.first(), self.columns.first()) {
            (Some(f), Some(c)) if f.dim() > 0 => c.len() / f.dim(),
            _ => 0,
        }
    }

    /// The column called `key`.
    pub fn column(&self, key: &str) -> Option<(&Feature, &Values)> {
        let i = self.features.iter().position(|f| f.key == key)?;
        Some((&self.features[i], &self.columns[i]))
    }

    fn column_mut(&mut self, key: &str) -> Option<&mut Values> {
        let i = self.features.iter().position(|f| f.key == key)?;
        self.columns.get_mut(i)
    }

    fn push_f32(&mut self, key: &str, values: &[f64]) {
        if let Some(Values::F32(v)) = self.column_mut(key) {
            v.extend(values.iter().map(|&x| x as f32));
        }
    }

    fn push_i64(&mut self, key: &str, value: i64) {
        if let Some(Values::I64(v)) = self.column_mut(key) {
            v.push(value);
        }
    }

    /// Appends grid slot `frame_index` from its interpolated state; the key-action columns get placeholders until
    /// [`Table::set_key_actions`], the camera capture times are set by [`Table::set_capture_time`].
    pub fn push_state_row(&mut self, s: &StateRecord, frame_index: u64, fps: u32) {
        let joints_gripper = |q: &[f64; 12], g: &[f64; 2]| -> [f64; 14] {
            let mut out = [0.0; 14];
            out[..6].copy_from_slice(&q[..6]);
            out[6] = g[0];
            out[7..13].copy_from_slice(&q[6..]);
            out[13] = g[1];
            out
        };
        self.push_f32("observation.state", &joints_gripper(&s.follower_q_rad, &s.follower_gripper_stroke_m));
        self.push_f32("action", &joints_gripper(&s.leader_q_rad, &s.leader_gripper_stroke_m));
        self.push_f32("sent_action", &joints_gripper(&s.sent_q_rad, &s.sent_gripper_stroke_m));
        if let Some(Values::Bool(v)) = self.column_mut("projected") {
            v.push(s.projected);
        }
        self.push_f32("joint_velocity_state", &s.follower_qd_rad_s);
        self.push_f32("gripper_stroke_state", &s.follower_gripper_stroke_m);
        self.push_f32("gripper_stroke_action", &s.leader_gripper_stroke_m);
        let mut pose = [0.0; 12];
        pose[..6].copy_from_slice(&s.tcp_pose_base[0]);
        pose[6..].copy_from_slice(&s.tcp_pose_base[1]);
        self.push_f32("eef_pose_base_state", &pose);
        self.push_f32("eef_pose_cam_state", &s.cam_u);
        self.push_f32("key_action_left", &[0.0; 7]);
        self.push_f32("key_action_right", &[0.0; 7]);
        self.push_i64("grid_time_ns", i64::try_from(s.t_ns).unwrap_or(i64::MAX));
        let cameras: Vec<String> =
            self.features.iter().filter(|f| f.key.ends_with("_capture_time_ns")).map(|f| f.key.clone()).collect();
        for key in cameras {
            self.push_i64(&key, -1);
        }
        // LeRobot computes timestamp as frame_index / fps itself and compares; f32 as it stores it.
        if let Some(Values::F32(v)) = self.column_mut("timestamp") {
            v.push((frame_index as f64 / f64::from(fps)) as f32);
        }
        let fi = i64::try_from(frame_index).unwrap_or(i64::MAX);
        for key in ["frame_index", "episode_index", "index", "task_index"] {
            self.push_i64(key, if key == "frame_index" { fi } else { 0 });
        }
    }

    /// Sets a camera's true capture time for slot `k`.
    pub fn set_capture_time(&mut self, camera: CameraName, k: usize, stamp_ns: u64) {
        if let Some(Values::I64(v)) = self.column_mut(&capture_time_key(camera))
            && let Some(x) = v.get_mut(k)
        {
            *x = i64::try_from(stamp_ns).unwrap_or(i64::MAX);
        }
    }

    /// Fills the ids that are known only at save time: the episode, the global index of row 0, the task.
    pub fn set_ids(&mut self, episode_index: u64, first_index: u64, task_index: u64) {
        let rows = self.rows();
        let as_i64 = |x: u64| i64::try_from(x).unwrap_or(i64::MAX);
        if let Some(Values::I64(v)) = self.column_mut("episode_index") {
            v.iter_mut().for_each(|x| *x = as_i64(episode_index));
        }
        if let Some(Values::I64(v)) = self.column_mut("task_index") {
            v.iter_mut().for_each(|x| *x = as_i64(task_index));
        }
        if let Some(Values::I64(v)) = self.column_mut("index") {
            for (i, x) in v.iter_mut().enumerate().take(rows) {
                *x = as_i64(first_index + i as u64);
            }
        }
    }

    /// The episode's camera-frame states `u`, per row (what the key-action labels are computed from).
    pub fn cam_u(&self) -> Vec<hvla_policy::DualVector> {
        let Some((_, Values::F32(v))) = self.column("eef_pose_cam_state") else {
            return Vec::new();
        };
        v.chunks_exact(14).map(|c| std::array::from_fn(|i| f64::from(c[i]))).collect()
    }

    /// Replaces the camera-frame states `u` (`eef_pose_cam_state`, one 14-D row per frame): `hvla dataset label`
    /// recomputes them under a new calibration.
    pub fn set_cam_u(&mut self, u: &[hvla_policy::DualVector]) {
        if let Some(Values::F32(v)) = self.column_mut("eef_pose_cam_state") {
            for (row, src) in v.chunks_exact_mut(14).zip(u) {
                for (x, &s) in row.iter_mut().zip(src) {
                    *x = s as f32;
                }
            }
        }
    }

    /// Writes the per-arm key-action labels (`[u_left, u_right]` per row).
    pub fn set_key_actions(&mut self, labels: &[hvla_policy::DualVector]) {
        for (key, start) in [("key_action_left", 0), ("key_action_right", 7)] {
            if let Some(Values::F32(v)) = self.column_mut(key) {
                for (row, label) in v.chunks_exact_mut(7).zip(labels) {
                    for (x, &l) in row.iter_mut().zip(&label[start..start + 7]) {
                        *x = l as f32;
                    }
                }
            }
        }
    }
}

/// One feature's statistics: per dimension (for a video, per colour channel, values in [0, 1]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FeatureStats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// `q01, q10, q50, q90, q99` per dimension, in [`QUANTILES`] order.
    pub quantiles: Vec<Vec<f64>>,
    pub count: u64,
}

/// The statistics of `n` samples of `dim` values each, given by `get(sample, dim)`; quantiles exact (sorted).
pub fn stats_of(n: usize, dim: usize, get: impl Fn(usize, usize) -> f64) -> FeatureStats {
    let mut s = FeatureStats {
        min: vec![0.0; dim],
        max: vec![0.0; dim],
        mean: vec![0.0; dim],
        std: vec![0.0; dim],
        quantiles: vec![vec![0.0; dim]; QUANTILES.len()],
        count: n as u64,
    };
    let mut column = Vec::with_capacity(n);
    for d in 0..dim {
        column.clear();
        column.extend((0..n).map(|i| get(i, d)));
        if column.is_empty() {
            continue;
        }
        column.sort_by(f64::total_cmp);
        let mean = column.iter().sum::<f64>() / n as f64;
        let var = column.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        s.min[d] = column[0];
        s.max[d] = column[n - 1];
        s.mean[d] = mean;
        s.std[d] = var.sqrt();
        for (qi, (_, q)) in QUANTILES.iter().enumerate() {
            // Linear interpolation between order statistics (numpy's default).
            let pos = q * (n - 1) as f64;
            let lo = pos.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            s.quantiles[qi][d] = column[lo] + (column[hi] - column[lo]) * (pos - lo as f64);
        }
    }
    s
}

/// Statistics of every column of a table.
pub fn table_stats(table: &Table) -> BTreeMap<String, FeatureStats> {
    let rows = table.rows();
    table
        .features
        .iter()
        .zip(&table.columns)
        .map(|(f, v)| {
            let dim = f.dim();
            (f.key.clone(), stats_of(rows, dim, |i, d| v.get_f64(i * dim + d)))
        })
        .collect()
}

/// Combines per-episode statistics into the dataset's: exact min/max/mean/std (pooled variance), quantiles as the
/// count-weighted mean of the episodes' (what LeRobot's `aggregate_stats` does too).
pub fn aggregate_stats(parts: &[&FeatureStats]) -> Option<FeatureStats> {
    let first = parts.first()?;
    let dim = first.mean.len();
    let total: u64 = parts.iter().map(|p| p.count).sum();
    if total == 0 || parts.iter().any(|p| p.mean.len() != dim) {
        return Some((*first).clone());
    }
    let w = |p: &FeatureStats| p.count as f64 / total as f64;
    let mut out = FeatureStats {
        min: vec![f64::INFINITY; dim],
        max: vec![f64::NEG_INFINITY; dim],
        mean: vec![0.0; dim],
        std: vec![0.0; dim],
        quantiles: vec![vec![0.0; dim]; QUANTILES.len()],
        count: total,
    };
    for d in 0..dim {
        let mean: f64 = parts.iter().map(|p| w(p) * p.mean[d]).sum();
        let second: f64 = parts.iter().map(|p| w(p) * (p.std[d] * p.std[d] + p.mean[d] * p.mean[d])).sum();
        out.mean[d] = mean;
        out.std[d] = (second - mean * mean).max(0.0).sqrt();
        for p in parts {
            out.min[d] = out.min[d].min(p.min[d]);
            out.max[d] = out.max[d].max(p.max[d]);
        }
        for q in 0..QUANTILES.len() {
            out.quantiles[q][d] = parts.iter().map(|p| w(p) * p.quantiles[q][d]).sum();
        }
    }
    Some(out)
}

/// A stats entry as `stats.json` writes it: lists per dimension; a video's as `(3, 1, 1)`.
pub fn stats_json(stats: &FeatureStats, video: bool) -> Value {
    let shape = |v: &[f64]| -> Value {
        if video { Value::from(v.iter().map(|&x| json!([[x]])).collect::<Vec<_>>()) } else { json!(v) }
    };
    let mut m = serde_json::Map::new();
    m.insert("min".into(), shape(&stats.min));
    m.insert("max".into(), shape(&stats.max));
    m.insert("mean".into(), shape(&stats.mean));
    m.insert("std".into(), shape(&stats.std));
    m.insert("count".into(), json!([stats.count]));
    for (qi, (name, _)) in QUANTILES.iter().enumerate() {
        m.insert((*name).into(), shape(&stats.quantiles[qi]));
    }
    Value::Object(m)
}

fn writer_props() -> WriterProperties {
    // Snappy, as LeRobot writes; the whole episode in one row group (one file per episode anyway).
    WriterProperties::builder().set_compression(Compression::SNAPPY).set_max_row_group_row_count(Some(1 << 20)).build()
}

/// Why a parquet file could not be written or read.
pub type IoResult<T> = Result<T, String>;

fn arrow_err(path: &Path, e: impl std::fmt::Display) -> String {
    format!("{}: {e}", path.display())
}

fn write_batch(file: &File, path: &Path, batch: &RecordBatch) -> IoResult<()> {
    let mut writer =
        ArrowWriter::try_new(file.try_clone().map_err(|e| arrow_err(path, e))?, batch.schema(), Some(writer_props()))
            .map_err(|e| arrow_err(path, e))?;
    writer.write(batch).map_err(|e| arrow_err(path, e))?;
    writer.close().map_err(|e| arrow_err(path, e))?;
    Ok(())
}

fn list_field(dtype: DataType) -> Arc<Field> {
    Arc::new(Field::new_list_field(dtype, true))
}

/// The data file of one episode, written to `file` (the caller fsyncs and renames it).
pub fn write_table(file: &File, path: &Path, table: &Table) -> IoResult<()> {
    let mut fields = Vec::new();
    let mut arrays: Vec<ArrayRef> = Vec::new();
    for (f, v) in table.features.iter().zip(&table.columns) {
        let (scalar, dtype): (ArrayRef, DataType) = match v {
            Values::F32(x) => (Arc::new(Float32Array::from(x.clone())), DataType::Float32),
            Values::I64(x) => (Arc::new(Int64Array::from(x.clone())), DataType::Int64),
            Values::Bool(x) => (Arc::new(BooleanArray::from(x.clone())), DataType::Boolean),
        };
        if f.dim() == 1 {
            fields.push(Field::new(&f.key, dtype, false));
            arrays.push(scalar);
        } else {
            let dim = i32::try_from(f.dim()).map_err(|e| arrow_err(path, e))?;
            let list =
                FixedSizeListArray::try_new(list_field(dtype), dim, scalar, None).map_err(|e| arrow_err(path, e))?;
            fields.push(Field::new(&f.key, list.data_type().clone(), false));
            arrays.push(Arc::new(list));
        }
    }
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays).map_err(|e| arrow_err(path, e))?;
    write_batch(file, path, &batch)
}

/// Reads every record batch of a parquet file (opening it checks the footer).
pub fn read_batches(path: &Path) -> IoResult<Vec<RecordBatch>> {
    let file = File::open(path).map_err(|e| arrow_err(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| arrow_err(path, format!("not a readable parquet file ({e})")))?
        .build()
        .map_err(|e| arrow_err(path, e))?;
    reader.collect::<Result<Vec<_>, _>>().map_err(|e| arrow_err(path, e))
}

/// Reads a data file back into a [`Table`] (columns hvla does not know are skipped, with their names returned).
pub fn read_table(path: &Path) -> IoResult<(Table, Vec<String>)> {
    let batches = read_batches(path)?;
    let Some(schema) = batches.first().map(RecordBatch::schema) else {
        return Ok((Table::new(Vec::new()), Vec::new()));
    };
    let mut features = Vec::new();
    let mut skipped = Vec::new();
    for field in schema.fields() {
        let (dtype, dim) = match field.data_type() {
            DataType::Float32 => (Dtype::F32, 1),
            DataType::Int64 => (Dtype::I64, 1),
            DataType::Boolean => (Dtype::Bool, 1),
            DataType::FixedSizeList(child, n) => match child.data_type() {
                DataType::Float32 => (Dtype::F32, *n as usize),
                DataType::Int64 => (Dtype::I64, *n as usize),
                DataType::Boolean => (Dtype::Bool, *n as usize),
                _ => {
                    skipped.push(field.name().clone());
                    continue;
                }
            },
            _ => {
                skipped.push(field.name().clone());
                continue;
            }
        };
        features.push(Feature::new(field.name(), dtype, (0..dim).map(|i| i.to_string()).collect()));
    }
    let mut table = Table::new(features);
    for batch in &batches {
        for (f, values) in table.features.iter().zip(table.columns.iter_mut()) {
            let Some(col) = batch.column_by_name(&f.key) else {
                return Err(arrow_err(path, format!("column {} missing from a row group", f.key)));
            };
            let leaf: ArrayRef = match col.as_any().downcast_ref::<FixedSizeListArray>() {
                Some(list) => list.values().clone(),
                None => col.clone(),
            };
            match values {
                Values::F32(v) => match leaf.as_any().downcast_ref::<Float32Array>() {
                    Some(a) => v.extend(a.values().iter()),
                    None => return Err(arrow_err(path, format!("column {} is not float32", f.key))),
                },
                Values::I64(v) => match leaf.as_any().downcast_ref::<Int64Array>() {
                    Some(a) => v.extend(a.values().iter()),
                    None => return Err(arrow_err(path, format!("column {} is not int64", f.key))),
                },
                Values::Bool(v) => match leaf.as_any().downcast_ref::<BooleanArray>() {
                    Some(a) => v.extend(a.values().iter()),
                    None => return Err(arrow_err(path, format!("column {} is not bool", f.key))),
                },
            }
        }
    }
    Ok((table, skipped))
}

/// `meta/tasks.parquet`: `task_index` and `task`, `task` declared as the pandas index (LeRobot reads a frame's task
/// string through the index label; without this metadata every task becomes 0).
pub fn write_tasks(file: &File, path: &Path, tasks: &[String]) -> IoResult<()> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "hvla", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let schema =
        Schema::new(vec![Field::new("task_index", DataType::Int64, false), Field::new("task", DataType::Utf8, false)])
            .with_metadata(std::collections::HashMap::from([("pandas".to_owned(), pandas.to_string())]));
    let index: Vec<i64> = (0..tasks.len() as i64).collect();
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![Arc::new(Int64Array::from(index)), Arc::new(StringArray::from(tasks.to_vec()))],
    )
    .map_err(|e| arrow_err(path, e))?;
    write_batch(file, path, &batch)
}

/// Reads `meta/tasks.parquet` back: task strings in `task_index` order.
pub fn read_tasks(path: &Path) -> IoResult<Vec<String>> {
    let mut out: Vec<(i64, String)> = Vec::new();
    for batch in read_batches(path)? {
        let idx = batch.column_by_name("task_index").and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned());
        let task = batch.column_by_name("task").and_then(|c| c.as_any().downcast_ref::<StringArray>().cloned());
        let (Some(idx), Some(task)) = (idx, task) else {
            return Err(arrow_err(path, "needs the columns task_index (int64) and task (string)"));
        };
        out.extend(idx.values().iter().zip(task.iter()).map(|(&i, t)| (i, t.unwrap_or_default().to_owned())));
    }
    out.sort_by_key(|(i, _)| *i);
    if out.iter().enumerate().any(|(n, (i, _))| *i != n as i64) {
        return Err(arrow_err(path, "task_index is not 0, 1, 2, …"));
    }
    Ok(out.into_iter().map(|(_, t)| t).collect())
}

/// Where one episode's video lies inside its mp4 (one episode per file here: from 0 to length / fps).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VideoRef {
    pub key: String,
    pub chunk_index: u64,
    pub file_index: u64,
    pub from_timestamp: f64,
    pub to_timestamp: f64,
}

/// One row of `meta/episodes/chunk-000/file-000.parquet`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRow {
    pub episode_index: u64,
    pub tasks: Vec<String>,
    pub length: u64,
    pub data_chunk_index: u64,
    pub data_file_index: u64,
    pub dataset_from_index: u64,
    pub dataset_to_index: u64,
    pub videos: Vec<VideoRef>,
    /// Per-feature statistics of the episode (non-video features only: a video's `(3, 1, 1)` stats are in
    /// `stats.json` and the episode's `meta/hvla` file).
    pub stats: BTreeMap<String, FeatureStats>,
}

/// `meta/episodes/chunk-000/file-000.parquet`: one row per episode with the data and video locations, the global
/// row ranges and the flattened per-episode stats (`stats/{feature}/{min|max|mean|std|count|q01…}`).
pub fn write_episodes(file: &File, path: &Path, rows: &[EpisodeRow]) -> IoResult<()> {
    let mut fields: Vec<Field> = Vec::new();
    let mut arrays: Vec<ArrayRef> = Vec::new();
    let int_col = |name: &str, f: &dyn Fn(&EpisodeRow) -> u64, fields: &mut Vec<Field>, arrays: &mut Vec<ArrayRef>| {
        fields.push(Field::new(name, DataType::Int64, false));
        arrays.push(Arc::new(Int64Array::from(rows.iter().map(|r| f(r) as i64).collect::<Vec<_>>())));
    };
    int_col("episode_index", &|r| r.episode_index, &mut fields, &mut arrays);
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for r in rows {
        for t in &r.tasks {
            tasks.values().append_value(t);
        }
        tasks.append(true);
    }
    let tasks = tasks.finish();
    fields.push(Field::new("tasks", tasks.data_type().clone(), true));
    arrays.push(Arc::new(tasks));
    int_col("length", &|r| r.length, &mut fields, &mut arrays);
    int_col("data/chunk_index", &|r| r.data_chunk_index, &mut fields, &mut arrays);
    int_col("data/file_index", &|r| r.data_file_index, &mut fields, &mut arrays);
    int_col("dataset_from_index", &|r| r.dataset_from_index, &mut fields, &mut arrays);
    int_col("dataset_to_index", &|r| r.dataset_to_index, &mut fields, &mut arrays);
    let video_keys: Vec<String> =
        rows.first().map(|r| r.videos.iter().map(|v| v.key.clone()).collect()).unwrap_or_default();
    for (vi, key) in video_keys.iter().enumerate() {
        let get = |r: &EpisodeRow| r.videos.get(vi).cloned();
        int_col(
            &format!("videos/{key}/chunk_index"),
            &|r| get(r).map_or(0, |v| v.chunk_index),
            &mut fields,
            &mut arrays,
        );
        int_col(&format!("videos/{key}/file_index"), &|r| get(r).map_or(0, |v| v.file_index), &mut fields, &mut arrays);
        for (suffix, from) in [("from_timestamp", true), ("to_timestamp", false)] {
            fields.push(Field::new(format!("videos/{key}/{suffix}"), DataType::Float64, false));
            let vals: Vec<f64> = rows
                .iter()
                .map(|r| get(r).map_or(0.0, |v| if from { v.from_timestamp } else { v.to_timestamp }))
                .collect();
            arrays.push(Arc::new(Float64Array::from(vals)));
        }
    }
    int_col("meta/episodes/chunk_index", &|_| 0, &mut fields, &mut arrays);
    int_col("meta/episodes/file_index", &|_| 0, &mut fields, &mut arrays);
    let stat_keys: Vec<String> = rows.first().map(|r| r.stats.keys().cloned().collect()).unwrap_or_default();
    let mut stat_names: Vec<&str> = vec!["min", "max", "mean", "std", "count"];
    stat_names.extend(QUANTILES.iter().map(|(n, _)| *n));
    for key in &stat_keys {
        for name in &stat_names {
            let mut b = ListBuilder::new(arrow_array::builder::Float64Builder::new());
            for r in rows {
                if let Some(s) = r.stats.get(key) {
                    let vals: Vec<f64> = match *name {
                        "min" => s.min.clone(),
                        "max" => s.max.clone(),
                        "mean" => s.mean.clone(),
                        "std" => s.std.clone(),
                        "count" => vec![s.count as f64],
                        q => QUANTILES
                            .iter()
                            .position(|(n, _)| *n == q)
                            .map(|i| s.quantiles[i].clone())
                            .unwrap_or_default(),
                    };
                    b.values().append_slice(&vals);
                }
                b.append(true);
            }
            let arr: ListArray = b.finish();
            fields.push(Field::new(format!("stats/{key}/{name}"), arr.data_type().clone(), true));
            arrays.push(Arc::new(arr));
        }
    }
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays).map_err(|e| arrow_err(path, e))?;
    write_batch(file, path, &batch)
}

/// The columns of the episodes parquet that locate data and video, read back (the stats are not read: hvla keeps
/// them in the episode's `meta/hvla` file).
pub fn read_episodes(path: &Path) -> IoResult<Vec<EpisodeRow>> {
    let mut out = Vec::new();
    for batch in read_batches(path)? {
        let int = |name: &str| -> IoResult<Int64Array> {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                .ok_or_else(|| arrow_err(path, format!("column {name} (int64) is missing")))
        };
        let float = |name: &str| -> IoResult<Float64Array> {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned())
                .ok_or_else(|| arrow_err(path, format!("column {name} (float64) is missing")))
        };
        let ep = int("episode_index")?;
        let length = int("length")?;
        let chunk = int("data/chunk_index")?;
        let file = int("data/file_index")?;
        let from = int("dataset_from_index")?;
        let to = int("dataset_to_index")?;
        let tasks = batch.column_by_name("tasks").and_then(|c| c.as_any().downcast_ref::<ListArray>().cloned());
        let video_keys: Vec<String> = batch
            .schema()
            .fields()
            .iter()
            .filter_map(|f| f.name().strip_prefix("videos/")?.strip_suffix("/chunk_index").map(str::to_owned))
            .collect();
        for i in 0..batch.num_rows() {
            let mut videos = Vec::new();
            for key in &video_keys {
                videos.push(VideoRef {
                    key: key.clone(),
                    chunk_index: int(&format!("videos/{key}/chunk_index"))?.value(i) as u64,
                    file_index: int(&format!("videos/{key}/file_index"))?.value(i) as u64,
                    from_timestamp: float(&format!("videos/{key}/from_timestamp"))?.value(i),
                    to_timestamp: float(&format!("videos/{key}/to_timestamp"))?.value(i),
                });
            }
            let task_list = tasks
                .as_ref()
                .map(|t| {
                    let v = t.value(i);
                    v.as_any()
                        .downcast_ref::<StringArray>()
                        .map(|s| s.iter().map(|x| x.unwrap_or_default().to_owned()).collect())
                        .unwrap_or_default()
                })
                .unwrap_or_default();
            out.push(EpisodeRow {
                episode_index: ep.value(i) as u64,
                tasks: task_list,
                length: length.value(i) as u64,
                data_chunk_index: chunk.value(i) as u64,
                data_file_index: file.value(i) as u64,
                dataset_from_index: from.value(i) as u64,
                dataset_to_index: to.value(i) as u64,
                videos,
                stats: BTreeMap::new(),
            });
        }
    }
    Ok(out)
}

/// The video part of a feature entry in `info.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VideoInfo {
    pub key: String,
    pub width_px: u32,
    pub height_px: u32,
    /// `av1` or `h264`.
    pub codec: String,
    pub encoder: String,
}

/// `meta/info.json`.
pub fn info_json(
    fps: u32,
    features: &[Feature],
    videos: &[VideoInfo],
    total_episodes: u64,
    total_frames: u64,
    total_tasks: u64,
) -> Value {
    let mut feats = serde_json::Map::new();
    for f in features {
        feats.insert(f.key.clone(), json!({"dtype": f.dtype.as_str(), "shape": [f.dim()], "names": f.names}));
    }
    for v in videos {
        feats.insert(
            v.key.clone(),
            json!({
                "dtype": "video",
                "shape": [v.height_px, v.width_px, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": v.height_px,
                    "video.width": v.width_px,
                    "video.codec": v.codec,
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": false,
                    "video.fps": fps,
                    "video.channels": 3,
                    "video.encoder": v.encoder,
                    "video.g": 2,
                    "has_audio": false,
                    "is_depth_map": false
                }
            }),
        );
    }
    json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": total_episodes,
        "total_frames": total_frames,
        "total_tasks": total_tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": format!("0:{total_episodes}")},
        "data_path": DATA_PATH,
        "video_path": if videos.is_empty() { Value::Null } else { json!(VIDEO_PATH) },
        "features": feats
    })
}

/// `(chunk_index, file_index)` of episode `e` (one data file and one mp4 per camera per episode).
pub fn chunk_file(episode_index: u64) -> (u64, u64) {
    (episode_index / CHUNKS_SIZE, episode_index % CHUNKS_SIZE)
}

/// A data file's path relative to the dataset root.
pub fn data_rel_path(episode_index: u64) -> String {
    let (c, f) = chunk_file(episode_index);
    format!("data/chunk-{c:03}/file-{f:03}.parquet")
}

/// A video's path relative to the dataset root.
pub fn video_rel_path(video_key: &str, episode_index: u64) -> String {
    let (c, f) = chunk_file(episode_index);
    format!("videos/{video_key}/chunk-{c:03}/file-{f:03}.mp4")
}

/// The episode's hvla metadata file (drops, calibration, firmware, rollout records, full stats).
pub fn episode_meta_rel_path(episode_index: u64) -> String {
    format!("meta/hvla/episode-{episode_index:06}.json")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let s = stats_of(5, 1, |i, _| i as f64);
        assert_eq!(s.quantiles[2], vec![2.0]);
        assert!((s.quantiles[0][0] - 0.04).abs() < 1e-12);
        assert_eq!((s.min[0], s.max[0], s.mean[0]), (0.0, 4.0, 2.0));
    }

    #[test]
    fn aggregation_pools_mean_and_variance_exactly() {
        let a = stats_of(4, 1, |i, _| i as f64);
        let b = stats_of(6, 1, |i, _| 10.0 + i as f64);
        let all = stats_of(10, 1, |i, _| if i < 4 { i as f64 } else { 10.0 + (i - 4) as f64 });
        let agg = aggregate_stats(&[&a, &b]).unwrap();
        assert!((agg.mean[0] - all.mean[0]).abs() < 1e-12);
        assert!((agg.std[0] - all.std[0]).abs() < 1e-12);
        assert_eq!((agg.min[0], agg.max[0], agg.count), (0.0, 15.0, 10));
    }
}
