//! Recording in `hvla teleop` and `hvla run` (SPEC section 8): the recorder thread fed from the loop's tick records and the camera threads, episode control from the operator API, the terminal and the demo script, and the progress line.
//!
//! Nothing here runs on the control thread. The loop's `TickRecord`s already reach the main thread through the
//! telemetry ring (every tick, drops counted); the main thread turns each into a `StateRecord` (FK for the TCP in
//! the base and camera frames, the leader command, the sent command, `projected`) and pushes it into the recorder's
//! bounded ring, so recording adds no work to the 200 Hz tick. Each camera thread pushes its frames into its own
//! ring. Saving an episode waits for ffmpeg; it runs on a thread of its own so the main loop keeps going.

#![allow(non_snake_case)] // frame names: cam_T_base, base_T_ee

use std::io::BufRead;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread;
use std::time::Duration;

use hvla_drivers::camera::{Camera, CameraFrame as DriverFrame, CameraName};
use hvla_policy::action::{arm_u_from_base, dual, euler_from_rotation_rad};
use hvla_policy::frames::FrameStore;
use hvla_policy::observation::{CameraFrame, CameraId};
use hvla_safety::kinematics::ArmModel;
use nalgebra::Isometry3;

use crate::control::{JOINTS, SharedFlags, TickRecord};
use crate::recorder::{
    CameraProducer, EpisodeMetadata, RecorderConfig, RecorderHandle, RecorderInputs, RecorderProgress, RolloutProducer,
    RolloutRecord, StateProducer, StateRecord, spawn_recorder,
};

/// An episode command, from the operator API, the terminal or the demo script.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EpisodeCommand {
    /// Start recording an episode of this task (`None`: the current task).
    Start(Option<String>),
    /// Save the episode being recorded.
    Save,
    /// Throw the episode being recorded away.
    Discard,
    /// Throw it away and start it again, same task.
    Rerecord,
    /// Save the current episode (if any) and start one of this task.
    Next(String),
}

impl EpisodeCommand {
    /// Parses a terminal line or an operator request's action: `start [TASK]`, `save`, `discard`, `rerecord`,
    /// `next TASK`.
    pub fn parse(line: &str) -> Result<EpisodeCommand, String> {
        let line = line.trim();
        let (word, rest) = line.split_once(char::is_whitespace).map_or((line, ""), |(w, r)| (w, r.trim()));
        let task = (!rest.is_empty()).then(|| rest.to_string());
        match (word, task) {
            ("start", task) => Ok(EpisodeCommand::Start(task)),
            ("save", None) => Ok(EpisodeCommand::Save),
            ("discard", None) => Ok(EpisodeCommand::Discard),
            ("rerecord", None) => Ok(EpisodeCommand::Rerecord),
            ("next", Some(task)) => Ok(EpisodeCommand::Next(task)),
            ("next", None) => Err("next needs the next task's text: `next put the cup on the plate`".into()),
            _ => Err(format!(
                "{line:?} is not an episode command; expected start [TASK], save, discard, rerecord or next TASK"
            )),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            EpisodeCommand::Start(_) => "start",
            EpisodeCommand::Save => "save",
            EpisodeCommand::Discard => "discard",
            EpisodeCommand::Rerecord => "rerecord",
            EpisodeCommand::Next(_) => "next",
        }
    }
}

/// The recording options `hvla run` and `hvla teleop` share.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct RecordArgs {
    /// Record LeRobot v3.0 episodes into DIR (three cameras at 30 fps, the loop's state at 200 Hz); episodes are
    /// started and saved with `hvla ctl record start|save|discard|rerecord|next`, or typed on the terminal.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// The task text of the recorded episodes.
    #[arg(long, value_name = "TEXT", default_value = "teleoperated demonstration")]
    pub task: String,
    /// With --record: the run's own script records N episodes of --episode-s each (from the first tick the arms
    /// follow: Running, and in teleop both arms engaged), then parks.
    #[arg(long, value_name = "N")]
    pub episodes: Option<u32>,
    /// Length of each scripted episode (--episodes), s.
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub episode_s: f64,
}

/// How long the end of a run waits for the recorder thread (and its ffmpeg children) to stop.
pub const SHUTDOWN_WAIT: Duration = Duration::from_secs(15);

/// What `--record` asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingPlan {
    pub dir: PathBuf,
    pub task: String,
    /// The demo script records this many episodes by itself (`None`: the operator drives).
    pub auto_episodes: Option<u32>,
    /// Length of each scripted episode, s.
    pub auto_episode_s: f64,
}

/// The recorder and what feeds it from the main thread.
pub struct Recording {
    handle: Arc<RecorderHandle>,
    state: StateProducer,
    rollout: RolloutProducer,
    models: [ArmModel; 2],
    cam_T_base: [Isometry3<f64>; 2],
    open_m: [f64; 2],
    task: String,
    /// Episode commands whose result is not reported yet.
    results: mpsc::Receiver<(EpisodeCommand, Result<String, String>)>,
    results_tx: mpsc::Sender<(EpisodeCommand, Result<String, String>)>,
    busy: Arc<AtomicBool>,
    /// State records dropped by a full ring so far (none are offered while no episode records).
    pub dropped_records: u64,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording").field("task", &self.task).finish_non_exhaustive()
    }
}

/// Answers an operator request with an episode command's outcome (detail, or why it was refused).
pub type EpisodeReply = Box<dyn FnOnce(Result<String, String>) + Send>;

/// The recorder's camera rings, by camera.
pub type CameraSinks = Vec<CameraProducer>;

impl Recording {
    /// Starts the recorder thread on `plan.dir` (recovering crash leftovers there); returns the camera rings for
    /// the camera threads.
    pub fn start(
        plan: &RecordingPlan,
        metadata: EpisodeMetadata,
        models: [ArmModel; 2],
        cam_T_base: [Isometry3<f64>; 2],
        open_m: [f64; 2],
    ) -> Result<(Recording, CameraSinks), String> {
        let (handle, inputs) = spawn_recorder(RecorderConfig::new(&plan.dir))
            .map_err(|e| format!("cannot record into {}: {e}", plan.dir.display()))?;
        handle.set_metadata(metadata).map_err(|e| e.to_string())?;
        let RecorderInputs { state, cameras, rollout } = inputs;
        let (results_tx, results) = mpsc::channel();
        let recording = Recording {
            handle: Arc::new(handle),
            state,
            rollout,
            models,
            cam_T_base,
            open_m,
            task: plan.task.clone(),
            results,
            results_tx,
            busy: Arc::new(AtomicBool::new(false)),
            dropped_records: 0,
        };
        Ok((recording, cameras))
    }

    /// The recorder (progress, recovery report).
    pub fn handle(&self) -> &RecorderHandle {
        &self.handle
    }

    /// One tick of the loop: its state record (and a rollout record when a chunk was taken).
    pub fn on_tick(&mut self, rec: &TickRecord) {
        let half = |q: &[f64; JOINTS], i: usize| -> [f64; 6] { std::array::from_fn(|j| q[6 * i + j]) };
        let mut tcp_pose_base = [[0.0; 6]; 2];
        let mut u = [[0.0; 7]; 2];
        for i in 0..2 {
            let base_T_ee = self.models[i].base_T_ee(&half(&rec.q_meas_rad, i));
            let rpy = euler_from_rotation_rad(&base_T_ee.rotation.to_rotation_matrix());
            let t = base_T_ee.translation.vector;
            tcp_pose_base[i] = [t.x, t.y, t.z, rpy[0], rpy[1], rpy[2]];
            let open = (rec.gripper_stroke_meas_m[i] / self.open_m[i].max(1e-6)).clamp(0.0, 1.0);
            u[i] = arm_u_from_base(&self.cam_T_base[i], &base_T_ee, open);
        }
        // The leader command; for a policy rollout the executed command stands in (there is no leader).
        let (leader_q_rad, leader_gripper_stroke_m) = match &rec.teleop {
            Some(t) => (t.leader_q_rad, t.leader_gripper_stroke_m),
            None => (rec.q_cmd_rad, rec.gripper_stroke_cmd_m),
        };
        let record = StateRecord {
            t_ns: rec.t_ns,
            follower_q_rad: rec.q_meas_rad,
            follower_qd_rad_s: rec.qd_meas_rad_s,
            follower_gripper_stroke_m: rec.gripper_stroke_meas_m,
            leader_q_rad,
            leader_gripper_stroke_m,
            sent_q_rad: rec.q_cmd_rad,
            sent_gripper_stroke_m: rec.gripper_stroke_cmd_m,
            projected: rec.flags.projected,
            tcp_pose_base,
            cam_u: dual(&u[0], &u[1]),
        };
        self.state.push(&record);
        self.dropped_records = self.state.dropped();
        if let Some(c) = rec.accepted_chunk {
            let key_action = c.key_action.unwrap_or([f64::NAN; hvla_policy::ACTION_DIM]);
            let _ =
                self.rollout.push(&RolloutRecord { obs_id: c.obs_id, chunk_seq: c.seq, t_ns: rec.t_ns, key_action });
        }
    }

    /// Runs an episode command on a thread of its own (saving waits for ffmpeg); its outcome arrives through
    /// [`Recording::finished`]. `reply` (an operator request) is answered with it too. Refused while one runs.
    pub fn command(&mut self, command: EpisodeCommand, reply: Option<EpisodeReply>) {
        if self.busy.swap(true, Ordering::AcqRel) {
            let refusal = Err("the recorder is still busy with the last episode command (saving encodes the \
                               videos); try again in a moment"
                .to_string());
            if let Some(r) = reply {
                r(refusal.clone());
            }
            let _ = self.results_tx.send((command, refusal));
            return;
        }
        if let EpisodeCommand::Start(Some(task)) | EpisodeCommand::Next(task) = &command {
            self.task = task.clone();
        }
        let (handle, busy, tx, task) =
            (self.handle.clone(), self.busy.clone(), self.results_tx.clone(), self.task.clone());
        let spawned = thread::Builder::new().name("hvla-episode".into()).spawn(move || {
            let outcome = crate::panic_guard::guarded("an episode command", || run_command(&handle, &command, &task))
                .unwrap_or_else(|| Err("the episode command panicked; the recorded episodes are safe on disk".into()));
            busy.store(false, Ordering::Release);
            if let Some(r) = reply {
                r(outcome.clone());
            }
            let _ = tx.send((command, outcome));
        });
        if spawned.is_err() {
            self.busy.store(false, Ordering::Release);
        }
    }

    /// Episode commands that finished since the last call.
    pub fn finished(&mut self) -> Vec<(EpisodeCommand, Result<String, String>)> {
        self.results.try_iter().collect()
    }

    /// Whether an episode command is running.
    pub fn busy(&self) -> bool {
        self.busy.load(Ordering::Acquire)
    }

    /// The progress as the status line shows it.
    pub fn progress_line(&self) -> String {
        progress_line(&self.handle.progress())
    }

    /// Ends recording: an unsaved episode is discarded (said so), the recorder thread joins.
    pub fn finish(self) -> RecorderProgress {
        let progress = self.handle.progress();
        if progress.recording {
            tracing::warn!(
                episode = progress.episode_index,
                "recording: episode {} was not saved and is discarded ({:.1} s, {} frames); the saved ones are \
                 on disk",
                progress.episode_index,
                progress.elapsed_s,
                progress.frames
            );
        }
        // The recorder thread finishes the encoders before it ends; a stuck ffmpeg must not keep the daemon from
        // exiting (the arms are parked by now): wait a bounded time, then leave it, saying so. What is saved is on
        // disk; a partial episode's temp files are deleted at the next start.
        let handle = self.handle.clone();
        let (tx, rx) = mpsc::channel();
        let _ = thread::Builder::new().name("hvla-rec-stop".into()).spawn(move || {
            handle.shutdown();
            let _ = tx.send(());
        });
        if rx.recv_timeout(SHUTDOWN_WAIT).is_err() {
            tracing::warn!(
                "recording: the recorder did not stop within {} s (an encoder is behind); exiting anyway — the \
                 saved episodes are on disk, and the next start with this --record directory cleans up the rest",
                SHUTDOWN_WAIT.as_secs()
            );
        }
        progress
    }
}

fn run_command(handle: &RecorderHandle, command: &EpisodeCommand, task: &str) -> Result<String, String> {
    let e = |e: crate::recorder::RecorderError| e.to_string();
    match command {
        EpisodeCommand::Start(_) => {
            handle.start_episode(task).map(|i| format!("recording episode {i}: {task:?}")).map_err(e)
        }
        EpisodeCommand::Save => handle.save_episode().map(|s| summary_text(&s)).map_err(e),
        EpisodeCommand::Discard => handle.discard_episode().map(|()| "episode discarded".to_string()).map_err(e),
        EpisodeCommand::Rerecord => {
            handle.rerecord().map(|i| format!("re-recording as episode {i}: {task:?}")).map_err(e)
        }
        EpisodeCommand::Next(next) => handle
            .next_task(next)
            .map(|(saved, i)| {
                let saved = saved.map_or(String::new(), |s| format!("{}; ", summary_text(&s)));
                format!("{saved}recording episode {i}: {next:?}")
            })
            .map_err(e),
    }
}

fn summary_text(s: &crate::recorder::EpisodeSummary) -> String {
    let cams: Vec<String> =
        s.cameras.iter().map(|c| format!("{} dup {} dropped {}", c.camera, c.dup_frames, c.dropped_frames)).collect();
    format!(
        "episode {} saved: {:?}, {} frames, state records dropped {}; {}",
        s.episode_index,
        s.task,
        s.frames,
        s.state_ring_dropped,
        cams.join(", ")
    )
}

/// `rec ep 3 12.4 s 372 frames drops 0` (or `rec idle, 2 saved`).
pub fn progress_line(p: &RecorderProgress) -> String {
    if !p.recording {
        return format!("rec idle, {} saved", p.saved_episodes);
    }
    let dups: u64 = p.cameras.iter().map(|c| c.dup_frames).sum();
    let drops: u64 = p.cameras.iter().map(|c| c.dropped_frames + c.ring_dropped).sum::<u64>() + p.state_ring_dropped;
    format!("rec ep {} {:.1} s {} frames dup {dups} drops {drops}", p.episode_index, p.elapsed_s, p.frames)
}

/// Where a camera thread sends its frames: the policy's frame store (third-person only) and the recorder.
#[derive(Debug)]
pub struct FrameSinks {
    pub store: Option<(Arc<FrameStore>, CameraId)>,
    pub recorder: Option<CameraProducer>,
}

/// One camera's capture thread: frames into the policy's frame store and the recorder; a failing third-person
/// camera raises `camera_lost` (the policy's concern, not the recording's: the recorder duplicates and counts).
pub fn start_camera_thread(
    mut camera: Box<dyn Camera>,
    mut sinks: FrameSinks,
    flags: Arc<SharedFlags>,
    stop: Arc<AtomicBool>,
) -> Result<thread::JoinHandle<()>, String> {
    let name = camera.name();
    thread::Builder::new()
        .name(format!("camera-{}", name.as_str()))
        .spawn(move || {
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let mut frame = DriverFrame::new(camera.name());
                let mut failures = 0u32;
                while !stop.load(Ordering::Acquire) {
                    match camera.next_frame(&mut frame, Duration::from_millis(500)) {
                        Ok(()) => {
                            failures = 0;
                            if let Some(r) = sinks.recorder.as_mut() {
                                r.push(&frame);
                            }
                            if let Some((store, id)) = &sinks.store {
                                let pixels: Arc<[u8]> = Arc::from(frame.rgb.as_slice());
                                if let Ok(f) = CameraFrame::new(
                                    *id,
                                    frame.stamp.as_nanos(),
                                    frame.width_px,
                                    frame.height_px,
                                    pixels,
                                ) {
                                    store.publish(f);
                                }
                            }
                        }
                        Err(e) => {
                            failures += 1;
                            if failures == 1 {
                                tracing::warn!(camera = name.as_str(), "{e}");
                            }
                            if sinks.store.is_some() {
                                flags.camera_lost.store(true, Ordering::Release);
                            }
                        }
                    }
                }
            }));
            if result.is_err() {
                flags.thread_panicked.store(true, Ordering::Release);
            }
        })
        .map_err(|e| format!("cannot start the {} camera thread: {e}", name.as_str()))
}

/// Episode commands typed on the terminal (one per line), when stdin is one: `start [TASK]`, `save`, `discard`,
/// `rerecord`, `next TASK`. The reader thread ends with stdin.
pub fn terminal_commands() -> Option<mpsc::Receiver<Result<EpisodeCommand, String>>> {
    // SAFETY: isatty(2) on the process's own stdin descriptor reads no memory of ours.
    if unsafe { libc::isatty(libc::STDIN_FILENO) } != 1 {
        return None;
    }
    let (tx, rx) = mpsc::channel();
    let spawned = thread::Builder::new().name("hvla-terminal".into()).spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { return };
            if line.trim().is_empty() {
                continue;
            }
            if tx.send(EpisodeCommand::parse(&line)).is_err() {
                return;
            }
        }
    });
    spawned.ok().map(|_| rx)
}

/// The camera names recorded, in the recorder's order.
pub fn recorded_cameras() -> [CameraName; 3] {
    CameraName::ALL
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_commands_parse_and_name_what_is_wrong() {
        assert_eq!(EpisodeCommand::parse("start"), Ok(EpisodeCommand::Start(None)));
        assert_eq!(
            EpisodeCommand::parse(" start  pick the cup "),
            Ok(EpisodeCommand::Start(Some("pick the cup".into())))
        );
        assert_eq!(EpisodeCommand::parse("save"), Ok(EpisodeCommand::Save));
        assert_eq!(EpisodeCommand::parse("discard"), Ok(EpisodeCommand::Discard));
        assert_eq!(EpisodeCommand::parse("rerecord"), Ok(EpisodeCommand::Rerecord));
        assert_eq!(EpisodeCommand::parse("next stack the blocks"), Ok(EpisodeCommand::Next("stack the blocks".into())));
        assert!(EpisodeCommand::parse("next").unwrap_err().contains("next task's text"));
        assert!(EpisodeCommand::parse("save now").unwrap_err().contains("expected start"));
        assert!(EpisodeCommand::parse("jump").unwrap_err().contains("expected start"));
    }

    #[test]
    fn the_progress_line() {
        let mut p = RecorderProgress { saved_episodes: 2, ..RecorderProgress::default() };
        assert_eq!(progress_line(&p), "rec idle, 2 saved");
        p.recording = true;
        p.episode_index = 2;
        p.elapsed_s = 4.25;
        p.frames = 127;
        assert_eq!(progress_line(&p), "rec ep 2 4.2 s 127 frames dup 0 drops 0");
    }
}
