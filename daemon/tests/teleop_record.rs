//! SPEC section 8 end to end: `hvla teleop --record` on the in-process world — hil_mock leaders replay a scripted
//! trajectory, the followers follow through the safety layer, the synthetic cameras render, the run's script
//! records two episodes and parks — then `hvla dataset check` passes and `tools/check_lerobot_dataset.py`
//! (pyarrow + ffprobe) confirms the schema, the frame counts and the constant frame rate. Also the operator API's
//! `record` requests against a running daemon.
//!
//! Needs ffmpeg (skipped with a printed line without it, required by CI through `HVLA_REQUIRE_FFMPEG=1`) and, for
//! the Python check, pyarrow (`tools/dataset_venv.sh`; required through `HVLA_REQUIRE_PYARROW=1`).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

/// One daemon at a time: two recording daemons (each with its world, three renderers and ffmpeg) on a 2-core
/// machine starve each other's control loop past `feedback_lost_s`.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn have_ffmpeg() -> bool {
    let ok = ["ffmpeg", "ffprobe"].iter().all(|p| {
        Command::new(p).arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
    });
    if !ok {
        assert_ne!(std::env::var("HVLA_REQUIRE_FFMPEG").as_deref(), Ok("1"), "HVLA_REQUIRE_FFMPEG=1: install ffmpeg");
        println!("skipped: ffmpeg/ffprobe not installed (apt install ffmpeg)");
    }
    ok
}

fn python() -> Option<PathBuf> {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/.venv-dataset/bin/python");
    [venv, PathBuf::from("python3")].into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import pyarrow"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    })
}

/// The default config with small simulated cameras (3 × 160×120 keep a 2-core machine's control loop on time) and
/// leaders that start at the followers' rest pose and then move.
fn workdir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hvla-teleop-record-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).expect("write");
    let leader = |mirror: f64| {
        format!(
            "samples = [\n  [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],\n  [1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],\n  \
             [5.0, {a}, 0.9, -0.8, 0.0, 0.5, 0.0, 0.05],\n  [9.0, {b}, 1.1, -1.0, {c}, 0.4, {d}, 0.0],\n]\n",
            a = 0.3 * mirror,
            b = -0.2 * mirror,
            c = 0.2 * mirror,
            d = 0.3 * mirror
        )
    };
    let config = format!(
        "{}\n[cameras]\nwidth_px = 160\nheight_px = 120\n\n[mock.left_leader]\n{}\n[mock.right_leader]\n{}",
        hvla_daemon::config::DEFAULT_CONFIG_TOML,
        leader(1.0),
        leader(-1.0)
    );
    std::fs::write(dir.join("teleop.toml"), config).expect("write");
    dir
}

/// `hvla MODE ARGS… DIR/teleop.toml --record DIR/dataset --socket DIR/hvla.sock`, plain-text logs.
fn hvla_recording(dir: &Path, args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hvla"));
    cmd.args(args)
        .arg(dir.join("teleop.toml"))
        .arg("--record")
        .arg(dir.join("dataset"))
        .arg("--socket")
        .arg(dir.join("hvla.sock"))
        .env("HVLA_LOG_FORMAT", "text");
    cmd
}

/// `hvla dataset check DATASET`: its exit code and everything it printed.
fn dataset_check(dataset: &Path) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_hvla")).args(["dataset", "check"]).arg(dataset).output().expect("check");
    (out.status.code(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn teleop_records_two_episodes_that_pass_the_dataset_checks() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if !have_ffmpeg() {
        return;
    }
    let dir = workdir("e2e");
    let dataset = dir.join("dataset");
    let out = hvla_recording(
        &dir,
        &["teleop", "--no-rt", "--episodes", "2", "--episode-s", "2", "--task", "raise both arms"],
    )
    .args(["--duration-s", "60"])
    .output()
    .expect("hvla teleop runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    for expected in [
        "recording episode 0",
        "episode 0 saved: \"raise both arms\"",
        "episode 1 saved: \"raise both arms\"",
        "the scripted episodes are recorded; parking",
        "recording: 2 episodes saved in the dataset",
    ] {
        assert!(stderr.contains(expected), "missing {expected:?} in:\n{stderr}");
    }
    let (code, text) = dataset_check(&dataset);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("2 episodes"), "{text}");
    // The episodes carry the run's metadata: teleop as the source, the calibration hash, both firmware versions.
    let meta = std::fs::read_to_string(dataset.join("meta/hvla/episode-000000.json")).expect("episode metadata");
    for key in ["\"teleop\"", "sha256:", "S-V1.8-6"] {
        assert!(meta.contains(key), "{key} not in the episode metadata:\n{meta}");
    }
    match python() {
        Some(py) => {
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/check_lerobot_dataset.py");
            let out = Command::new(py)
                .arg(script)
                .arg(&dataset)
                .args(["--expect-episodes", "2"])
                .output()
                .expect("python check");
            let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
            assert!(out.status.success(), "tools/check_lerobot_dataset.py:\n{text}");
            println!("{text}");
        }
        None => {
            assert_ne!(std::env::var("HVLA_REQUIRE_PYARROW").as_deref(), Ok("1"), "run tools/dataset_venv.sh");
            println!("skipped: the pyarrow check (run tools/dataset_venv.sh)");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn record_requests_through_the_operator_api() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if !have_ffmpeg() {
        return;
    }
    let dir = workdir("ctl");
    let dataset = dir.join("dataset");
    let socket = dir.join("hvla.sock");
    let mut child = hvla_recording(&dir, &["teleop", "--no-rt", "--duration-s", "60"])
        .stderr(Stdio::piped())
        .spawn()
        .expect("hvla teleop runs");
    let ctl = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
            .arg("ctl")
            .arg("--socket")
            .arg(&socket)
            .args(args)
            .output()
            .expect("ctl");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let mut log = Vec::new();
    let mut replies = Vec::new();
    let stderr = child.stderr.take().expect("stderr");
    for line in BufReader::new(stderr).lines() {
        let line = line.expect("utf-8");
        if replies.is_empty() && line.contains("teleop right: engaged") {
            replies.push(ctl(&["record", "save"]));
            replies.push(ctl(&["record", "start", "wave", "hello"]));
            std::thread::sleep(std::time::Duration::from_millis(1500));
            replies.push(ctl(&["record", "next", "wave", "goodbye"]));
            std::thread::sleep(std::time::Duration::from_millis(1500));
            replies.push(ctl(&["record", "save"]));
            replies.push(ctl(&["record", "jump"]));
            replies.push(ctl(&["park"]));
        }
        log.push(line);
    }
    let code = child.wait().expect("exit").code();
    let all = log.join("\n");
    assert_eq!(code, Some(0), "{all}");
    assert_eq!(replies.len(), 6, "{all}");
    // Nothing records yet: save is refused with the recorder's reason.
    assert_eq!(replies[0].0, Some(1), "{:?}", replies[0]);
    assert_eq!(replies[1].0, Some(0), "{:?}", replies[1]);
    assert!(replies[1].1.contains("recording episode 0: \"wave hello\""), "{:?}", replies[1]);
    assert_eq!(replies[2].0, Some(0), "{:?}", replies[2]);
    assert!(
        replies[2].1.contains("episode 0 saved") && replies[2].1.contains("recording episode 1"),
        "{:?}",
        replies[2]
    );
    assert_eq!(replies[3].0, Some(0), "{:?}", replies[3]);
    assert!(replies[3].1.contains("episode 1 saved: \"wave goodbye\""), "{:?}", replies[3]);
    assert_eq!(replies[4].0, Some(1), "{:?}", replies[4]);
    assert!(replies[4].2.contains("not an episode command"), "{:?}", replies[4]);
    let (code, text) = dataset_check(&dataset);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("2 episodes") && text.contains("2 tasks"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_policy_rollout_is_recorded_the_same_way_with_its_chunks() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if !have_ffmpeg() {
        return;
    }
    let dir = workdir("rollout");
    let dataset = dir.join("dataset");
    let out = hvla_recording(
        &dir,
        &["run", "--no-rt", "--episodes", "1", "--episode-s", "2", "--task", "demo pick and place"],
    )
    .output()
    .expect("hvla run runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("episode 0 saved: \"demo pick and place\""), "{stderr}");
    let (code, text) = dataset_check(&dataset);
    assert_eq!(code, Some(0), "{text}");
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dataset.join("meta/hvla/episode-000000.json")).expect("episode metadata"),
    )
    .expect("JSON");
    assert_eq!(meta["metadata"]["source"], "policy_rollout", "{meta}");
    // The demo policy's chunks taken during the episode: obs_id, hand-off seq, key-action.
    let rollout = meta["rollout"].as_array().expect("rollout records");
    assert!(!rollout.is_empty(), "{meta}");
    assert!(rollout[0]["obs_id"].as_u64().is_some() && rollout[0]["chunk_seq"].as_u64().is_some(), "{}", rollout[0]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kill_9_mid_episode_keeps_the_saved_episode_and_the_next_start_cleans_up() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if !have_ffmpeg() {
        return;
    }
    let dir = workdir("kill9");
    let dataset = dir.join("dataset");
    let mut child = hvla_recording(
        &dir,
        &["teleop", "--no-rt", "--episodes", "3", "--episode-s", "2", "--task", "before the crash"],
    )
    .args(["--duration-s", "60"])
    .stderr(Stdio::piped())
    .spawn()
    .expect("hvla teleop runs");
    let mut log = Vec::new();
    let mut killed = false;
    let mut saw_saved = false;
    for line in BufReader::new(child.stderr.take().expect("stderr")).lines() {
        let line = line.expect("utf-8");
        saw_saved |= line.contains("episode 0 saved");
        if saw_saved && !killed && line.contains("recording episode 1") {
            // Mid-episode: a second of episode 1 is in its temp files.
            std::thread::sleep(std::time::Duration::from_millis(1000));
            // SAFETY: kill(2) with a valid pid of our own child and SIGKILL; no memory is involved.
            assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) }, 0);
            killed = true;
        }
        log.push(line);
    }
    let _ = child.wait();
    assert!(killed, "never reached episode 1:\n{}", log.join("\n"));
    // The next daemon on the same directory recovers or deletes what the crash left, and says so.
    let out =
        hvla_recording(&dir, &["teleop", "--no-rt", "--duration-s", "3"]).output().expect("hvla teleop runs again");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let recovery = stderr.lines().find(|l| l.contains("recording into")).expect("the recovery line");
    assert!(recovery.contains("deleted: [") && !recovery.contains("deleted: []"), "nothing cleaned up: {recovery}");
    let (code, text) = dataset_check(&dataset);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("1 episodes"), "the saved episode (and only it) is there: {text}");
    let _ = std::fs::remove_dir_all(&dir);
}
