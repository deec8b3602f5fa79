//! `hvla dataset label | project | export` on a dataset recorded from hil_mock's synthetic `cam_high`: two episodes
//! of known joint trajectories (the gripper markers moved to the TCP), recorded by the real recorder.
//!
//! - label: under a changed calibration only `eef_pose_cam_state` and the key-action columns change, to what FK and
//!   the new calibration give; every other column, the videos and info.json stay as they were.
//! - project: the drawn key-action targets land on the rendered gripper markers of their key-action frame.
//! - export v2.1: the files LeRobot v2.1 needs, read back by pyarrow (tools/check_v21_export.py).
//! - export hdf5 (feature export-hdf5): read back by h5py (tools/check_hdf5_export.py) and matching the v3.0 data.
//!
//! Needs ffmpeg (skipped with a printed line without it unless `HVLA_REQUIRE_FFMPEG=1`); the Python read-backs need
//! tools/.venv-dataset (tools/dataset_venv.sh; skipped likewise unless `HVLA_REQUIRE_PYARROW=1`).

#![allow(non_snake_case)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use hvla_daemon::calibrate_cmd::calibration_hash;
use hvla_daemon::config::{Config, DEFAULT_CALIBRATION_TOML, DEFAULT_CONFIG_TOML};
use hvla_daemon::dataset::label::RELABELED_COLUMNS;
use hvla_daemon::dataset::project::{ARM_RGB, ProjectOptions, RING_RADIUS_PX, project_episode};
use hvla_daemon::dataset_cmd::check_dataset;
use hvla_daemon::recorder::format::{Table, Values, read_table};
use hvla_daemon::recorder::{EpisodeMetadata, RecorderConfig, StateRecord, spawn_recorder};
use hvla_drivers::camera::{CameraFrame, CameraName};
use hvla_drivers::time::MonoTime;
use hvla_hil_mock::camera::{ArmPoses, SceneRenderer, SyntheticSceneConfig};
use hvla_policy::action::{arm_u_from_base, dual};
use hvla_safety::kinematics::{ArmModel, ArmSide, KinematicsConfig, ZeroVariant, bundled_urdf_path};

const FPS: u64 = 30;
/// Episode lengths in frames.
const EPISODE_FRAMES: [u64; 2] = [45, 15];

fn require(var: &str) -> bool {
    std::env::var(var).as_deref() == Ok("1")
}

fn have_ffmpeg(test: &str) -> bool {
    let ok = ["ffmpeg", "ffprobe"].iter().all(|p| {
        Command::new(p).arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
    });
    if !ok {
        assert!(
            !require("HVLA_REQUIRE_FFMPEG"),
            "HVLA_REQUIRE_FFMPEG=1 but ffmpeg/ffprobe cannot run: apt install ffmpeg"
        );
        println!("skipped: {test}: ffmpeg/ffprobe not installed (apt install ffmpeg)");
    }
    ok
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// tools/.venv-dataset's python if it imports `module`, else a printed skip (a failure under `require_var=1`).
fn venv_python(module: &str, test: &str) -> Option<PathBuf> {
    let py = repo().join("tools/.venv-dataset/bin/python");
    let ok = Command::new(&py)
        .args(["-c", &format!("import {module}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        return Some(py);
    }
    assert!(
        !require("HVLA_REQUIRE_PYARROW"),
        "HVLA_REQUIRE_PYARROW=1 but tools/.venv-dataset has no {module}: run tools/dataset_venv.sh"
    );
    println!("skipped: {test}: tools/.venv-dataset has no {module} (run tools/dataset_venv.sh)");
    None
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hvla-dstools-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn hvla(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hvla")).arg("dataset").args(args).output().expect("run hvla dataset")
}

/// The scene: the default workcell (the default config's calibration), markers moved onto the TCP (0.145 m along
/// the flange z), so "where the key-action target is" and "where the marker is drawn" are the same point.
fn scene() -> SyntheticSceneConfig {
    let mut s =
        SyntheticSceneConfig { marker_link6_m: [0.0, 0.0, 0.145], marker_radius_m: 0.012, ..Default::default() };
    // The gripper body's capsule ends in a hemisphere exactly at the TCP, which would hide half of a marker there:
    // drawn shorter and slimmer here (the drawing only; the arm's kinematics are the same).
    s.collision.capsules.gripper.b_m = [0.0, 0.0, 0.07];
    s.collision.capsules.gripper.radius_m = 0.03;
    s
}

fn model() -> ArmModel {
    ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default()).unwrap()
}

/// The joints at `t_s` into an episode: linear in time (so the recorder's interpolation onto the grid is exact)
/// between two poses where `cam_high` sees both TCP markers whole; the right arm mirrors the left about the
/// world's x-z plane (joint 1 negated).
fn joints_at(episode: u64, t_s: f64) -> [[f64; 6]; 2] {
    let (a, b) = if episode == 0 {
        ([-0.417, 0.800, -0.821, -0.187, 0.099, -0.053], [-0.362, 0.638, -0.740, 0.237, 0.646, -0.611])
    } else {
        ([-0.165, 0.572, -0.853, 0.465, 0.437, -0.940], [-0.2, 0.6, -0.8, 0.4, 0.4, -0.8])
    };
    let s = t_s / 1.5;
    let left: [f64; 6] = std::array::from_fn(|j| a[j] + (b[j] - a[j]) * s);
    let mut right = left;
    right[0] = -left[0];
    [left, right]
}

/// The leader's commanded gripper (1 open, 0 closed) at frame `k` of an episode: the left closes at frame 12 and
/// opens at 33, the right closes at 20, so labels point at different frames per arm.
fn gripper_open(episode: u64, k: u64) -> [bool; 2] {
    if episode == 1 {
        return [k < 5, true];
    }
    [!(12..33).contains(&k), k < 20]
}

/// The recorded dataset and, per episode per frame per arm, the marker centroid in the rendered cam_high image
/// (`None` where the marker is not a whole disc: occluded or cut by the border).
struct Base {
    root: PathBuf,
    centroids: Vec<Vec<[Option<[f64; 2]>; 2]>>,
}

fn base() -> &'static Base {
    static BASE: OnceLock<Base> = OnceLock::new();
    BASE.get_or_init(record_base)
}

fn record_base() -> Base {
    let root = scratch("base");
    let config = Config::default_in_process();
    let model = model();
    let mut renderer = SceneRenderer::new(scene()).expect("the scene is valid");
    let mut rc = RecorderConfig::new(&root);
    rc.cameras = vec![CameraName::High];
    rc.camera_ring_capacity = 64;
    rc.state_ring_capacity = 400;
    let (handle, mut inputs) = spawn_recorder(rc).expect("spawn the recorder");
    handle
        .set_metadata(EpisodeMetadata {
            calibration_hash: Some(calibration_hash(&config)),
            firmware_versions: [Some("S-V1.8-6".into()), Some("S-V1.8-6".into())],
            source: Some("teleop".into()),
            ..Default::default()
        })
        .unwrap();
    let cam_T_base = config.cam_T_bases();
    let mut centroids = Vec::new();
    for (e, &frames) in EPISODE_FRAMES.iter().enumerate() {
        let e = e as u64;
        let t0 = 10_000_000_000 * (e + 1);
        handle.start_episode(if e == 0 { "pick up the cube" } else { "wave" }).unwrap();
        // 200 Hz state covering grid slots 0..frames (the last record at slot frames − 1 + a little).
        let ticks = (frames - 1) * 200 / FPS + 2;
        for i in 0..ticks {
            let t_ns = t0 + i * 5_000_000;
            let t_s = (t_ns - t0) as f64 * 1e-9;
            let q = joints_at(e, t_s);
            let k = ((t_s * FPS as f64) + 0.5) as u64;
            let g = gripper_open(e, k).map(|o| if o { 1.0 } else { 0.0 });
            let mut r = StateRecord::zeroed(t_ns);
            for a in 0..2 {
                r.follower_q_rad[a * 6..a * 6 + 6].copy_from_slice(&q[a]);
                r.leader_q_rad[a * 6..a * 6 + 6].copy_from_slice(&q[a].map(|x| x + 0.01));
                r.sent_q_rad[a * 6..a * 6 + 6].copy_from_slice(&q[a].map(|x| x + 0.005));
                r.follower_qd_rad_s[a * 6..a * 6 + 6].copy_from_slice(&[0.3; 6]);
                let p = model.base_T_ee(&q[a]);
                let rpy = p.rotation.euler_angles();
                r.tcp_pose_base[a] = [p.translation.x, p.translation.y, p.translation.z, rpy.0, rpy.1, rpy.2];
            }
            r.follower_gripper_stroke_m = [0.07, 0.07];
            r.leader_gripper_stroke_m = g.map(|x| 0.07 * x);
            r.sent_gripper_stroke_m = r.leader_gripper_stroke_m;
            let u = |a: usize| arm_u_from_base(&cam_T_base[a], &model.base_T_ee(&q[a]), g[a]);
            r.cam_u = dual(&u(0), &u(1));
            assert!(inputs.state.push(&r));
        }
        let mut per_frame = Vec::new();
        for k in 0..frames {
            let stamp = t0 + k * 1_000_000_000 / FPS;
            let poses = ArmPoses { q_rad: joints_at(e, (stamp - t0) as f64 * 1e-9), stroke_m: [0.07, 0.07] };
            let mut frame = CameraFrame::new(CameraName::High);
            renderer.render(CameraName::High, &poses, &mut frame);
            frame.stamp = MonoTime::from_nanos(stamp);
            frame.sequence = k;
            per_frame.push([marker_centroid(&frame, ArmSide::Left), marker_centroid(&frame, ArmSide::Right)]);
            assert!(inputs.cameras[0].push(&frame));
            // The camera ring holds 64 frames: let the recorder drain it.
            if k % 32 == 31 {
                std::thread::sleep(std::time::Duration::from_millis(300));
            }
        }
        let summary = handle.save_episode().expect("save");
        assert_eq!(summary.frames, frames, "{summary:?}");
        assert_eq!(summary.cameras[0].dup_frames, 0, "{summary:?}");
        centroids.push(per_frame);
    }
    drop(handle);
    let (_, problems) = check_dataset(&root, Path::new("ffprobe"));
    assert!(problems.is_empty(), "{problems:?}");
    Base { root, centroids }
}

/// The marker's pixel centroid by colour (magenta left, cyan right), only for a whole, unclipped disc (as in
/// tests/calibrate.rs: a cut blob's centroid is not the marker's centre).
fn marker_centroid(frame: &CameraFrame, arm: ArmSide) -> Option<[f64; 2]> {
    let (w, h) = (frame.width_px as usize, frame.height_px as usize);
    let (mut n, mut su, mut sv) = (0usize, 0.0, 0.0);
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
    for v in 0..h {
        for u in 0..w {
            let p = &frame.rgb[(v * w + u) * 3..][..3];
            let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
            let hit = match arm {
                ArmSide::Left => r > 60 && b > 60 && g < 20 && (r - b).abs() < 20,
                ArmSide::Right => g > 60 && b > 60 && r < 20 && (g - b).abs() < 20,
            };
            if hit {
                n += 1;
                su += u as f64;
                sv += v as f64;
                (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
            }
        }
    }
    if n < 20 || u0 == 0 || v0 == 0 || u1 + 1 == w || v1 + 1 == h {
        return None;
    }
    let (bw, bh) = ((u1 - u0 + 1) as f64, (v1 - v0 + 1) as f64);
    let fill = n as f64 / (std::f64::consts::FRAC_PI_4 * bw * bh);
    ((bw - bh).abs() <= 2.0 && fill > 0.9).then(|| [su / n as f64, sv / n as f64])
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

fn data_file(root: &Path, e: u64) -> PathBuf {
    root.join(format!("data/chunk-000/file-{e:03}.parquet"))
}

fn video_file(root: &Path, e: u64) -> PathBuf {
    root.join(format!("videos/observation.images.cam_high/chunk-000/file-{e:03}.mp4"))
}

fn table(root: &Path, e: u64) -> Table {
    read_table(&data_file(root, e)).unwrap().0
}

fn f32s<'a>(t: &'a Table, key: &str) -> &'a [f32] {
    match t.column(key) {
        Some((_, Values::F32(v))) => v,
        _ => panic!("no float32 column {key}"),
    }
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A config folder with the default config and a calibration whose camera and right base moved.
fn moved_calibration(dir: &Path) -> PathBuf {
    std::fs::write(dir.join("hvla.toml"), DEFAULT_CONFIG_TOML).unwrap();
    let moved = DEFAULT_CALIBRATION_TOML
        .replace("translation_m = [0.0, 0.24151675120601052, 1.0020826607056397]", "translation_m = [0.05, 0.2, 1.1]")
        .replace("translation_m = [0.0, -0.3, 0.0]", "translation_m = [0.02, -0.33, 0.01]");
    assert_ne!(moved, DEFAULT_CALIBRATION_TOML, "the shipped calibration changed: update this test's edits");
    std::fs::write(dir.join("calibration.toml"), moved).unwrap();
    dir.join("hvla.toml")
}

#[test]
fn label_changes_the_camera_frame_columns_to_the_new_calibration_and_nothing_else() {
    if !have_ffmpeg("label") {
        return;
    }
    let root = scratch("label");
    copy_dir(&base().root, &root);
    let cfg_dir = scratch("label-cfg");
    let cfg_path = moved_calibration(&cfg_dir);
    let new_config = Config::load(&cfg_path).unwrap();
    let before: Vec<Table> = (0..2).map(|e| table(&root, e)).collect();
    let videos: Vec<Vec<u8>> = (0..2).map(|e| std::fs::read(video_file(&root, e)).unwrap()).collect();
    let info = json(&root.join("meta/info.json"));
    let stats = json(&root.join("meta/stats.json"));
    let sides: Vec<serde_json::Value> =
        (0..2).map(|e| json(&root.join(format!("meta/hvla/episode-{e:06}.json")))).collect();

    let out = hvla(&["label", root.to_str().unwrap(), "--config", cfg_path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    println!("{}", String::from_utf8_lossy(&out.stdout));

    let model = model();
    let cam_T_base = new_config.cam_T_bases();
    for e in 0..2u64 {
        let (old, new) = (&before[e as usize], table(&root, e));
        assert_eq!(old.features.len(), new.features.len());
        for (f, col) in old.features.iter().zip(&old.columns) {
            let (_, now) = new.column(&f.key).unwrap();
            if RELABELED_COLUMNS.contains(&f.key.as_str()) {
                assert_ne!(now, col, "episode {e}: {} should change with the calibration", f.key);
            } else {
                assert_eq!(now, col, "episode {e}: {} must not change", f.key);
            }
        }
        // The new u is what FK and the new calibration give for the recorded (float32) joints.
        let state = f32s(&new, "observation.state");
        let u_new = f32s(&new, "eef_pose_cam_state");
        let u_old = f32s(old, "eef_pose_cam_state");
        let mut want_u = Vec::new();
        for (k, row) in state.chunks_exact(14).enumerate() {
            let q = |a: usize| std::array::from_fn::<f64, 6, _>(|j| f64::from(row[a * 7 + j]));
            let g = |a: usize| f64::from(u_old[k * 14 + a * 7 + 6]);
            let want = dual(
                &arm_u_from_base(&cam_T_base[0], &model.base_T_ee(&q(0)), g(0)),
                &arm_u_from_base(&cam_T_base[1], &model.base_T_ee(&q(1)), g(1)),
            );
            for i in 0..14 {
                let got = f64::from(u_new[k * 14 + i]);
                assert!((got - want[i]).abs() < 1e-5, "episode {e} frame {k} u[{i}]: {got} vs FK {}", want[i]);
            }
            let moved = (0..3).map(|i| (u_new[k * 14 + i] - u_old[k * 14 + i]).powi(2)).sum::<f32>().sqrt();
            assert!(moved > 0.01, "the camera moved by > 5 cm, so the TCP in its frame moves: {moved}");
            want_u.push(want);
        }
        // The labels follow the new u (same key-action frames: the grippers did not change).
        let labels = hvla_policy::labels::label_episode(&want_u).unwrap().labels;
        let (l, r) = (f32s(&new, "key_action_left"), f32s(&new, "key_action_right"));
        for (k, label) in labels.iter().enumerate() {
            for i in 0..7 {
                assert!((f64::from(l[k * 7 + i]) - label[i]).abs() < 1e-5);
                assert!((f64::from(r[k * 7 + i]) - label[7 + i]).abs() < 1e-5);
            }
        }
        assert_eq!(std::fs::read(video_file(&root, e)).unwrap(), videos[e as usize], "videos are untouched");
        let side = json(&root.join(format!("meta/hvla/episode-{e:06}.json")));
        assert_eq!(side["metadata"]["calibration_hash"], calibration_hash(&new_config));
        assert_eq!(side["relabeled"]["previous_calibration_hash"], sides[e as usize]["metadata"]["calibration_hash"]);
        for key in ["task", "length", "cameras", "videos", "rollout", "t_start_ns", "dataset_from_index"] {
            assert_eq!(side[key], sides[e as usize][key], "meta/hvla {key} must not change");
        }
        assert_eq!(side["metadata"]["firmware_versions"], sides[e as usize]["metadata"]["firmware_versions"]);
        for (key, s) in side["stats"].as_object().unwrap() {
            let changed = s != &sides[e as usize]["stats"][key];
            assert_eq!(changed, RELABELED_COLUMNS.contains(&key.as_str()), "episode {e} stats of {key}");
        }
    }
    assert_eq!(json(&root.join("meta/info.json")), info, "info.json is unchanged");
    let stats_after = json(&root.join("meta/stats.json"));
    for (key, s) in stats.as_object().unwrap() {
        assert_eq!(&stats_after[key] != s, RELABELED_COLUMNS.contains(&key.as_str()), "stats.json {key}");
    }
    let (_, problems) = check_dataset(&root, Path::new("ffprobe"));
    assert!(problems.is_empty(), "{problems:?}");

    // Back under the recording's own calibration: the recorded u again, to float32 rounding.
    let out = hvla(&["label", root.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for e in 0..2u64 {
        let now = table(&root, e);
        let (a, b) = (f32s(&before[e as usize], "eef_pose_cam_state"), f32s(&now, "eef_pose_cam_state"));
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5), "episode {e} did not come back");
    }
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&cfg_dir);
}

#[test]
fn project_draws_the_key_action_targets_on_the_rendered_gripper_markers() {
    if !have_ffmpeg("project") {
        return;
    }
    let base = base();
    let out = scratch("project");
    let options = ProjectOptions {
        episode: 0,
        out: out.clone(),
        step: 1,
        firmware: None,
        ffmpeg: "ffmpeg".into(),
        ffprobe: "ffprobe".into(),
    };
    let summary = project_episode(&base.root, &Config::default_in_process(), &options).expect("project");
    assert_eq!(summary.pngs.len(), EPISODE_FRAMES[0] as usize);
    assert!(summary.stored_label_error_m < 1e-4, "the stored labels are this calibration's");
    let centroids = &base.centroids[0];
    let mut compared = 0;
    let mut worst = 0.0f64;
    for m in &summary.marks {
        for arm in 0..2 {
            // The target at frame k is the TCP of frame τ(k): where that frame shows the marker.
            let Some(marker) = centroids[m.tau[arm]][arm] else { continue };
            let target = m.target_px[arm].expect("in front of the camera");
            let d = ((target[0] - marker[0]).powi(2) + (target[1] - marker[1]).powi(2)).sqrt();
            worst = worst.max(d);
            assert!(
                d < 1.5,
                "frame {} arm {arm}: target {target:?} is {d:.2} px from the marker {marker:?}",
                m.frame_index
            );
            compared += 1;
        }
    }
    println!("{compared} target/marker pairs, worst {worst:.2} px");
    // Every key-action frame of both arms shows its marker whole, so every frame's target was compared.
    assert_eq!(compared, 2 * EPISODE_FRAMES[0] as usize, "markers not visible at some key-action frames");
    // The left arm's key-actions are frames 12, 33 and 44; the right arm's 20 and 44.
    let taus: Vec<[usize; 2]> = summary.marks.iter().map(|m| m.tau).collect();
    assert_eq!((taus[0], taus[12], taus[13], taus[21], taus[34]), ([12, 20], [12, 20], [33, 20], [33, 44], [44, 44]));

    // The PNG shows the ring in the arm's colour around the target.
    let k = 5;
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&summary.pngs[k]).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (640, 480));
    for arm in 0..2 {
        let t = summary.marks[k].target_px[arm].unwrap();
        let on_ring = (0..64)
            .filter(|i| {
                let a = *i as f64 / 64.0 * std::f64::consts::TAU;
                let x = (t[0].round() + (RING_RADIUS_PX as f64 * a.cos()).round()) as usize;
                let y = (t[1].round() + (RING_RADIUS_PX as f64 * a.sin()).round()) as usize;
                buf[(y * 640 + x) * 3..][..3] == ARM_RGB[arm]
            })
            .count();
        assert!(on_ring > 48, "arm {arm}: only {on_ring}/64 ring pixels drawn in {}", summary.pngs[k].display());
    }
    // The CLI: every 15th frame.
    let cli_out = scratch("project-cli");
    let o = hvla(&[
        "project",
        base.root.to_str().unwrap(),
        "--episode",
        "0",
        "--out",
        cli_out.to_str().unwrap(),
        "--step",
        "15",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_dir(&cli_out).unwrap().count(), 3);
    let o = hvla(&["project", base.root.to_str().unwrap(), "--episode", "7", "--out", cli_out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("has no episode 7"));
    if let Ok(keep) = std::env::var("HVLA_KEEP_PNG") {
        std::fs::copy(&summary.pngs[k], keep).unwrap();
    }
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&cli_out);
}

#[test]
fn export_v21_writes_what_lerobot_v21_reads() {
    if !have_ffmpeg("export_v21") {
        return;
    }
    let base = base();
    let dir = scratch("v21");
    let out = dir.join("v21");
    let o = hvla(&["export", base.root.to_str().unwrap(), "--format", "v2.1", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let info = json(&out.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v2.1");
    assert_eq!(
        (info["total_episodes"].as_u64(), info["total_chunks"].as_u64(), info["total_videos"].as_u64()),
        (Some(2), Some(1), Some(2))
    );
    for e in 0..2u64 {
        let data = out.join(format!("data/chunk-000/episode_{e:06}.parquet"));
        assert_eq!(std::fs::read(&data).unwrap(), std::fs::read(data_file(&base.root, e)).unwrap());
        let video = out.join(format!("videos/chunk-000/observation.images.cam_high/episode_{e:06}.mp4"));
        assert_eq!(std::fs::read(&video).unwrap(), std::fs::read(video_file(&base.root, e)).unwrap());
    }
    let episodes: Vec<serde_json::Value> = std::fs::read_to_string(out.join("meta/episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(episodes[1], serde_json::json!({"episode_index": 1, "tasks": ["wave"], "length": EPISODE_FRAMES[1]}));
    // Nothing is overwritten.
    let again = hvla(&["export", base.root.to_str().unwrap(), "--format", "v2.1", "--out", out.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));

    if let Some(py) = venv_python("pyarrow", "the v2.1 read-back") {
        let o = Command::new(py)
            .arg(repo().join("tools/check_v21_export.py"))
            .arg(&out)
            .args(["--expect-episodes", "2", "--expect-frames", &(EPISODE_FRAMES[0] + EPISODE_FRAMES[1]).to_string()])
            .output()
            .unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        println!("{text}");
        assert!(o.status.success(), "tools/check_v21_export.py failed:\n{text}");
        assert!(text.contains("check_v21_export: ok"), "{text}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[cfg(not(feature = "export-hdf5"))]
#[test]
fn export_hdf5_without_the_feature_says_how_to_get_it() {
    if !have_ffmpeg("export_hdf5_without_the_feature") {
        return;
    }
    let dir = scratch("nohdf5");
    let out = dir.join("h5");
    let o = hvla(&["export", base().root.to_str().unwrap(), "--format", "hdf5", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--features export-hdf5") && err.contains("libhdf5-dev"), "{err}");
    assert!(!out.exists() && !dir.join("h5.partial").exists(), "a failed export leaves nothing");
    let _ = std::fs::remove_dir_all(&dir);
}

#[cfg(feature = "export-hdf5")]
#[test]
fn export_hdf5_matches_the_recorded_data_read_back_by_h5py() {
    use hvla_daemon::dataset::frames::FrameReader;
    if !have_ffmpeg("export_hdf5") {
        return;
    }
    let base = base();
    let dir = scratch("hdf5");
    let out = dir.join("h5");
    let o = hvla(&["export", base.root.to_str().unwrap(), "--format", "hdf5", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let Some(py) = venv_python("h5py", "the HDF5 read-back") else { return };
    for e in 0..2u64 {
        let file = out.join(format!("episode_{e}.hdf5"));
        let o = Command::new(&py).arg(repo().join("tools/check_hdf5_export.py")).arg(&file).output().unwrap();
        assert!(o.status.success(), "tools/check_hdf5_export.py: {}", String::from_utf8_lossy(&o.stderr));
        let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let n = EPISODE_FRAMES[e as usize] as usize;
        let t = n - 1;
        assert_eq!(got["attrs"]["sim"], false);
        assert_eq!(got["attrs"]["compress"], false);
        assert_eq!(got["attrs"]["frame_rate"], 30);
        assert!(got["attrs"]["action_convention"].as_str().unwrap().contains("t_{k+1}"));
        assert_eq!(got["shapes"]["/observations/qpos"], serde_json::json!([t, 14]));
        assert_eq!(got["shapes"]["/action"], serde_json::json!([t, 14]));
        assert_eq!(got["shapes"]["/observations/images/cam_high"], serde_json::json!([t, 480, 640, 3]));
        assert_eq!(got["dtypes"]["/observations/qpos"], "float32");
        assert_eq!(got["dtypes"]["/observations/images/cam_high"], "uint8");
        assert!(got["shapes"].get("/observations/effort").is_none());
        let tab = table(&base.root, e);
        let (state, leader) = (f32s(&tab, "observation.state"), f32s(&tab, "action"));
        let row = |v: &serde_json::Value, k: usize, i: usize| v[k][i].as_f64().unwrap() as f32;
        for k in 0..t {
            for i in 0..14 {
                assert_eq!(row(&got["qpos"], k, i), state[k * 14 + i], "qpos[{k}][{i}]");
                assert_eq!(row(&got["action"], k, i), leader[(k + 1) * 14 + i], "action[{k}] is the leader at k+1");
            }
        }
        // The first and last exported images are the mp4's decoded frames.
        let mut reader =
            FrameReader::open(Path::new("ffmpeg"), Path::new("ffprobe"), &video_file(&base.root, e)).unwrap();
        let mut rgb = Vec::new();
        let mut sums = Vec::new();
        while reader.next_frame(&mut rgb).unwrap() {
            sums.push(rgb.iter().map(|&b| u64::from(b)).sum::<u64>());
        }
        assert_eq!(got["image_sums"]["cam_high"][0].as_u64(), Some(sums[0]));
        assert_eq!(got["image_sums"]["cam_high"][t - 1].as_u64(), Some(sums[t - 1]));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
