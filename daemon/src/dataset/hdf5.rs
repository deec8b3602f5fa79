//! The Cobot Magic / ALOHA HDF5 export (feature `export-hdf5`; ecosystem.md section 1.4): one `episode_N.hdf5` per
//! episode, as `agilexrobotics/cobot_magic`'s `collect_data.py` writes it.
//!
//! - `/observations/qpos` (T, 14) float32: the followers, left joints 1–6 + left gripper, then right (hvla's
//!   `observation.state`: joints in rad, gripper stroke in m).
//! - `/observations/qvel` (T, 14) float32: the joint velocities; the gripper entries are the stroke's finite
//!   difference × fps (hvla records no gripper velocity; the attrs say so).
//! - no `/observations/effort`: hvla's recorder does not record joint efforts (the attr `effort` says so).
//! - `/observations/images/<cam>` (T, H, W, 3) uint8 RGB, one frame per chunk, uncompressed (`compress=False`, as
//!   Cobot Magic's recorder): decoded from the mp4 by ffmpeg.
//! - `/action` (T, 14) float32: **`action[k]` = the leader at t_{k+1}** (Cobot Magic's recorder pairs the
//!   observation at step k with the master arms' positions at the next step); so T = N − 1 and the recording's last
//!   frame, which has no next leader sample, is not exported. hvla's own v3.0 `action[k]` is the leader at t_k.
//! - `/base_action` (T, 2) float32 zeros: no mobile base (Cobot Magic's readers expect the dataset).
//! - root attrs `sim=False`, `compress=False`, `frame_rate`, `action_convention`, `task`, `episode_index`,
//!   `calibration_hash`, and the source dataset.
//!
//! Each file is written under `…hdf5.partial`, fsync'd and renamed. HDF5 calls are serialized by the library's
//! global lock; this runs in the CLI process, never near the control loop.

use std::path::Path;

use hdf5::types::VarLenUnicode;
use ndarray::{Array2, ArrayView3, s};

use super::frames::FrameReader;
use super::{Recorded, f32_column};
use crate::recorder::store::{commit, partial_path};

/// The `action_convention` attribute.
pub const ACTION_CONVENTION: &str = "action[k] = leader (master) arm joints + gripper at t_{k+1}, as Cobot Magic's \
                                     collect_data.py pairs them; the recording's last frame is not exported";

fn h5err(path: &Path) -> impl Fn(hdf5::Error) -> String + '_ {
    move |e| format!("{}: {e}", path.display())
}

fn attr_str(loc: &hdf5::Location, name: &str, value: &str, path: &Path) -> Result<(), String> {
    let v: VarLenUnicode = value.parse().map_err(|e| format!("{}: attr {name}: {e:?}", path.display()))?;
    loc.new_attr::<VarLenUnicode>().create(name).and_then(|a| a.write_scalar(&v)).map_err(h5err(path))
}

fn attr<T: hdf5::H5Type>(loc: &hdf5::Location, name: &str, value: T, path: &Path) -> Result<(), String> {
    loc.new_attr::<T>().create(name).and_then(|a| a.write_scalar(&value)).map_err(h5err(path))
}

/// Writes every episode of `recorded` into `out` as `episode_N.hdf5`; returns the number of files.
pub fn export(recorded: &Recorded, out: &Path, ffmpeg: &Path, ffprobe: &Path) -> Result<usize, String> {
    for ep in &recorded.episodes {
        let e = ep.episode_index;
        let path = out.join(format!("episode_{e}.hdf5"));
        let tmp = partial_path(&path);
        write_episode(recorded, e, &tmp, ffmpeg, ffprobe)?;
        commit(&tmp, &path)?;
    }
    Ok(recorded.episodes.len())
}

fn write_episode(recorded: &Recorded, e: u64, path: &Path, ffmpeg: &Path, ffprobe: &Path) -> Result<(), String> {
    let table = recorded.table(e)?;
    let (side, _) = recorded.sidecar(e)?;
    let n = table.rows();
    if n < 2 {
        return Err(format!("episode {e} has {n} frames: the HDF5 layout needs at least 2 (action[k] is t_(k+1))"));
    }
    let t = n - 1;
    let state = f32_column(&table, "observation.state", 14)?;
    let leader = f32_column(&table, "action", 14)?;
    let qd = f32_column(&table, "joint_velocity_state", 12)?;
    let fps = recorded.fps as f32;
    let qpos = Array2::from_shape_fn((t, 14), |(k, i)| state[k * 14 + i]);
    let action = Array2::from_shape_fn((t, 14), |(k, i)| leader[(k + 1) * 14 + i]);
    let qvel = Array2::from_shape_fn((t, 14), |(k, i)| match i {
        0..=5 => qd[k * 12 + i],
        7..=12 => qd[k * 12 + i - 1],
        // The gripper: forward difference of the stroke (k + 1 always exists: the last frame is not exported).
        _ => (state[(k + 1) * 14 + i] - state[k * 14 + i]) * fps,
    });
    let err = h5err(path);
    let file = hdf5::File::create(path).map_err(&err)?;
    attr(&file, "sim", false, path)?;
    attr(&file, "compress", false, path)?;
    attr(&file, "frame_rate", recorded.fps, path)?;
    attr(&file, "episode_index", e, path)?;
    attr_str(&file, "action_convention", ACTION_CONVENTION, path)?;
    attr_str(&file, "task", &side.task, path)?;
    attr_str(&file, "calibration_hash", side.metadata.calibration_hash.as_deref().unwrap_or(""), path)?;
    attr_str(&file, "source", &format!("hvla dataset export of {}", recorded.root.display()), path)?;
    attr_str(&file, "qpos_units", "rad for joints 1-6, m (gripper stroke) for the 7th of each arm", path)?;
    attr_str(&file, "qvel_gripper", "finite difference of the gripper stroke x frame_rate, m/s", path)?;
    attr_str(&file, "effort", "not recorded by hvla: /observations/effort is absent", path)?;
    let obs = file.create_group("observations").map_err(&err)?;
    for (name, data) in [("qpos", &qpos), ("qvel", &qvel)] {
        obs.new_dataset_builder().with_data(data).create(name).map_err(&err)?;
    }
    file.new_dataset_builder().with_data(&action).create("action").map_err(&err)?;
    file.new_dataset_builder().with_data(&Array2::<f32>::zeros((t, 2))).create("base_action").map_err(&err)?;
    let images = obs.create_group("images").map_err(&err)?;
    let mut rgb = Vec::new();
    for camera in &recorded.cameras {
        let video = recorded.video_path(*camera, e);
        let mut reader = FrameReader::open(ffmpeg, ffprobe, &video)?;
        if reader.frames != n as u64 {
            return Err(format!(
                "{} has {} frames for {n} rows: run hvla dataset check",
                video.display(),
                reader.frames
            ));
        }
        let (h, w) = (reader.height_px as usize, reader.width_px as usize);
        let ds =
            images.new_dataset::<u8>().shape([t, h, w, 3]).chunk([1, h, w, 3]).create(camera.as_str()).map_err(&err)?;
        for k in 0..t {
            if !reader.next_frame(&mut rgb)? {
                return Err(format!("{} ended at frame {k}", video.display()));
            }
            let view = ArrayView3::from_shape((h, w, 3), &rgb).map_err(|x| format!("frame {k}: {x}"))?;
            ds.write_slice(view, s![k, .., .., ..]).map_err(&err)?;
        }
    }
    file.flush().map_err(&err)?;
    drop(file);
    Ok(())
}
