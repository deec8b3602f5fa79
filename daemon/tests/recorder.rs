//! The recorder end to end: synthetic 200 Hz state records and camera frames for two episodes into a LeRobot v3.0
//! dataset, then `hvla dataset check` and the Python check (pyarrow + ffprobe); crash recovery, including a recorder
//! process killed with SIGKILL mid-episode.
//!
//! Needs the system ffmpeg: without it these tests print `skipped: …` and pass, unless `HVLA_REQUIRE_FFMPEG=1` (as
//! `.ci/run` sets). The Python check needs pyarrow (tools/.venv-dataset or python3): skipped likewise unless
//! `HVLA_REQUIRE_PYARROW=1`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use hvla_daemon::dataset_cmd::check_dataset;
use hvla_daemon::recorder::{RecorderConfig, RecorderHandle, RecorderInputs, StateRecord, spawn_recorder};
use hvla_drivers::camera::{CameraFrame, CameraName};
use hvla_drivers::time::MonoTime;

const CAMERAS: [CameraName; 2] = [CameraName::High, CameraName::LeftWrist];
const W: u32 = 128;
const H: u32 = 96;

fn have_ffmpeg(test: &str) -> bool {
    let ok = Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
        && Command::new("ffprobe")
            .arg("-version")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
    if !ok {
        if std::env::var("HVLA_REQUIRE_FFMPEG").as_deref() == Ok("1") {
            panic!("HVLA_REQUIRE_FFMPEG=1 but ffmpeg/ffprobe cannot run: install ffmpeg: apt install ffmpeg");
        }
        println!("skipped: {test}: ffmpeg/ffprobe not installed (apt install ffmpeg)");
    }
    ok
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hvla-rec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn config(root: &Path) -> RecorderConfig {
    let mut c = RecorderConfig::new(root);
    c.cameras = CAMERAS.to_vec();
    // The test pushes a whole episode at once, faster than real time: room for all of it.
    c.camera_ring_capacity = 64;
    c.state_ring_capacity = 1000;
    c
}

fn state(t_ns: u64, t0_ns: u64) -> StateRecord {
    let s = (t_ns - t0_ns) as f64 * 1e-9;
    let mut r = StateRecord::zeroed(t_ns);
    for j in 0..12 {
        r.follower_q_rad[j] = 0.1 * j as f64 + s;
        r.follower_qd_rad_s[j] = 1.0;
        r.leader_q_rad[j] = 0.1 * j as f64 + s + 0.01;
        r.sent_q_rad[j] = 0.1 * j as f64 + s + 0.005;
    }
    // The left gripper closes at 0.5 s, the right one stays open.
    let left_open = s < 0.5;
    r.follower_gripper_stroke_m = [if left_open { 0.07 } else { 0.01 }, 0.07];
    r.leader_gripper_stroke_m = r.follower_gripper_stroke_m;
    r.sent_gripper_stroke_m = r.follower_gripper_stroke_m;
    r.projected = (t_ns / 5_000_000).is_multiple_of(7);
    r.tcp_pose_base = [[0.3 + s, 0.0, 0.2, 0.0, 1.5, 3.0], [0.3, -s, 0.2, 0.0, 1.5, -3.0]];
    r.cam_u = [0.1, 0.2, 0.5 + s, 0.0, 0.1, 0.2, f64::from(u8::from(left_open)), -0.1, 0.2, 0.6, 0.0, 0.1, 0.2, 1.0];
    r
}

fn frame(camera: CameraName, seq: u64, stamp_ns: u64) -> CameraFrame {
    let mut f = CameraFrame::new(camera);
    f.resize(W, H);
    for (i, px) in f.rgb.chunks_exact_mut(3).enumerate() {
        let x = (i as u32 % W) as u8;
        px.copy_from_slice(&[x.wrapping_add(seq as u8 * 8), (i / W as usize) as u8, camera.index() as u8 * 80]);
    }
    f.stamp = MonoTime::from_nanos(stamp_ns);
    f.sequence = seq;
    f
}

/// Feeds `duration_s` of one episode starting at `t0_ns`: 200 Hz state, 30 fps frames with a little jitter; the
/// left wrist camera loses its frame 10.
fn feed(inputs: &mut RecorderInputs, t0_ns: u64, duration_s: f64) {
    let ticks = (duration_s * 200.0) as u64;
    for i in 0..ticks {
        let t = t0_ns + i * 5_000_000;
        assert!(inputs.state.push(&state(t, t0_ns)));
    }
    let frames = (duration_s * 30.0) as u64;
    for (ci, producer) in inputs.cameras.iter_mut().enumerate() {
        for k in 0..frames {
            if ci == 1 && k == 10 {
                continue;
            }
            let jitter_ns = (k % 3) * 2_000_000;
            let stamp = t0_ns + k * 1_000_000_000 / 30 + jitter_ns + 1_000_000;
            assert!(producer.push(&frame(producer.camera(), k, stamp)));
        }
    }
}

fn record_episode(handle: &RecorderHandle, inputs: &mut RecorderInputs, task: &str, t0_ns: u64) -> u64 {
    let e = handle.start_episode(task).expect("start");
    feed(inputs, t0_ns, 1.0);
    let summary = handle.save_episode().expect("save");
    assert_eq!(summary.episode_index, e);
    // 200 records from t0 to t0 + 0.995 s: grid slots 0..=29.
    assert_eq!(summary.frames, 30);
    let high = &summary.cameras[0];
    let wrist = &summary.cameras[1];
    assert_eq!((high.dup_frames, high.dropped_frames, high.ring_dropped), (0, 0, 0));
    assert_eq!(wrist.dup_frames, 1, "{summary:?}");
    assert_eq!(wrist.dropped_frames, 1, "the sequence gap is counted: {summary:?}");
    e
}

fn assert_clean(root: &Path) {
    let (summary, problems) = check_dataset(root, Path::new("ffprobe"));
    assert!(problems.is_empty(), "dataset check found problems:\n{}", problems.join("\n"));
    println!("dataset check: {summary}");
}

fn python() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let venv = root.join("tools/.venv-dataset/bin/python");
    let candidates = [venv, PathBuf::from("python3")];
    candidates.into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import pyarrow"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    })
}

fn python_check(root: &Path, expect_episodes: u64) {
    let Some(py) = python() else {
        if std::env::var("HVLA_REQUIRE_PYARROW").as_deref() == Ok("1") {
            panic!("HVLA_REQUIRE_PYARROW=1 but no python with pyarrow: run tools/dataset_venv.sh");
        }
        println!("skipped: the pyarrow check (no python3 with pyarrow; pip install pyarrow)");
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/check_lerobot_dataset.py");
    let out = Command::new(py)
        .arg(script)
        .arg(root)
        .args(["--expect-episodes", &expect_episodes.to_string()])
        .output()
        .expect("run the python check");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{text}");
    assert!(out.status.success(), "tools/check_lerobot_dataset.py failed:\n{text}");
}

#[test]
fn two_episodes_make_a_valid_lerobot_dataset() {
    if !have_ffmpeg("two_episodes_make_a_valid_lerobot_dataset") {
        return;
    }
    let root = temp_dir("e2e");
    let (handle, mut inputs) = spawn_recorder(config(&root)).expect("spawn");
    handle
        .set_metadata(hvla_daemon::recorder::EpisodeMetadata {
            calibration_hash: Some("abc123".into()),
            firmware_versions: [Some("S-V1.8-6".into()), Some("S-V1.8-6".into())],
            source: Some("teleop".into()),
            ..Default::default()
        })
        .expect("metadata");
    // Nothing is recorded between episodes.
    assert!(!inputs.state.push(&StateRecord::zeroed(1)));
    assert_eq!(record_episode(&handle, &mut inputs, "pick up the cube", 10_000_000_000), 0);
    // A discarded try leaves nothing behind and keeps the index.
    handle.start_episode("pick up the cube").expect("start");
    feed(&mut inputs, 20_000_000_000, 0.3);
    assert_eq!(handle.rerecord().expect("rerecord"), 1);
    handle.discard_episode().expect("discard");
    assert_eq!(record_episode(&handle, &mut inputs, "stack the cups", 30_000_000_000), 1);
    let progress = handle.progress();
    assert!(!progress.recording);
    assert_eq!(progress.saved_episodes, 2);
    drop(handle);

    assert_clean(&root);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["total_episodes"], 2);
    assert_eq!(info["total_frames"], 60);
    assert_eq!(info["total_tasks"], 2);
    assert_eq!(info["features"]["observation.state"]["names"][6], "left_gripper_stroke_m");
    assert_eq!(info["features"]["observation.images.cam_high"]["shape"], serde_json::json!([H, W, 3]));
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("meta/hvla/episode-000001.json")).unwrap()).unwrap();
    assert_eq!(side["metadata"]["calibration_hash"], "abc123");
    assert_eq!(side["cameras"][1]["dup_frames"], 1);

    // Key-actions: the left gripper closes at 0.5 s (frame 15), so frames 0..=15 point at frame 15's state and
    // the rest at the last frame; the right one never changes, so every frame points at the last.
    let (table, _) = hvla_daemon::recorder::format::read_table(&root.join("data/chunk-000/file-000.parquet")).unwrap();
    let Some((_, hvla_daemon::recorder::format::Values::F32(left))) = table.column("key_action_left") else {
        panic!("no key_action_left");
    };
    assert_eq!(left[6], 0.0, "frame 0's left label is the closed gripper at frame 15");
    assert_eq!(left[15 * 7 + 6], 0.0);
    let u = table.cam_u();
    assert!((f64::from(left[2]) - u[15][2]).abs() < 1e-6);
    assert!((f64::from(left[16 * 7 + 2]) - u[29][2]).abs() < 1e-6);

    // The CLI says the same, and names a missing video.
    let hvla = env!("CARGO_BIN_EXE_hvla");
    let ok = Command::new(hvla).args(["dataset", "check"]).arg(&root).output().unwrap();
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    python_check(&root, 2);

    let video = root.join("videos/observation.images.cam_left_wrist/chunk-000/file-001.mp4");
    std::fs::rename(&video, root.join("moved.mp4")).unwrap();
    let bad = Command::new(hvla).args(["dataset", "check"]).arg(&root).output().unwrap();
    assert_eq!(bad.status.code(), Some(1));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("file-001.mp4 is missing"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn saved_episodes_survive_lost_meta_files_and_torn_writes() {
    if !have_ffmpeg("saved_episodes_survive_lost_meta_files_and_torn_writes") {
        return;
    }
    let root = temp_dir("recover");
    let backup = temp_dir("recover-meta0");
    // The LeRobot meta files (not meta/hvla, which each save writes before its data file).
    let lerobot_meta = ["info.json", "stats.json", "tasks.parquet", "episodes/chunk-000/file-000.parquet"];
    {
        let (handle, mut inputs) = spawn_recorder(config(&root)).expect("spawn");
        record_episode(&handle, &mut inputs, "task a", 1_000_000_000);
        for f in lerobot_meta {
            let to = backup.join(f);
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(root.join("meta").join(f), to).unwrap();
        }
        record_episode(&handle, &mut inputs, "task b", 5_000_000_000);
    }
    // A crash after episode 1's data file was renamed, before the meta files were rewritten: they are as after
    // episode 0. And an episode 2 that never finished: a torn temp data file and an orphaned video.
    for f in lerobot_meta {
        std::fs::copy(backup.join(f), root.join("meta").join(f)).unwrap();
    }
    std::fs::write(root.join("data/chunk-000/file-002.parquet.partial"), b"PAR1 torn").unwrap();
    std::fs::write(root.join("videos/observation.images.cam_high/chunk-000/file-002.mp4"), b"not a video").unwrap();

    let (handle, mut inputs) = spawn_recorder(config(&root)).expect("reopen");
    assert_eq!(handle.recovery().recovered, vec![1], "episode 1 was saved: it is added back");
    assert_eq!(handle.recovery().deleted.len(), 2, "{:?}", handle.recovery());
    assert_eq!(handle.progress().saved_episodes, 2);
    assert_eq!(record_episode(&handle, &mut inputs, "task a", 9_000_000_000), 2);
    drop(handle);
    assert_clean(&root);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!((info["total_episodes"].as_u64(), info["total_tasks"].as_u64()), (Some(3), Some(2)));

    // A finished data file still under its temp name (a crash between fsync and rename) is finalized.
    std::fs::rename(root.join("data/chunk-000/file-002.parquet"), root.join("data/chunk-000/file-002.parquet.partial"))
        .unwrap();
    for f in lerobot_meta {
        std::fs::copy(backup.join(f), root.join("meta").join(f)).unwrap();
    }
    let (handle, _inputs) = spawn_recorder(config(&root)).expect("reopen");
    assert_eq!(handle.recovery().recovered, vec![1, 2]);
    drop(handle);
    assert_clean(&root);
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&backup);
}

/// The child side of the SIGKILL test: records one episode, starts another, says READY and waits to be killed.
#[test]
fn kill_child_entry() {
    let Ok(dir) = std::env::var("HVLA_RECORDER_KILL_CHILD") else {
        return; // only runs when re-executed by the test below
    };
    let root = PathBuf::from(dir);
    let (handle, mut inputs) = spawn_recorder(config(&root)).expect("spawn");
    record_episode(&handle, &mut inputs, "task before the crash", 1_000_000_000);
    handle.start_episode("the episode that dies").expect("start");
    feed(&mut inputs, 5_000_000_000, 0.5);
    // Let the encoders start writing their temp files.
    while handle.progress().frames < 10 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    println!("READY");
    loop {
        std::thread::sleep(std::time::Duration::from_secs(1));
    }
}

#[test]
fn a_recorder_killed_mid_episode_keeps_the_saved_episodes() {
    if !have_ffmpeg("a_recorder_killed_mid_episode_keeps_the_saved_episodes") {
        return;
    }
    let root = temp_dir("kill9");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "kill_child_entry", "--nocapture", "--test-threads=1"])
        .env("HVLA_RECORDER_KILL_CHILD", &root)
        .stdout(Stdio::piped())
        .spawn()
        .expect("re-exec the test binary");
    let stdout = child.stdout.take().unwrap();
    let ready = BufReader::new(stdout).lines().map_while(Result::ok).any(|l| l.contains("READY"));
    assert!(ready, "the child never got to READY");
    // SIGKILL: no destructor, no flush.
    child.kill().expect("kill -9");
    let _ = child.wait();

    let (summary, problems) = check_dataset(&root, Path::new("ffprobe"));
    // The dying episode's temp videos are still there until the recorder reopens the directory.
    assert!(problems.iter().all(|p| p.contains("leftover")), "{problems:?}");
    println!("before recovery: {summary}; {problems:?}");

    let (handle, mut inputs) = spawn_recorder(config(&root)).expect("reopen");
    assert!(handle.recovery().recovered.is_empty());
    assert!(!handle.recovery().deleted.is_empty(), "the dead episode's temp files are deleted");
    assert_eq!(handle.progress().saved_episodes, 1, "the episode saved before the crash is there");
    assert_eq!(record_episode(&handle, &mut inputs, "after the crash", 9_000_000_000), 1);
    drop(handle);
    assert_clean(&root);
    python_check(&root, 2);
    let _ = std::fs::remove_dir_all(&root);
}
