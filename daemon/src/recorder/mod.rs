//! The recorder (SPEC section 8): teleop demonstrations and policy rollouts into a LeRobot v3.0 dataset, from its
//! own thread fed by bounded rings.
//!
//! The pieces: [`records`] (what the control, camera and policy threads push, and their producers), [`grid`] (the
//! fixed 30 fps grid: state interpolation, nearest camera frame), [`format`] (features, parquet, stats),
//! [`video`] (ffmpeg as a child process), [`store`] (the directory, crash safety and recovery).
//!
//! How an integrator uses it: [`spawn_recorder`] with a [`RecorderConfig`] returns a [`RecorderHandle`] (episode
//! control, from any thread) and the [`RecorderInputs`]: one [`StateProducer`] for the control thread (push a
//! [`StateRecord`] every tick: never allocates, never blocks), one [`CameraProducer`] per camera for the capture
//! threads, and a [`RolloutProducer`] for the policy runner. Producers drop their input while no episode records.

pub mod format;
pub mod grid;
pub mod records;
pub mod store;
pub mod video;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hvla_drivers::camera::{CameraFrame, CameraName};

pub use records::{CameraProducer, EpisodeMetadata, RolloutProducer, RolloutRecord, StateProducer, StateRecord};
pub use store::{CameraEpisodeStats, Recovery};

use format::Table;
use grid::{FramePicker, Slot, StateGrid};
use records::RingCounters;
use store::{Dataset, EpisodeSidecar};
use video::{EncodeMsg, EncoderJob, VideoEncoder};

/// How to record.
#[derive(Clone, Debug)]
pub struct RecorderConfig {
    /// The dataset directory (created if missing; an existing one is appended to).
    pub root: PathBuf,
    /// The grid's frame rate (SPEC: 30).
    pub fps: u32,
    /// The cameras recorded, one video each, in this order.
    pub cameras: Vec<CameraName>,
    /// State records the ring holds (at 200 Hz: 400 = 2 s of recorder stall before drops).
    pub state_ring_capacity: usize,
    /// Frames each camera ring holds.
    pub camera_ring_capacity: usize,
    /// Rollout records the ring holds.
    pub rollout_ring_capacity: usize,
    /// The ffmpeg program.
    pub ffmpeg: PathBuf,
    /// Force an encoder (`libsvtav1` or `libx264`) instead of probing for the best.
    pub encoder: Option<String>,
    /// How often the recorder thread drains its rings.
    pub poll_period: Duration,
}

impl RecorderConfig {
    /// The defaults: 30 fps, the three Cobot Magic cameras, 2 s of state ring, ffmpeg from `PATH`.
    pub fn new(root: impl Into<PathBuf>) -> RecorderConfig {
        RecorderConfig {
            root: root.into(),
            fps: 30,
            cameras: CameraName::ALL.to_vec(),
            state_ring_capacity: 400,
            camera_ring_capacity: 16,
            rollout_ring_capacity: 256,
            ffmpeg: PathBuf::from("ffmpeg"),
            encoder: None,
            poll_period: Duration::from_millis(5),
        }
    }
}

/// Why a recorder call failed; the message says what to do.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RecorderError {
    /// The recorder could not start (ffmpeg missing, dataset unusable, bad config).
    Start(String),
    /// `start_episode` while one is recording.
    AlreadyRecording { episode_index: u64 },
    /// `save` / `discard` with no episode recording.
    NotRecording,
    /// The episode could not be saved (it is discarded; nothing of it is left on disk).
    Save(String),
    /// The recorder thread has stopped.
    Stopped,
}

impl std::fmt::Display for RecorderError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecorderError::Start(why) => write!(f, "the recorder cannot start: {why}"),
            RecorderError::AlreadyRecording { episode_index } => {
                write!(f, "episode {episode_index} is recording: save, discard or rerecord it before starting another")
            }
            RecorderError::NotRecording => write!(f, "no episode is recording: start one first"),
            RecorderError::Save(why) => write!(f, "the episode was not saved: {why}"),
            RecorderError::Stopped => write!(f, "the recorder thread has stopped; restart the recorder"),
        }
    }
}

impl std::error::Error for RecorderError {}

/// A saved episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub episode_index: u64,
    pub task: String,
    pub frames: u64,
    pub cameras: Vec<CameraEpisodeStats>,
    pub state_ring_dropped: u64,
}

/// Per-camera live counts of the episode recording.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraProgress {
    pub camera: String,
    pub frames: u64,
    pub dup_frames: u64,
    pub dropped_frames: u64,
    pub ring_dropped: u64,
}

/// A snapshot of what the recorder is doing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecorderProgress {
    /// Whether an episode is recording.
    pub recording: bool,
    /// The recording episode's index, else the next one's.
    pub episode_index: u64,
    pub task: Option<String>,
    /// Seconds of grid recorded so far (frames / fps).
    pub elapsed_s: f64,
    /// Grid frames so far.
    pub frames: u64,
    /// State records lost to a full ring in this episode.
    pub state_ring_dropped: u64,
    pub cameras: Vec<CameraProgress>,
    /// Episodes saved in the dataset.
    pub saved_episodes: u64,
}

/// The producers the recorder's inputs are pushed through.
#[derive(Debug)]
pub struct RecorderInputs {
    pub state: StateProducer,
    /// One per configured camera, in config order.
    pub cameras: Vec<CameraProducer>,
    pub rollout: RolloutProducer,
}

enum Command {
    Start { task: String, reply: Sender<Result<u64, RecorderError>> },
    Save { reply: Sender<Result<EpisodeSummary, RecorderError>> },
    Discard { reply: Sender<Result<(), RecorderError>> },
    SetMetadata(Box<EpisodeMetadata>),
    Shutdown,
}

/// Episode control for the recorder thread, usable from any thread (`Sync`; share it behind an `Arc`). Every call
/// waits for the recorder's answer; `save_episode` waits for the videos to finish encoding.
#[derive(Debug)]
pub struct RecorderHandle {
    commands: Sender<Command>,
    progress: Arc<Mutex<RecorderProgress>>,
    thread: Mutex<Option<JoinHandle<()>>>,
    recovery: Recovery,
    encoder: VideoEncoder,
}

impl RecorderHandle {
    fn call<T>(&self, make: impl FnOnce(Sender<Result<T, RecorderError>>) -> Command) -> Result<T, RecorderError> {
        let (tx, rx) = mpsc::channel();
        self.commands.send(make(tx)).map_err(|_| RecorderError::Stopped)?;
        rx.recv().map_err(|_| RecorderError::Stopped)?
    }

    /// Starts an episode of `task`; returns its index. Its grid starts at the first state record that arrives.
    pub fn start_episode(&self, task: &str) -> Result<u64, RecorderError> {
        let task = task.to_owned();
        self.call(|reply| Command::Start { task, reply })
    }

    /// Ends the episode and writes it (data, videos, meta); returns what was saved.
    pub fn save_episode(&self) -> Result<EpisodeSummary, RecorderError> {
        self.call(|reply| Command::Save { reply })
    }

    /// Ends the episode and throws it away.
    pub fn discard_episode(&self) -> Result<(), RecorderError> {
        self.call(|reply| Command::Discard { reply })
    }

    /// Discards the episode and starts it again with the same task (same episode index).
    pub fn rerecord(&self) -> Result<u64, RecorderError> {
        let task = self.progress().task.ok_or(RecorderError::NotRecording)?;
        self.discard_episode()?;
        self.start_episode(&task)
    }

    /// Saves the episode if one is recording, then starts the next with `task`. Returns the saved episode (if any)
    /// and the new episode's index.
    pub fn next_task(&self, task: &str) -> Result<(Option<EpisodeSummary>, u64), RecorderError> {
        let saved = if self.progress().recording { Some(self.save_episode()?) } else { None };
        Ok((saved, self.start_episode(task)?))
    }

    /// The metadata every episode started from now on carries (calibration, firmware, serials, model contract).
    pub fn set_metadata(&self, metadata: EpisodeMetadata) -> Result<(), RecorderError> {
        self.commands.send(Command::SetMetadata(Box::new(metadata))).map_err(|_| RecorderError::Stopped)
    }

    /// What the recorder is doing now.
    pub fn progress(&self) -> RecorderProgress {
        self.progress.lock().map(|p| p.clone()).unwrap_or_default()
    }

    /// What opening the dataset recovered and deleted.
    pub fn recovery(&self) -> &Recovery {
        &self.recovery
    }

    /// The video encoder in use.
    pub fn encoder(&self) -> &VideoEncoder {
        &self.encoder
    }

    /// Stops the thread; an episode still recording is discarded (and logged).
    pub fn shutdown(&self) {
        let _ = self.commands.send(Command::Shutdown);
        if let Some(t) = self.thread.lock().ok().and_then(|mut t| t.take()) {
            let _ = t.join();
        }
    }
}

impl Drop for RecorderHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Opens (and recovers) the dataset, probes ffmpeg and starts the recorder thread.
pub fn spawn_recorder(config: RecorderConfig) -> Result<(RecorderHandle, RecorderInputs), RecorderError> {
    if config.fps == 0 || config.fps > 1000 {
        return Err(RecorderError::Start(format!(
            "fps = {} is not allowed: expected 1 to 1000 (SPEC: 30)",
            config.fps
        )));
    }
    let mut seen = Vec::new();
    for c in &config.cameras {
        if seen.contains(c) {
            return Err(RecorderError::Start(format!("camera {c} is listed twice: list each camera once")));
        }
        seen.push(*c);
    }
    let encoder = video::probe_encoder(&config.ffmpeg, config.encoder.as_deref()).map_err(RecorderError::Start)?;
    let (dataset, recovery) = Dataset::open(&config.root, config.fps, &config.cameras).map_err(RecorderError::Start)?;
    let recording = Arc::new(AtomicBool::new(false));
    let (state_tx, state_rx) = rtrb::RingBuffer::new(config.state_ring_capacity.max(1));
    let state_counters = Arc::new(RingCounters::default());
    let (rollout_tx, rollout_rx) = rtrb::RingBuffer::new(config.rollout_ring_capacity.max(1));
    let rollout_counters = Arc::new(RingCounters::default());
    let mut cameras = Vec::new();
    let mut camera_rx = Vec::new();
    for &camera in &config.cameras {
        let (tx, rx) = rtrb::RingBuffer::new(config.camera_ring_capacity.max(1));
        let counters = Arc::new(RingCounters::default());
        cameras.push(CameraProducer { camera, ring: tx, recording: recording.clone(), counters: counters.clone() });
        camera_rx.push((camera, rx, counters));
    }
    let inputs = RecorderInputs {
        state: StateProducer { ring: state_tx, recording: recording.clone(), counters: state_counters.clone() },
        cameras,
        rollout: RolloutProducer { ring: rollout_tx, recording: recording.clone(), counters: rollout_counters.clone() },
    };
    let progress = Arc::new(Mutex::new(RecorderProgress {
        episode_index: dataset.next_episode_index(),
        saved_episodes: dataset.next_episode_index(),
        ..RecorderProgress::default()
    }));
    let (cmd_tx, cmd_rx) = mpsc::channel();
    let mut worker = Worker {
        fps: config.fps,
        poll_period: config.poll_period,
        encoder: encoder.clone(),
        dataset,
        recording,
        state_rx,
        state_counters,
        rollout_rx,
        rollout_counters,
        camera_rx,
        progress: progress.clone(),
        metadata: EpisodeMetadata::default(),
        active: None,
    };
    let thread = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || worker.run(cmd_rx))
        .map_err(|e| RecorderError::Start(format!("cannot start the recorder thread: {e}")))?;
    Ok((RecorderHandle { commands: cmd_tx, progress, thread: Mutex::new(Some(thread)), recovery, encoder }, inputs))
}

struct CameraTrack {
    camera: CameraName,
    picker: Option<FramePicker<Box<CameraFrame>>>,
    /// Frames that came before the first state record (the grid's start is not known yet).
    #[allow(clippy::vec_box)] // the boxes move on into the picker and the encoder without copying a frame
    early: Vec<Box<CameraFrame>>,
    encoder: Option<EncoderJob>,
    partial: PathBuf,
    encoder_failed: bool,
    frames: u64,
    ring_dropped_base: u64,
}

struct Active {
    episode_index: u64,
    task: String,
    metadata: EpisodeMetadata,
    t_start_ns: Option<u64>,
    grid: Option<StateGrid>,
    table: Table,
    cameras: Vec<CameraTrack>,
    rollout: Vec<RolloutRecord>,
    state_dropped_base: u64,
    rollout_dropped_base: u64,
    started: Instant,
}

struct Worker {
    fps: u32,
    poll_period: Duration,
    encoder: VideoEncoder,
    dataset: Dataset,
    recording: Arc<AtomicBool>,
    state_rx: rtrb::Consumer<StateRecord>,
    state_counters: Arc<RingCounters>,
    rollout_rx: rtrb::Consumer<RolloutRecord>,
    rollout_counters: Arc<RingCounters>,
    camera_rx: Vec<(CameraName, rtrb::Consumer<Box<CameraFrame>>, Arc<RingCounters>)>,
    progress: Arc<Mutex<RecorderProgress>>,
    metadata: EpisodeMetadata,
    active: Option<Active>,
}

impl Worker {
    fn run(&mut self, commands: Receiver<Command>) {
        loop {
            match commands.recv_timeout(self.poll_period) {
                Ok(Command::Start { task, reply }) => {
                    let _ = reply.send(self.start(task));
                }
                Ok(Command::Save { reply }) => {
                    let _ = reply.send(self.save());
                }
                Ok(Command::Discard { reply }) => {
                    let r = match self.active.take() {
                        Some(a) => {
                            self.abandon(a, "discarded");
                            Ok(())
                        }
                        None => Err(RecorderError::NotRecording),
                    };
                    let _ = reply.send(r);
                }
                Ok(Command::SetMetadata(m)) => self.metadata = *m,
                Ok(Command::Shutdown) | Err(RecvTimeoutError::Disconnected) => {
                    if let Some(a) = self.active.take() {
                        self.abandon(a, "discarded at shutdown");
                    }
                    return;
                }
                Err(RecvTimeoutError::Timeout) => {}
            }
            self.drain();
            self.publish_progress();
        }
    }

    fn start(&mut self, task: String) -> Result<u64, RecorderError> {
        if let Some(a) = &self.active {
            return Err(RecorderError::AlreadyRecording { episode_index: a.episode_index });
        }
        if task.trim().is_empty() {
            return Err(RecorderError::Save("the task is empty: name the task the episode demonstrates".into()));
        }
        // What is still in the rings is from before the episode.
        self.recording.store(false, Ordering::Release);
        self.drain();
        let episode_index = self.dataset.next_episode_index();
        let mut cameras = Vec::new();
        for (camera, _, counters) in &self.camera_rx {
            let key = format::video_key(*camera);
            let final_path = self.dataset.root.join(format::video_rel_path(&key, episode_index));
            let partial = store::partial_path(&final_path);
            if let Some(dir) = partial.parent() {
                std::fs::create_dir_all(dir)
                    .map_err(|e| RecorderError::Save(format!("cannot create {}: {e}", dir.display())))?;
            }
            let encoder =
                EncoderJob::start(&self.encoder, *camera, self.fps, partial.clone()).map_err(RecorderError::Save)?;
            cameras.push(CameraTrack {
                camera: *camera,
                picker: None,
                early: Vec::new(),
                encoder: Some(encoder),
                partial,
                encoder_failed: false,
                frames: 0,
                ring_dropped_base: counters.dropped.load(Ordering::Relaxed),
            });
        }
        self.active = Some(Active {
            episode_index,
            task: task.clone(),
            metadata: self.metadata.clone(),
            t_start_ns: None,
            grid: None,
            table: Table::new(self.dataset.features.clone()),
            cameras,
            rollout: Vec::new(),
            state_dropped_base: self.state_counters.dropped.load(Ordering::Relaxed),
            rollout_dropped_base: self.rollout_counters.dropped.load(Ordering::Relaxed),
            started: Instant::now(),
        });
        self.recording.store(true, Ordering::Release);
        tracing::info!(episode = episode_index, task = %task, "recording episode {episode_index}: {task}");
        self.publish_progress();
        Ok(episode_index)
    }

    /// Takes everything out of the rings; feeds it to the episode if one records, else drops it.
    fn drain(&mut self) {
        let fps = self.fps;
        while let Ok(rec) = self.state_rx.pop() {
            let Some(a) = self.active.as_mut() else { continue };
            let t_start = *a.t_start_ns.get_or_insert(rec.t_ns);
            let grid = a.grid.get_or_insert_with(|| StateGrid::new(t_start, fps));
            let table = &mut a.table;
            grid.push(&rec, |k, s| table.push_state_row(s, k, fps));
        }
        while let Ok(r) = self.rollout_rx.pop() {
            if let Some(a) = self.active.as_mut() {
                a.rollout.push(r);
            }
        }
        for (i, (_, rx, _)) in self.camera_rx.iter_mut().enumerate() {
            while let Ok(frame) = rx.pop() {
                let Some(a) = self.active.as_mut() else { continue };
                let track = &mut a.cameras[i];
                match (&mut track.picker, a.t_start_ns) {
                    (Some(p), _) => p.push(frame),
                    (None, Some(t0)) => {
                        let mut p = FramePicker::new(t0, fps);
                        for f in track.early.drain(..) {
                            p.push(f);
                        }
                        p.push(frame);
                        track.picker = Some(p);
                    }
                    (None, None) => {
                        // Keep the newest few: only frames near the (unknown) start can matter.
                        if track.early.len() >= 4 {
                            track.early.remove(0);
                        }
                        track.early.push(frame);
                    }
                }
            }
        }
        if let Some(a) = self.active.as_mut() {
            let len = a.grid.as_ref().map_or(0, StateGrid::len);
            for track in &mut a.cameras {
                if track.picker.is_none()
                    && let Some(t0) = a.t_start_ns
                {
                    let mut p = FramePicker::new(t0, fps);
                    for f in track.early.drain(..) {
                        p.push(f);
                    }
                    track.picker = Some(p);
                }
                advance(track, &mut a.table, len, false);
            }
        }
    }

    fn save(&mut self) -> Result<EpisodeSummary, RecorderError> {
        if self.active.is_none() {
            return Err(RecorderError::NotRecording);
        }
        self.recording.store(false, Ordering::Release);
        self.drain();
        let Some(mut a) = self.active.take() else {
            return Err(RecorderError::NotRecording);
        };
        let result = self.finish(&mut a);
        match result {
            Ok(summary) => {
                tracing::info!(
                    episode = summary.episode_index,
                    frames = summary.frames,
                    "saved episode {} ({} frames, {:.1} s)",
                    summary.episode_index,
                    summary.frames,
                    summary.frames as f64 / f64::from(self.fps)
                );
                self.publish_progress();
                Ok(summary)
            }
            Err(why) => {
                self.abandon(a, "not saved");
                self.publish_progress();
                Err(RecorderError::Save(why))
            }
        }
    }

    fn finish(&mut self, a: &mut Active) -> Result<EpisodeSummary, String> {
        let fps = self.fps;
        let len = a.grid.as_ref().map_or(0, StateGrid::len);
        if len == 0 {
            return Err("no state record arrived during the episode: the control thread must push a StateRecord \
                        every tick (is teleop running?)"
                .into());
        }
        let mut camera_stats = Vec::new();
        let mut videos = Vec::new();
        let mut video_infos = Vec::new();
        let mut stats = format::table_stats(&a.table);
        for track in &mut a.cameras {
            if !advance(track, &mut a.table, len, true) {
                return Err(format!(
                    "{} delivered no frame during the episode: check the camera (hvla check, its cable) and record again",
                    track.camera
                ));
            }
            let ring_dropped = self
                .camera_rx
                .iter()
                .find(|(c, _, _)| *c == track.camera)
                .map_or(0, |(_, _, n)| n.dropped.load(Ordering::Relaxed) - track.ring_dropped_base);
            let picker = track.picker.as_mut();
            let (dup, dropped) = match picker {
                Some(p) => {
                    p.finish(len);
                    (p.dup_frames, p.dropped_frames)
                }
                None => (0, 0),
            };
            camera_stats.push(CameraEpisodeStats {
                camera: track.camera.as_str().into(),
                dup_frames: dup,
                dropped_frames: dropped,
                ring_dropped,
            });
            let Some(job) = track.encoder.take() else {
                return Err(format!("{}: the encoder is gone", track.camera));
            };
            let video = job.finish().map_err(|e| format!("{}: {e}", track.camera))?;
            if video.frames != len {
                return Err(format!(
                    "{}: {} video frames for {len} rows (an encoder fault)",
                    track.camera, video.frames
                ));
            }
            let key = format::video_key(track.camera);
            stats.insert(key.clone(), video.stats.clone());
            video_infos.push(format::VideoInfo {
                key,
                width_px: video.width_px,
                height_px: video.height_px,
                codec: self.encoder.codec.clone(),
                encoder: self.encoder.encoder.clone(),
            });
            videos.push((track.camera, video.path));
        }
        if !self.dataset.videos.is_empty()
            && self
                .dataset
                .videos
                .iter()
                .zip(&video_infos)
                .any(|(a, b)| (a.width_px, a.height_px) != (b.width_px, b.height_px))
        {
            return Err(
                "a camera's frame size differs from the dataset's earlier episodes: one dataset has one size per \
                        camera; record into another directory"
                    .into(),
            );
        }
        // Key-action labels on the recorded camera-frame states.
        let labels = hvla_policy::labels::label_episode(&a.table.cam_u()).map_err(|e| e.to_string())?;
        a.table.set_key_actions(&labels.labels);
        let task_index = self.dataset.task_index(&a.task);
        let from = self.dataset.total_frames();
        a.table.set_ids(a.episode_index, from, task_index);
        // The ids and labels changed after the first stats: recompute those columns' stats.
        for (k, v) in format::table_stats(&a.table) {
            stats.insert(k, v);
        }
        let state_ring_dropped = self.state_counters.dropped.load(Ordering::Relaxed) - a.state_dropped_base;
        let side = EpisodeSidecar {
            episode_index: a.episode_index,
            task: a.task.clone(),
            length: len,
            fps,
            t_start_ns: a.t_start_ns.unwrap_or(0),
            dataset_from_index: from,
            cameras: camera_stats.clone(),
            state_ring_dropped,
            rollout_ring_dropped: self.rollout_counters.dropped.load(Ordering::Relaxed) - a.rollout_dropped_base,
            metadata: a.metadata.clone(),
            rollout: std::mem::take(&mut a.rollout),
            videos: video_infos,
            stats,
        };
        self.dataset.commit_episode(side, &a.table, &videos)?;
        if state_ring_dropped > 0 || camera_stats.iter().any(|c| c.ring_dropped > 0) {
            tracing::warn!(
                episode = a.episode_index,
                "episode {} lost records to full rings (state {state_ring_dropped}); see its meta/hvla file",
                a.episode_index
            );
        }
        Ok(EpisodeSummary {
            episode_index: a.episode_index,
            task: a.task.clone(),
            frames: len,
            cameras: camera_stats,
            state_ring_dropped,
        })
    }

    /// Drops an episode: ends its encoders and deletes its temp videos.
    fn abandon(&mut self, mut a: Active, why: &str) {
        self.recording.store(false, Ordering::Release);
        for track in &mut a.cameras {
            drop(track.encoder.take());
            let _ = std::fs::remove_file(&track.partial);
        }
        tracing::info!(episode = a.episode_index, "episode {} {why}", a.episode_index);
        self.drain();
    }

    fn publish_progress(&self) {
        let Ok(mut p) = self.progress.lock() else { return };
        p.saved_episodes = self.dataset.next_episode_index();
        match &self.active {
            Some(a) => {
                let frames = a.grid.as_ref().map_or(0, StateGrid::len);
                p.recording = true;
                p.episode_index = a.episode_index;
                p.task = Some(a.task.clone());
                p.frames = frames;
                p.elapsed_s = frames as f64 / f64::from(self.fps);
                p.state_ring_dropped = self.state_counters.dropped.load(Ordering::Relaxed) - a.state_dropped_base;
                p.cameras = a
                    .cameras
                    .iter()
                    .map(|t| CameraProgress {
                        camera: t.camera.as_str().into(),
                        frames: t.frames,
                        dup_frames: t.picker.as_ref().map_or(0, |x| x.dup_frames),
                        dropped_frames: t.picker.as_ref().map_or(0, |x| x.dropped_frames),
                        ring_dropped: self
                            .camera_rx
                            .iter()
                            .find(|(c, _, _)| *c == t.camera)
                            .map_or(0, |(_, _, n)| n.dropped.load(Ordering::Relaxed) - t.ring_dropped_base),
                    })
                    .collect();
                let _ = a.started;
            }
            None => {
                *p = RecorderProgress {
                    episode_index: self.dataset.next_episode_index(),
                    saved_episodes: self.dataset.next_episode_index(),
                    ..RecorderProgress::default()
                };
            }
        }
    }
}

/// Emits a camera's decidable slots into its encoder and the capture-time column.
fn advance(track: &mut CameraTrack, table: &mut Table, until_k: u64, finishing: bool) -> bool {
    let Some(picker) = track.picker.as_mut() else {
        return !finishing || until_k == 0;
    };
    let camera = track.camera;
    let encoder = &track.encoder;
    let failed = &mut track.encoder_failed;
    let frames = &mut track.frames;
    let mut last_stamp: Option<u64> = None;
    let ok = picker.advance(until_k, finishing, |k, slot| {
        let msg = match slot {
            Slot::Frame(f) => {
                last_stamp = Some(f.stamp.as_nanos());
                table.set_capture_time(camera, k as usize, f.stamp.as_nanos());
                EncodeMsg::Frame(f)
            }
            Slot::Repeat => {
                // The duplicated frame's own capture time: the previous row's.
                let prev = match table.column(&format::capture_time_key(camera)) {
                    Some((_, format::Values::I64(v))) if k > 0 => v.get(k as usize - 1).copied(),
                    _ => None,
                };
                if let Some(p) = prev {
                    table.set_capture_time(camera, k as usize, u64::try_from(p).unwrap_or(0));
                }
                EncodeMsg::Repeat
            }
        };
        *frames += 1;
        if !*failed && !encoder.as_ref().is_some_and(|e| e.send(msg)) {
            *failed = true;
        }
    });
    let _ = last_stamp;
    ok
}
