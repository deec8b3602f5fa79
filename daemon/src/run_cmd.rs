//! `hvla run [CONFIG]`: deployment. With no CONFIG: in-process hil_mock arms and the demo policy — enable from the rest pose, run the demo script once, park, exit 0.
//!
//! Threads: the control thread (SCHED_FIFO unless `--no-rt`; [`crate::control`]), the policy runner and its
//! backend worker (`hvla_policy::runner`), the camera capture thread, the in-process world (when the buses are
//! `mem:`), and this thread, which prints the status line, keeps the flight recorder, and plays the run script
//! (start, start, park) and the signals into the control thread's inbox.

#![allow(non_snake_case)] // frame names: world_T_base, base_T_ee, cam_T_base

use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use clap::Args;
use hdrhistogram::Histogram;
use hvla_drivers::bus::{self, Bus, MemNetwork};
use hvla_drivers::camera::CameraName;
use hvla_drivers::protocol::FirmwareProfile;
use hvla_drivers::time::{Clock, MonotonicClock};
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::World;
use hvla_policy::backends::demo::{BusKind, DemoBackend, DemoPhase};
use hvla_policy::backends::remote::RemoteBackend;
use hvla_policy::backends::replay::ReplayBackend;
use hvla_policy::chunk::{BackendError, PolicyBackend, RawChunk};
use hvla_policy::frames::{FrameStore, ObservationBuilder, ObservationConfig, state_sample_channel};
use hvla_policy::observation::{CameraId, Observation};
use hvla_policy::runner::{MonoClock, RunnerConfig, spawn_runner};
use hvla_safety::kinematics::JointLimits;
use hvla_safety::supervisor::{OperatorCommand, State, Transition};

use crate::config::{BackendKind, Config};
use crate::control::arm_io::ArmIo;
use crate::control::driver::{LoopCommand, RunEnd, run_ticks};
use crate::control::pacer::WallPacer;
use crate::control::startup::{self, LoopConfig, LoopLinks};
use crate::control::teleop_io::TeleopCounters;
use crate::control::{LoopCounters, SharedFlags, TickRecord, rt};
use crate::operator::{
    ArmStatus, ArmsStatus, ExitStatus, LoopStatus, OperatorReply, OperatorRequest, OperatorServer, PendingRequest,
    ProtectiveStopStatus, StatusSnapshot, take_requests,
};
use crate::preparer::IkChunkPreparer;
use crate::telemetry::{MetricsServer, SharedSnapshot, Telemetry, TelemetrySettings, metrics_addr};

/// `hvla run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The config file (TOML, with its included calibration.toml). None: the built-in in-process hil_mock arms
    /// and the demo policy.
    pub config: Option<PathBuf>,
    /// Run without SCHED_FIFO, CPU affinity and mlockall (warns once; jitter is reported as non-RT). Required on
    /// real buses when the real-time set-up is not permitted.
    #[arg(long)]
    pub no_rt: bool,
    /// Shut down (park, disable) after this many seconds, as Ctrl-C does.
    #[arg(long, value_name = "SECONDS")]
    pub duration_s: Option<f64>,
    /// The speed override 0.1–1.0 (the chunk clock's rate) for first runs.
    #[arg(long, value_name = "SCALE")]
    pub speed_scale: Option<f64>,
    /// The operator socket (default `$XDG_RUNTIME_DIR/hvla.sock`); `hvla ctl` talks to it.
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
    /// Enable and hold without starting the policy (until --duration-s or Ctrl-C, then park): for checking an
    /// installation, and for measuring the loop's jitter.
    #[arg(long)]
    pub hold_only: bool,
    #[command(flatten)]
    pub recording: crate::recording::RecordArgs,
    /// Shadow mode: listen to the real arms (nothing is sent to them) and drive a simulated twin seeded with their
    /// measured pose instead, with the config's cameras; to watch a new policy or config before it moves anything.
    #[arg(long)]
    pub shadow: bool,
}

/// The daemon's clock for the policy runner (the same CLOCK_MONOTONIC as `MonoTime`).
#[derive(Debug, Clone, Copy)]
struct DaemonClock;

impl MonoClock for DaemonClock {
    fn now_ns(&self) -> u64 {
        MonotonicClock.now().as_nanos()
    }
}

/// The demo backend, telling this thread when its script is over.
struct DemoWatch {
    inner: DemoBackend,
    done: Arc<AtomicBool>,
    phases: Option<[DemoPhase; 2]>,
}

impl PolicyBackend for DemoWatch {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn infer(&mut self, observation: &Observation) -> Result<RawChunk, BackendError> {
        let out = self.inner.infer(observation);
        let phases = self.inner.phases();
        if phases != self.phases
            && let Some(p) = phases
        {
            // The backend worker thread, not the control thread: printing here is fine.
            tracing::info!(left = ?p[0], right = ?p[1], "demo: left {:?}, right {:?}", p[0], p[1]);
        }
        self.phases = phases;
        if phases.is_some_and(|p| p.iter().all(|&ph| ph == DemoPhase::Done)) {
            self.done.store(true, Ordering::Release);
        }
        out
    }
}

/// What moves the followers while the pair is Running.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Mode {
    /// The policy runner's chunks (`hvla run`).
    Policy,
    /// The leaders (`hvla teleop`). `demo_s`: the in-process demo's script aligns both followers to their leaders
    /// once Running and parks after this long.
    Teleop { demo_s: Option<f64> },
}

/// No inferences (teleop): the executor never runs, so nothing asks.
#[derive(Debug, Clone, Copy)]
struct NoInference;

impl crate::control::InferenceRequests for NoInference {
    fn request(&self, _t_trigger_ns: u64) {}
    fn busy(&self) -> bool {
        false
    }
    fn latency_p95_ns(&self) -> Option<u64> {
        None
    }
}

/// `hvla teleop` over an already loaded config (the teleop command's entry).
pub(crate) fn run_teleop(config: &Config, args: &RunArgs, demo_s: Option<f64>) -> ExitCode {
    match run_with(config, args, Mode::Teleop { demo_s }) {
        Ok(code) => code,
        Err(e) => fail(e),
    }
}

fn fail(message: impl std::fmt::Display) -> ExitCode {
    tracing::error!("{message}");
    ExitCode::from(1)
}

/// Runs `hvla run`.
pub fn run(args: &RunArgs) -> ExitCode {
    crate::logging::init("run");
    crate::panic_guard::install_hook();
    let config = match &args.config {
        Some(path) => match Config::load(path) {
            Ok(c) => c,
            Err(e) => return fail(e),
        },
        None => Config::default_in_process(),
    };
    if let Some(s) = args.speed_scale
        && !(0.1..=1.0).contains(&s)
    {
        return fail(format!("--speed-scale {s} is not allowed: expected 0.1 to 1.0"));
    }
    match run_with(&config, args, Mode::Policy) {
        Ok(code) => code,
        Err(e) => fail(e),
    }
}

/// The in-process world and the thread stepping it (1 kHz on CLOCK_MONOTONIC).
struct WorldThread {
    world: Arc<Mutex<World>>,
    network: Arc<MemNetwork>,
    stop: Arc<AtomicBool>,
    thread: Option<thread::JoinHandle<()>>,
}

impl WorldThread {
    fn start(config: &Config, clock: Arc<dyn Clock>) -> Result<WorldThread, String> {
        WorldThread::start_world(config.mock.world_config()?, clock)
    }

    fn start_world(
        world_config: hvla_hil_mock::world::WorldConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<WorldThread, String> {
        let world = World::new(world_config, clock, FaultSchedule::default());
        let network = world.network().clone();
        let world = Arc::new(Mutex::new(world));
        let stop = Arc::new(AtomicBool::new(false));
        let (w, s) = (world.clone(), stop.clone());
        let thread = thread::Builder::new()
            .name("hil-mock-world".into())
            .spawn(move || {
                while !s.load(Ordering::Acquire) {
                    match w.lock() {
                        Ok(mut world) => world.step(),
                        Err(_) => return,
                    }
                    thread::sleep(Duration::from_millis(1));
                }
            })
            .map_err(|e| format!("cannot start the simulated world's thread: {e}"))?;
        Ok(WorldThread { world, network, stop, thread: Some(thread) })
    }
}

impl Drop for WorldThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The policy side of `hvla run`: the observation builder, the IK preparer, the backend and its runner, the camera.
struct PolicySide {
    handle: hvla_policy::runner::RunnerHandle,
    preparer_handle: crate::preparer::PreparerHandle,
    demo_done: Arc<AtomicBool>,
}

type PolicyLinks = (
    PolicySide,
    hvla_policy::handoff::ChunkConsumer,
    hvla_policy::runner::InferenceTrigger,
    hvla_policy::frames::StateSampleSender,
);

fn start_policy(
    config: &Config,
    facts: &[startup::ArmFacts; 2],
    model: &hvla_safety::kinematics::ArmModel,
    world: Option<&WorldThread>,
    store: &Arc<FrameStore>,
) -> Result<PolicyLinks, String> {
    let in_process = world.is_some();
    // The policy: observation builder, preparer, backend, runner.
    let (state_tx, state_rx) = state_sample_channel(256);
    let cam_T_base = config.cam_T_bases();
    let observations = ObservationBuilder::new(store.clone(), Some(state_rx), cam_T_base, ObservationConfig::default());
    let limits: [JointLimits; 2] = std::array::from_fn(|i| {
        let mut l = *model.limits();
        for j in 0..6 {
            (l.lower_rad[j], l.upper_rad[j]) = facts[i].hard_limits[j];
        }
        l
    });
    let preparer =
        IkChunkPreparer::new(config.ik.clone(), [model.clone(), model.clone()], limits, config.policy.action_hz)
            .map_err(|e| e.to_string())?;
    let preparer_handle = preparer.handle();
    let demo_done = Arc::new(AtomicBool::new(false));
    let buses_kind = if in_process { BusKind::Simulated } else { BusKind::Real };
    let backend: Box<dyn PolicyBackend> = match config.policy.backend {
        BackendKind::Demo => {
            let demo = DemoBackend::new(
                config.policy.demo.demo_config(config.policy.action_hz),
                buses_kind,
                config.policy.allow_demo_on_hardware,
            )
            .map_err(|e| e.to_string())?;
            Box::new(DemoWatch { inner: demo, done: demo_done.clone(), phases: None })
        }
        BackendKind::Replay => {
            let path =
                config.policy.replay_path.as_deref().ok_or("policy.replay_path is not set (backend = replay)")?;
            Box::new(ReplayBackend::from_path(path, config.policy.replay_loop).map_err(|e| e.to_string())?)
        }
        BackendKind::Remote => {
            let mut remote = RemoteBackend::new(config.policy.remote.remote_config()).map_err(|e| e.to_string())?;
            // Connect before the arms move, so an absent server is a start-up error with its reason.
            remote.connect().map_err(|e| e.to_string())?;
            Box::new(remote)
        }
    };
    let mut runner_config = RunnerConfig::new(config.policy.validation_limits(config.gripper.threshold), cam_T_base);
    runner_config.backend_timeout = config.policy.backend_timeout();
    let parts = spawn_runner(runner_config, backend, Box::new(preparer), Box::new(observations), Arc::new(DaemonClock))
        .map_err(|e| format!("cannot start the policy runner: {e}"))?;

    Ok((PolicySide { handle: parts.handle, preparer_handle, demo_done }, parts.consumer, parts.trigger, state_tx))
}

/// Everything the status line and the summary need from the control thread's records.
struct Watch {
    ticks: u64,
    deadline_misses: u64,
    chunks_received: u64,
    chunks_rejected: u64,
    state: Option<State>,
    enable_refused: Option<Transition>,
    was_running: bool,
    /// Tick compute and wake-up lateness over the whole run, ns (fixed memory, 3 significant digits).
    compute_ns: Histogram<u64>,
    wake_late_ns: Histogram<u64>,
}

fn run_with(config: &Config, args: &RunArgs, mode: Mode) -> Result<ExitCode, String> {
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock);
    // Shadow mode: the real buses are only listened to; the loop drives a twin seeded with their measured pose.
    let shadow = if args.shadow {
        let s = crate::shadow::Shadow::start(config, clock.clone(), Duration::from_secs(2))?;
        let q = s.view().start_q_rad;
        tracing::warn!(
            "shadow mode: the real arms are listened to and sent nothing; the commands go to a simulated twin              seeded at left {:+.3?}, right {:+.3?}",
            q[0],
            q[1]
        );
        Some(s)
    } else {
        None
    };
    let in_process = config.in_process() || shadow.is_some();
    let world = match &shadow {
        Some(s) => Some(WorldThread::start_world(s.twin_world(config)?, clock.clone())?),
        None if in_process => Some(WorldThread::start(config, clock.clone())?),
        None => None,
    };
    let network = world.as_ref().map(|w| w.network.clone());
    let profile = config.buses.firmware.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version);
    let mut rx_threads = Vec::new();
    let mut open = |url| -> Result<Box<dyn Bus>, String> {
        let opened = bus::open_with_link(url, clock.clone(), network.as_deref()).map_err(|e| e.to_string())?;
        rx_threads.extend(opened.rx_thread);
        Ok(opened.bus)
    };
    let (left_url, right_url) = match &shadow {
        Some(_) => (bus::BusUrl::Mem { name: "left".into() }, bus::BusUrl::Mem { name: "right".into() }),
        None => (config.buses.left.clone(), config.buses.right.clone()),
    };
    let mut arms = [ArmIo::new(open(&left_url)?, profile), ArmIo::new(open(&right_url)?, profile)];
    let lc = LoopConfig::from_config(config);
    let operator = bind_operator(args, in_process)?;

    // Start-up (allocation allowed): queries, models, limits.
    let results = startup::query_arms(&mut arms, &mut WallPacer, &lc).map_err(|e| e.to_string())?;
    let (facts, model) =
        startup::arm_facts(&results, &lc, &|v| startup::load_model(config, v)).map_err(|e| e.to_string())?;
    for (i, f) in facts.iter().enumerate() {
        tracing::info!(
            arm = ["left", "right"][i],
            firmware = %f.results.firmware,
            gripper_max_stroke_m = f.results.gripper_max_stroke_m,
            "{} arm: firmware {}, gripper max stroke {:.3} m",
            ["left", "right"][i],
            f.results.firmware,
            f.results.gripper_max_stroke_m
        );
    }

    let flags = Arc::new(SharedFlags::default());
    let store = Arc::new(FrameStore::new());
    let teleop = matches!(mode, Mode::Teleop { .. });

    // Recording (`--record DIR`): the recorder thread first (it recovers what a crash left in DIR), then the
    // camera threads feed it and, for the policy, the frame store.
    let (mut recording, mut recorder_cameras) = match &args.recording.record {
        Some(dir) => {
            let plan = crate::recording::RecordingPlan {
                dir: dir.clone(),
                task: args.recording.task.clone(),
                auto_episodes: args.recording.episodes,
                auto_episode_s: args.recording.episode_s,
            };
            let metadata = crate::recorder::EpisodeMetadata {
                calibration_hash: Some(crate::calibrate_cmd::calibration_hash(config)),
                calibration_text: toml::to_string(&config.calibration).ok(),
                firmware_versions: [
                    Some(facts[0].results.firmware.to_string()),
                    Some(facts[1].results.firmware.to_string()),
                ],
                arm_serials: [None, None],
                model_contract_json: config
                    .policy
                    .model_contract
                    .as_ref()
                    .and_then(|p| std::fs::read_to_string(p).ok()),
                source: Some(if teleop { "teleop" } else { "policy_rollout" }.to_string()),
            };
            let open_m = [facts[0].results.gripper_max_stroke_m, facts[1].results.gripper_max_stroke_m];
            let (r, cams) = crate::recording::Recording::start(
                &plan,
                metadata,
                [model.clone(), model.clone()],
                config.cam_T_bases(),
                open_m,
            )?;
            let recovery = r.handle().recovery();
            tracing::info!("recording into {}: {recovery:?}", dir.display());
            (Some((r, plan)), cams)
        }
        None => (None, Vec::new()),
    };
    let camera_stop = Arc::new(AtomicBool::new(false));
    let mut camera_threads = Vec::new();
    {
        // The policy needs the third-person camera; a recording needs all three. 10 fps is enough for t_obs when
        // nothing records (the demo reads state, not pixels) and keeps the renderer's share of a small machine low.
        let wanted: Vec<CameraName> = if recording.is_some() {
            CameraName::ALL.to_vec()
        } else if teleop {
            Vec::new()
        } else {
            vec![CameraName::High]
        };
        let fps = if recording.is_some() { f64::from(config.cameras.fps) } else { 10.0 };
        for name in wanted {
            let camera =
                crate::cameras::open_camera(config, name, world.as_ref().map(|w| &w.world), clock.clone(), fps)?;
            let recorder =
                recorder_cameras.iter().position(|p| p.camera() == name).map(|i| recorder_cameras.swap_remove(i));
            let store_sink = (!teleop && name == CameraName::High).then(|| (store.clone(), CameraId::High));
            let sinks = crate::recording::FrameSinks { store: store_sink, recorder };
            camera_threads.push(crate::recording::start_camera_thread(
                camera,
                sinks,
                flags.clone(),
                camera_stop.clone(),
            )?);
        }
    }
    let (policy, links) = if teleop {
        // No runner: the leaders replace the executor; the hand-off and the trigger are inert.
        let (_publisher, consumer) = hvla_policy::handoff::chunk_handoff();
        (None, (consumer, Box::new(NoInference) as Box<dyn crate::control::InferenceRequests>, None))
    } else {
        let (side, consumer, trigger, state_tx) = start_policy(config, &facts, &model, world.as_ref(), &store)?;
        (Some(side), (consumer, Box::new(trigger) as Box<dyn crate::control::InferenceRequests>, Some(state_tx)))
    };

    // The loop.
    let gates = startup::gates(config, clock.clone()).map_err(|e| e.to_string())?;
    let (telemetry_tx, mut telemetry_rx) = rtrb::RingBuffer::<TickRecord>::new(2048);
    let (consumer, trigger, state_tx) = links;
    let links = LoopLinks { consumer, trigger, state_tx, telemetry: Some(telemetry_tx), flags: flags.clone() };
    let mut ctl = startup::build(&lc, arms, &facts, model, gates, links).map_err(|e| e.to_string())?;
    startup::seed_from_feedback(&mut ctl);
    if teleop {
        let urls = config.buses.leader_buses()?;
        let buses = [open(&urls[0])?, open(&urls[1])?];
        startup::attach_leaders(&mut ctl, &config.teleop, config.gripper.max_effort_n_m, buses, profile);
    }
    if teleop {
        // 100 ms of the leaders' frames, so the pre-flight list says whether they emit, and how fast.
        for _ in 0..20 {
            thread::sleep(Duration::from_millis(5));
            ctl.drain_leaders();
        }
    }
    for line in preflight(config, args, &ctl, &facts, policy.as_ref().map(|_| store.as_ref())) {
        crate::logging::report(&line);
    }
    if let Some(s) = args.speed_scale {
        ctl.set_speed_scale(s).map_err(|e| e.to_string())?;
    }
    let (mut inbox_tx, mut inbox_rx) = rtrb::RingBuffer::<LoopCommand>::new(64);
    let rt_request =
        rt::RtRequest { priority: i32::from(config.control.rt_priority), cpu: config.control.cpu, lock_memory: true };
    let want_rt = config.control.realtime && !args.no_rt;
    let real_buses = !in_process;
    if want_rt {
        // The buses' RX threads exist already (opened above): one below the control thread, so frames are stamped
        // on arrival ahead of everything but the tick. Refused like the control thread's own set-up.
        for &thread in &rx_threads {
            if let Err(e) = rt::raise_thread(thread, i32::from(config.control.rx_priority())) {
                return Err(e.to_string());
            }
        }
    }
    let control = thread::Builder::new()
        .name("hvla-control".into())
        .spawn(move || -> Result<(RunEnd, LoopCounters, Option<TeleopCounters>, bool), String> {
            let mut rt_ok = false;
            if want_rt {
                match rt::apply(&rt_request) {
                    Ok(()) => rt_ok = true,
                    Err(e) if real_buses => return Err(e.to_string()),
                    Err(e) => tracing::warn!("{e}; continuing without real-time (simulated arms)"),
                }
            } else {
                tracing::warn!("real-time set-up skipped (--no-rt); jitter is non-RT");
            }
            let end = run_ticks(&mut ctl, &mut WallPacer, &mut inbox_rx, None);
            Ok((end, *ctl.counters(), ctl.teleop_counters(), rt_ok))
        })
        .map_err(|e| format!("cannot start the control thread: {e}"))?;

    // This thread: signals, the run script, the status line, the flight recorder.
    let signals = Arc::new(AtomicU32::new(0));
    {
        let s = signals.clone();
        // A second handler (tests run several commands in one process) is refused; Ctrl-C then ends the process.
        let _ = ctrlc::set_handler(move || {
            s.fetch_add(1, Ordering::AcqRel);
        });
    }
    let started = Instant::now();
    let status_every = Duration::from_secs_f64(config.telemetry.status_interval_s.max(0.1));
    let mut next_status = started + status_every;
    // Telemetry runs on this (non-real-time) thread: it ingests every record, keeps the histograms and counters,
    // the flight recorder, and publishes a snapshot for the metrics endpoint.
    let mut telemetry = Telemetry::new(TelemetrySettings {
        raise_on_panic: Some(flags.clone()),
        ..TelemetrySettings::from_config(&config.telemetry, config.control.tick_hz)
    });
    let snapshots = SharedSnapshot::new();
    let metrics = match MetricsServer::bind(metrics_addr(config.telemetry.metrics_port), snapshots.clone()) {
        Ok((server, addr)) => {
            tracing::info!(%addr, "metrics on http://{addr}/metrics");
            Some(server)
        }
        Err(e) => {
            tracing::warn!("metrics endpoint off: {e}");
            None
        }
    };
    let mut next_publish = Instant::now();
    let mut telemetry_alive = true;
    let new_histogram = || Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds");
    let mut watch = Watch {
        ticks: 0,
        deadline_misses: 0,
        chunks_received: 0,
        chunks_rejected: 0,
        state: None,
        enable_refused: None,
        was_running: false,
        compute_ns: new_histogram(),
        wake_late_ns: new_histogram(),
    };
    let mut sent_enable = false;
    let mut sent_run = false;
    let mut sent_park = false;
    // The in-process teleop demo: align once Running, park after its time.
    let mut sent_align = false;
    let mut running_since: Option<Instant> = None;
    let mut teleop_in_flight: VecDeque<PendingRequest> = VecDeque::new();
    let mut teleop_states: Option<[crate::teleop::TeleopArmState; 2]> = None;
    // Episode control: the terminal (when stdin is one), the operator API, and the script's own episodes.
    let terminal = if recording.is_some() { crate::recording::terminal_commands() } else { None };
    if terminal.is_some() {
        tracing::info!("recording: type `start [TASK]`, `save`, `discard`, `rerecord` or `next TASK` and Enter");
    }
    let mut auto_saved = 0u32;
    let mut auto_started: Option<Instant> = None;
    let mut both_engaged = false;
    // Simulated runs with a script (the demo, or scripted episodes) align a waiting follower by themselves: after a
    // transient stop the leaders have moved on, and nobody is there to type `hvla ctl align`.
    let scripted_align =
        in_process && (matches!(mode, Mode::Teleop { demo_s: Some(_) }) || args.recording.episodes.is_some());
    let mut any_waiting = false;
    let mut last_align: Option<Instant> = None;
    let mut signals_seen = 0u32;
    let mut last: Option<TickRecord> = None;
    let mut reported = std::collections::BTreeSet::new();
    let mut in_flight: VecDeque<Option<PendingRequest>> = VecDeque::new();
    let mut operator_active = false;
    let mut speed_scale = args.speed_scale.unwrap_or(config.executor.speed_scale);
    let mut panic_watch = crate::panic_guard::PanicWatch::new();
    let main_loop_panic_after = main_loop_panic_hook();
    // The main loop runs under `catch_unwind`: a panic in it (status line, operator replies, the run script) must
    // not end the process while the arms hold. It raises thread_panicked (→ protective stop + flight recorder) and
    // the degraded loop below keeps what safety needs: telemetry and the flight recorder, transitions in the log,
    // signals → park. Operator requests then time out in their connections with "the daemon did not answer".
    let main_loop_ok = crate::panic_guard::guarded("the main loop", || {
        while !control.is_finished() {
            thread::sleep(Duration::from_millis(10));
            if panic_watch.new_panics() > 0 {
                // Some thread panicked (its own guard kept it alive, or it ended): the pair stops protectively.
                flags.thread_panicked.store(true, Ordering::Release);
            }
            if main_loop_panic_after.is_some_and(|after| started.elapsed() >= after) {
                panic!("test hook: {MAIN_LOOP_PANIC_VAR}");
            }
            while let Ok(rec) = telemetry_rx.pop() {
                ingest_telemetry(&mut telemetry, &mut telemetry_alive, &rec, &flags);
                watch.compute_ns.saturating_record(rec.compute_ns.max(1));
                watch.wake_late_ns.saturating_record(rec.wake_late_ns.max(1));
                if let Some(t) = rec.transition {
                    log_transition(&t, started);
                    if t.from == State::Enabling && t.to == State::Disabled {
                        watch.enable_refused = Some(t);
                    }
                }
                if rec.state == State::Running {
                    watch.was_running = true;
                    running_since.get_or_insert_with(Instant::now);
                } else if rec.state != State::Running && sent_align {
                    // A transient stop lets go of the followers: the demo aligns them again once Running.
                    sent_align = false;
                }
                if let Some((r, _)) = recording.as_mut() {
                    r.on_tick(&rec);
                }
                if let Some(t) = &rec.teleop {
                    both_engaged = t.arms.iter().all(|a| *a == crate::teleop::TeleopArmState::Engaged);
                    any_waiting = t.arms.contains(&crate::teleop::TeleopArmState::Waiting);
                    log_teleop(t, &mut teleop_states, started);
                    if let Some((cmd, arm)) = t.command
                        && let Some(pending) = teleop_in_flight.pop_front()
                    {
                        let which = arm.map_or("both arms", |i| ["the left arm", "the right arm"][i.min(1)]);
                        pending.answer(match t.command_refused {
                            Some(reason) => OperatorReply::Refused { reason: format!("{}: {reason}", cmd.as_str()) },
                            None => OperatorReply::Accepted {
                                detail: format!(
                                    "{} for {which}; teleop is left {}, right {}",
                                    cmd.as_str(),
                                    t.arms[0].as_str(),
                                    t.arms[1].as_str()
                                ),
                            },
                        });
                    }
                }
                watch.ticks += 1;
                watch.deadline_misses += u64::from(rec.deadline_missed);
                watch.chunks_received += u64::from(rec.flags.chunk_accepted || rec.flags.chunk_rejected);
                watch.chunks_rejected += u64::from(rec.flags.chunk_rejected);
                if let Some(cmd) = rec.operator
                    && let Some(Some(pending)) = in_flight.pop_front()
                {
                    let reply = match rec.command_refused {
                        Some(refusal) => OperatorReply::Refused { reason: refusal.to_string() },
                        None => OperatorReply::Accepted {
                            detail: format!("{} accepted; the pair is {}", operator_command_name(cmd), rec.state),
                        },
                    };
                    pending.answer(reply);
                }
                watch.state = Some(rec.state);
                last = Some(rec);
            }
            let push = |tx: &mut rtrb::Producer<LoopCommand>, flight: &mut VecDeque<Option<PendingRequest>>, cmd| {
                if tx.push(LoopCommand::Operator(cmd)).is_ok() {
                    flight.push_back(None);
                }
            };
            // The operator API: status from the last record; commands into the inbox, answered once the tick that
            // carried them says whether the supervisor took them.
            if let Some((_, requests)) = &operator {
                for pending in take_requests(requests) {
                    match pending.request.clone() {
                        OperatorRequest::Status => {
                            let snapshot = status_snapshot(last.as_ref(), &watch, started, speed_scale);
                            pending.answer(OperatorReply::Status(snapshot));
                        }
                        OperatorRequest::Speed(s) => match inbox_tx.push(LoopCommand::Speed(s)) {
                            Ok(()) => {
                                speed_scale = s;
                                pending.answer(OperatorReply::Accepted { detail: format!("speed scale {s}") });
                            }
                            Err(_) => pending.answer(OperatorReply::Refused { reason: INBOX_FULL.into() }),
                        },
                        OperatorRequest::Record(cmd) => match recording.as_mut() {
                            Some((r, _)) => {
                                operator_active = true;
                                r.command(
                                    cmd,
                                    Some(Box::new(move |outcome: Result<String, String>| {
                                        pending.answer(match outcome {
                                            Ok(detail) => OperatorReply::Accepted { detail },
                                            Err(reason) => OperatorReply::Refused { reason },
                                        })
                                    })),
                                );
                            }
                            None => pending.answer(OperatorReply::Refused {
                                reason: "not recording: start the daemon with --record DIR".into(),
                            }),
                        },
                        OperatorRequest::Teleop(..) | OperatorRequest::HomeLeaders if !teleop => {
                            pending.answer(OperatorReply::Refused {
                                reason: "hvla run drives the arms with the policy; align, engage, disengage and \
                                         home_leaders are for hvla teleop"
                                    .into(),
                            })
                        }
                        OperatorRequest::Teleop(cmd, arm) => match inbox_tx.push(LoopCommand::Teleop(cmd, arm)) {
                            Ok(()) => {
                                operator_active = true;
                                teleop_in_flight.push_back(pending);
                            }
                            Err(_) => pending.answer(OperatorReply::Refused { reason: INBOX_FULL.into() }),
                        },
                        OperatorRequest::HomeLeaders => match inbox_tx.push(LoopCommand::HomeLeaders) {
                            Ok(()) => pending.answer(OperatorReply::Accepted {
                                detail: "home_leaders: 0x191 sent to both leaders; they return to drag once home".into(),
                            }),
                            Err(_) => pending.answer(OperatorReply::Refused { reason: INBOX_FULL.into() }),
                        },
                        OperatorRequest::Command(cmd) => match inbox_tx.push(LoopCommand::Operator(cmd)) {
                            Ok(()) => {
                                operator_active = true;
                                in_flight.push_back(Some(pending));
                            }
                            Err(_) => pending.answer(OperatorReply::Refused { reason: INBOX_FULL.into() }),
                        },
                    }
                }
            }
            let n = signals.load(Ordering::Acquire);
            if n > signals_seen {
                signals_seen = n;
                tracing::info!(signals = n, "signal: shutting down (park, disable); again to stop where the arms are");
                push(&mut inbox_tx, &mut in_flight, OperatorCommand::Signal);
                sent_park = true;
            }
            if let Some((r, plan)) = recording.as_mut() {
                if let Some(rx) = &terminal {
                    while let Ok(line) = rx.try_recv() {
                        match line {
                            Ok(cmd) => r.command(cmd, None),
                            Err(e) => tracing::warn!("recording: {e}"),
                        }
                    }
                }
                for (cmd, outcome) in r.finished() {
                    match outcome {
                        Ok(detail) => tracing::info!(target: "hvla::recording", command = cmd.name(), "recording: {detail}"),
                        Err(e) => tracing::warn!(target: "hvla::recording", command = cmd.name(), "recording: {} refused: {e}", cmd.name()),
                    }
                    if plan.auto_episodes.is_some() && cmd == crate::recording::EpisodeCommand::Save {
                        auto_saved += 1;
                    }
                }
                // The script's own episodes: each starts once the arms follow (Running; in teleop both engaged).
                if let Some(n) = plan.auto_episodes
                    && !operator_active
                    && !sent_park
                    && !r.busy()
                {
                    let follows = watch.state == Some(State::Running) && (!teleop || both_engaged);
                    match auto_started {
                        None if auto_saved < n && follows => {
                            r.command(crate::recording::EpisodeCommand::Start(None), None);
                            auto_started = Some(Instant::now());
                        }
                        Some(t0) if t0.elapsed().as_secs_f64() >= plan.auto_episode_s => {
                            r.command(crate::recording::EpisodeCommand::Save, None);
                            auto_started = None;
                        }
                        _ => {}
                    }
                }
            }
            if teleop
                && scripted_align
                && any_waiting
                && !sent_park
                && watch.state == Some(State::Running)
                && last_align.is_none_or(|t| t.elapsed() >= Duration::from_millis(500))
                && inbox_tx.push(LoopCommand::Teleop(crate::teleop::TeleopCommand::Align, None)).is_ok()
            {
                tracing::info!("script: aligning the waiting followers to their leaders");
                last_align = Some(Instant::now());
            }
            // With scripted episodes the run parks once they are saved, not before.
            let episodes_pending = recording
                .as_ref()
                .and_then(|(r, p)| p.auto_episodes.map(|n| auto_saved < n || r.busy()))
                .unwrap_or(false);
            let episodes_done = recording
                .as_ref()
                .and_then(|(r, p)| p.auto_episodes.map(|n| auto_saved >= n && !r.busy()))
                .unwrap_or(false);
            match watch.state {
                _ if episodes_done && !sent_park && !operator_active => {
                    tracing::info!("the scripted episodes are recorded; parking");
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Park);
                    sent_park = true;
                }
                // Once an operator has sent a command, the run script stands down: the operator drives.
                _ if operator_active => {}
                Some(State::Disabled) if !sent_enable && !sent_park => {
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Start);
                    sent_enable = true;
                }
                Some(State::Disabled) if watch.enable_refused.is_some() && !sent_park => {
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Signal);
                    sent_park = true;
                }
                Some(State::Holding) if !sent_run && !sent_park && !args.hold_only => {
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Start);
                    sent_run = true;
                }
                Some(State::Holding) if sent_run && watch.was_running && !sent_park => {
                    // The policy stopped (starvation, a latched stop): the demo cannot go on; park.
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Park);
                    sent_park = true;
                }
                Some(State::Faulted | State::EmergencyStopped) if !sent_park => {
                    // The supervisor keeps the arms holding (or sends nothing after an e-stop); this run ends with
                    // exit 3 and the flight recorder. An operator resets with `hvla ctl` (the operator API's issue).
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Signal);
                    sent_park = true;
                }
                Some(State::Running)
                    if !sent_park
                        && !episodes_pending
                        && policy.as_ref().is_some_and(|p| p.demo_done.load(Ordering::Acquire)) =>
                {
                    tracing::info!("the demo script is done; parking");
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Park);
                    sent_park = true;
                }
                Some(State::Running) if !sent_park && !sent_align && matches!(mode, Mode::Teleop { demo_s: Some(_) }) => {
                    tracing::info!("teleop demo: aligning both followers to their leaders (≤ {} rad/s)", config.teleop.align_speed_rad_s);
                    if inbox_tx.push(LoopCommand::Teleop(crate::teleop::TeleopCommand::Align, None)).is_ok() {
                        sent_align = true;
                    }
                }
                Some(State::Running)
                    if !sent_park
                        && !episodes_pending
                        && matches!(mode, Mode::Teleop { demo_s: Some(d) } if running_since.is_some_and(|t| t.elapsed().as_secs_f64() >= d)) =>
                {
                    tracing::info!("the teleop demo is done; parking");
                    push(&mut inbox_tx, &mut in_flight, OperatorCommand::Park);
                    sent_park = true;
                }
                _ => {}
            }
            if !sent_park && args.duration_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d) {
                tracing::info!("--duration-s reached; parking");
                push(&mut inbox_tx, &mut in_flight, OperatorCommand::Park);
                sent_park = true;
            }
            if telemetry_alive && Instant::now() >= next_publish {
                next_publish += Duration::from_millis(100);
                snapshots.publish(telemetry.snapshot());
            }
            // The runner's failures, each reason once with its message (the summary counts them all); latencies to
            // telemetry.
            while let Some(Ok(event)) = policy.as_ref().map(|p| p.handle.events().try_recv()) {
                if let Ok(handoff) = &event.outcome {
                    telemetry.observe_policy_latency_ns(handoff.latency_ns);
                }
                if let Err(e) = &event.outcome
                    && reported.insert(e.reason())
                {
                    tracing::warn!(reason = e.reason(), "policy: {e}");
                }
            }
            if Instant::now() >= next_status {
                next_status += status_every;
                if let Some(rec) = &last {
                    let stats = policy.as_ref().map(|p| p.handle.stats()).unwrap_or_default();
                    let track = |i: usize| {
                        (0..6).map(|j| (rec.q_cmd_rad[6 * i + j] - rec.q_meas_rad[6 * i + j]).abs()).fold(0.0, f64::max)
                    };
                    let chunk_age = rec
                        .chunk_t_obs_ns
                        .map_or("-".to_string(), |t| format!("{:.0} ms", rec.t_ns.saturating_sub(t) as f64 * 1e-6));
                    // The key: why the arms are stopping, when they are.
                    let stop = rec.protective_stop.map_or(String::new(), |s| {
                        format!("  STOP {} {}{}", s.arm, s.reason, if s.latched { " (latched)" } else { "" })
                    });
                    let t_s = started.elapsed().as_secs_f64();
                    let tick_p99 = recent_p99_us(&watch.compute_ns);
                    tracing::info!(
                        target: "hvla::status",
                        t_s,
                        state = %rec.state,
                        track_left_rad = track(0),
                        track_right_rad = track(1),
                        tick_p99_us = tick_p99,
                        chunk_age_ms = rec.chunk_t_obs_ns.map(|t| rec.t_ns.saturating_sub(t) as f64 * 1e-6),
                        chunks = stats.chunks_handed_off,
                        sigma = rec.sigma,
                        "{t_s:8.3} s  {:<16} track L {:.4} R {:.4} rad  tick p99 {}  chunk age {}  chunks {}  latency p95 {}  σ {:.2}{}",
                        rec.state.to_string(),
                        track(0),
                        track(1),
                        tick_p99.map_or("-".to_string(), |us| format!("{us:.0} µs")),
                        chunk_age,
                        stats.chunks_handed_off,
                        stats.latency_p95_ns.map_or("-".to_string(), |ns| format!("{:.1} ms", ns as f64 * 1e-6)),
                        rec.sigma,
                        stop,
                    );
                    if let Some(s) = &shadow {
                        let v = s.view();
                        tracing::info!(
                            target: "hvla::status",
                            real_motion_left_rad = v.max_motion_rad[0],
                            real_motion_right_rad = v.max_motion_rad[1],
                            "{t_s:8.3} s  shadow: real arms moved L {:.4} R {:.4} rad, hvla sent them {} frames",
                            v.max_motion_rad[0],
                            v.max_motion_rad[1],
                            v.tx_frames[0] + v.tx_frames[1]
                        );
                    }
                    if let Some((r, _)) = &recording {
                        let line = r.progress_line();
                        tracing::info!(target: "hvla::status", recording = %line, "{t_s:8.3} s  {line}");
                    }
                    if let Some(t) = &rec.teleop {
                        let arm = |i: usize| {
                            let age = t.leader_age_ns[i].map_or("-".to_string(), |ns| format!("{:.0} ms", ns as f64 * 1e-6));
                            format!("{} (leader age {age})", t.arms[i].as_str())
                        };
                        tracing::info!(
                            target: "hvla::status",
                            teleop_left = t.arms[0].as_str(),
                            teleop_right = t.arms[1].as_str(),
                            "{t_s:8.3} s  teleop L {}  R {}{}",
                            arm(0),
                            arm(1),
                            if t.homing { "  leaders homing" } else { "" }
                        );
                    }
                }
            }
        }
    })
    .is_some();
    if !main_loop_ok {
        flags.thread_panicked.store(true, Ordering::Release);
        while !control.is_finished() {
            thread::sleep(Duration::from_millis(10));
            while let Ok(rec) = telemetry_rx.pop() {
                ingest_telemetry(&mut telemetry, &mut telemetry_alive, &rec, &flags);
                if let Some(t) = rec.transition {
                    log_transition(&t, started);
                }
            }
            let n = signals.load(Ordering::Acquire);
            if n > signals_seen {
                signals_seen = n;
                tracing::info!(signals = n, "signal: shutting down (park, disable); again to stop where the arms are");
                let _ = inbox_tx.push(LoopCommand::Operator(OperatorCommand::Signal));
            }
            if telemetry_alive && Instant::now() >= next_publish {
                next_publish += Duration::from_millis(100);
                snapshots.publish(telemetry.snapshot());
            }
        }
    }
    let outcome = control.join().map_err(|_| "the control thread panicked; the arms hold their last target")?;
    drop(in_flight);
    drop(operator);
    let flight_files = if telemetry_alive {
        telemetry.flush();
        let final_snapshot = telemetry.snapshot();
        let files = final_snapshot.flight_recordings.clone();
        snapshots.publish(final_snapshot);
        files
    } else {
        Vec::new()
    };
    drop(metrics);
    camera_stop.store(true, Ordering::Release);
    for t in camera_threads {
        let _ = t.join();
    }
    let recorded = recording.take().map(|(r, _)| {
        let dropped = r.dropped_records;
        (r.finish(), dropped)
    });
    let (runner_stats, preparer_handle) = match policy {
        Some(p) => (Some(p.handle.shutdown()), Some(p.preparer_handle)),
        None => (None, None),
    };
    drop(world);
    let (end, counters, teleop_counters, rt_ok) = outcome?;
    let _ = std::io::stdout().flush();

    // The closing summary.
    let pct_of =
        |h: &Histogram<u64>, p: f64| -> f64 { if h.is_empty() { 0.0 } else { h.value_at_quantile(p) as f64 * 1e-3 } };
    let pct = |p: f64| pct_of(&watch.compute_ns, p);
    let late = |p: f64| pct_of(&watch.wake_late_ns, p);
    crate::logging::report(if teleop { "hvla teleop: summary" } else { "hvla run: summary" });
    crate::logging::report(&format!(
        "  ticks {} ({:.1} s), deadline misses {}, real-time {}",
        end.ticks,
        end.ticks as f64 / f64::from(config.control.tick_hz),
        counters.deadline_misses,
        if rt_ok { "yes" } else { "no (non-RT jitter)" }
    ));
    crate::logging::report(&format!(
        "  tick compute p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        pct(0.5),
        pct(0.99),
        pct(1.0)
    ));
    crate::logging::report(&format!(
        "  wake-up after the deadline (period jitter) p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs; kernel {}",
        late(0.5),
        late(0.99),
        late(0.999),
        late(1.0),
        kernel_release()
    ));
    if !teleop {
        crate::logging::report(&format!(
            "  chunks received {}, rejected {}, inference requests {}, starved ticks {}",
            counters.chunks_received, counters.chunks_rejected, counters.inference_requests, counters.starved_ticks
        ));
    }
    if let Some(t) = teleop_counters {
        crate::logging::report(&format!(
            "  teleop: engaged {}, disengaged (leader stale {}, leader jump {}, operator {}), leader-home requests {}",
            t.engaged, t.disengaged_stale, t.disengaged_jump, t.disengaged_operator, t.home_requests
        ));
    }
    crate::logging::report(&format!(
        "  projected ticks {}, accel-relaxed {}, jerk-relaxed {}, projection failures {}, sanity rejects {}",
        counters.projected_ticks,
        counters.accel_relaxed_ticks,
        counters.jerk_relaxed_ticks,
        counters.projection_failures,
        counters.sanity_rejects
    ));
    if let (Some(runner_stats), Some(preparer_handle)) = (runner_stats, preparer_handle) {
        crate::logging::report(&format!(
            "  policy latency p50 {}, p95 {}; runner errors {:?}",
            runner_stats.latency_p50_ns.map_or("-".into(), |ns| format!("{:.1} ms", ns as f64 * 1e-6)),
            runner_stats.latency_p95_ns.map_or("-".into(), |ns| format!("{:.1} ms", ns as f64 * 1e-6)),
            runner_stats.errors
        ));
        let prep = preparer_handle.counters();
        crate::logging::report(&format!(
            "  IK: chunks {}, prepared {}, near-singular chunks {}",
            prep.ik.chunks,
            prep.ik.prepared,
            prep.near_singular_chunks()
        ));
    }
    if let Some(s) = shadow {
        let v = s.finish();
        crate::logging::report(&format!(
            "  shadow: the real arms got {} frames from hvla (rx {} / {}), moved at most L {:.4} R {:.4} rad",
            v.tx_frames[0] + v.tx_frames[1],
            v.rx_frames[0],
            v.rx_frames[1],
            v.max_motion_rad[0],
            v.max_motion_rad[1]
        ));
    }
    if let Some((progress, dropped)) = &recorded {
        crate::logging::report(&format!(
            "  recording: {} episodes saved in the dataset; state records dropped (recorder ring full) {dropped}",
            progress.saved_episodes
        ));
    }
    for path in &flight_files {
        crate::logging::report(&format!("  flight recorder written: {}", path.display()));
    }
    if let Some(t) = watch.enable_refused {
        tracing::error!(reason = %t.reason, "the arms were not enabled: {t}");
        return Ok(ExitCode::from(1));
    }
    match end.exit {
        Some(exit) => {
            if exit.arms_still_powered() {
                tracing::error!(code = exit.code, "{exit}");
                tracing::error!("arms are still powered");
            } else {
                tracing::info!(code = exit.code, "{exit}");
            }
            Ok(ExitCode::from(exit.code))
        }
        None => Ok(ExitCode::from(3)),
    }
}

/// Test hook: `HVLA_TEST_PANIC_MAIN_LOOP_S=1.5` makes the main loop panic once, 1.5 s into the run (the run_cli test
/// of the degraded loop). Unset in the product; a value that is not a number is ignored.
pub const MAIN_LOOP_PANIC_VAR: &str = "HVLA_TEST_PANIC_MAIN_LOOP_S";

fn main_loop_panic_hook() -> Option<Duration> {
    let s: f64 = std::env::var(MAIN_LOOP_PANIC_VAR).ok()?.parse().ok()?;
    Duration::try_from_secs_f64(s).ok()
}

/// One record into telemetry. Telemetry is non-real-time code on the main thread: a panic in it must not take the
/// process (and the stream of hold targets) down. It raises thread_panicked (→ protective stop + flight recorder)
/// and telemetry stops; the run goes on.
fn ingest_telemetry(telemetry: &mut Telemetry, alive: &mut bool, rec: &TickRecord, flags: &SharedFlags) {
    if !*alive {
        return;
    }
    let ingested = crate::panic_guard::guarded("telemetry", || {
        telemetry.ingest(rec);
        telemetry.set_records_dropped(rec.telemetry_dropped);
        if rec.ruckig_ns > 0 {
            telemetry.observe_ruckig_ns(rec.ruckig_ns);
        }
        if let Some(ns) = rec.qp_ns {
            telemetry.observe_qp_solve_ns(ns);
        }
    });
    if ingested.is_none() {
        *alive = false;
        flags.thread_panicked.store(true, Ordering::Release);
        tracing::error!("telemetry is off for the rest of the run");
    }
}

/// A state transition as a log event: the sentence for the terminal, the facts as fields.
fn log_transition(t: &Transition, started: Instant) {
    let t_s = started.elapsed().as_secs_f64();
    tracing::info!(
        t_s,
        from = %t.from,
        to = %t.to,
        arm = %t.arm,
        reason = %t.reason,
        action = t.action.map(|a| a.to_string()),
        "{t_s:8.3} s  {t}"
    );
}

/// Logs each arm's teleop state change once (engaged, waiting, aligning, disengaged and why).
fn log_teleop(
    t: &crate::control::teleop_io::TeleopTick,
    last: &mut Option<[crate::teleop::TeleopArmState; 2]>,
    started: Instant,
) {
    use crate::teleop::TeleopArmState;
    for i in 0..2 {
        if last.is_some_and(|l| l[i] == t.arms[i]) {
            continue;
        }
        let arm = ["left", "right"][i];
        let t_s = started.elapsed().as_secs_f64();
        match t.arms[i] {
            TeleopArmState::Disengaged(reason) => tracing::warn!(
                target: "hvla::teleop",
                arm,
                state = "disengaged",
                reason = reason.as_str(),
                t_s,
                "teleop {arm}: disengaged ({}); the follower stopped and holds — `hvla ctl engage {arm}` or `align {arm}` to arm it again",
                reason.as_str()
            ),
            state => {
                tracing::info!(target: "hvla::teleop", arm, state = state.as_str(), t_s, "teleop {arm}: {}", state.as_str())
            }
        }
    }
    *last = Some(t.arms);
}

const INBOX_FULL: &str = "the control loop's command inbox is full; retry in a moment";

fn operator_command_name(cmd: OperatorCommand) -> &'static str {
    crate::operator::command_name(cmd)
}

/// Binds the operator socket. Without it `hvla ctl` cannot reach the daemon: for simulated arms that is a
/// warning, on real arms a reason not to start (no way to stop or reset but signals).
fn bind_operator(
    args: &RunArgs,
    in_process: bool,
) -> Result<Option<(OperatorServer, std::sync::mpsc::Receiver<PendingRequest>)>, String> {
    let path = match &args.socket {
        Some(p) => Ok(p.clone()),
        None => crate::operator::default_socket_path(),
    };
    let bound = path.and_then(|p| OperatorServer::bind(&p));
    match bound {
        Ok((server, requests)) => {
            tracing::info!(socket = %server.path().display(), "operator API on {} (`hvla ctl status`)", server.path().display());
            Ok(Some((server, requests)))
        }
        Err(e) if in_process => {
            tracing::warn!("operator API off: {e}");
            Ok(None)
        }
        Err(e) => Err(format!("the operator API could not start: {e}")),
    }
}

/// `hvla ctl status`'s answer from the last tick the main thread has seen.
fn status_snapshot(last: Option<&TickRecord>, watch: &Watch, started: Instant, speed_scale: f64) -> StatusSnapshot {
    let mut s = StatusSnapshot {
        t_s: started.elapsed().as_secs_f64(),
        speed_scale,
        control_loop: LoopStatus {
            ticks: watch.ticks,
            deadline_misses: watch.deadline_misses,
            tick_p99_us: recent_p99_us(&watch.compute_ns),
        },
        ..StatusSnapshot::default()
    };
    s.chunk.received = watch.chunks_received;
    s.chunk.rejected = watch.chunks_rejected;
    let Some(r) = last else {
        s.state = "starting".into();
        return s;
    };
    s.state = r.state.to_string();
    let half = |q: &[f64; 12], i: usize| -> [f64; 6] { std::array::from_fn(|j| q[6 * i + j]) };
    let age_ms = |i: usize| r.feedback_age_ns[i].map(|ns| ns as f64 * 1e-6);
    s.arms = ArmsStatus {
        left: ArmStatus::from_joints(&half(&r.q_cmd_rad, 0), &half(&r.q_meas_rad, 0), age_ms(0)),
        right: ArmStatus::from_joints(&half(&r.q_cmd_rad, 1), &half(&r.q_meas_rad, 1), age_ms(1)),
    };
    s.chunk.age_ms = r.chunk_t_obs_ns.map(|t| r.t_ns.saturating_sub(t) as f64 * 1e-6);
    s.protective_stop = r.protective_stop.as_ref().map(ProtectiveStopStatus::from);
    s.awaiting_reset_confirmation = r.awaiting_reset_confirmation;
    s.exit = r.exit.map(ExitStatus::from);
    s.teleop = r.teleop.map(|t| {
        let arm = |i: usize| crate::operator::TeleopArmStatus {
            state: t.arms[i].as_str().to_string(),
            reason: match t.arms[i] {
                crate::teleop::TeleopArmState::Disengaged(reason) => Some(reason.as_str().to_string()),
                _ => None,
            },
            leader_age_ms: t.leader_age_ns[i].map(|ns| ns as f64 * 1e-6),
            offset_rad: t.leader_age_ns[i].map(|_| {
                (0..6).map(|j| (t.leader_q_rad[6 * i + j] - r.q_cmd_rad[6 * i + j]).abs()).fold(0.0, f64::max)
            }),
        };
        crate::operator::TeleopStatus { left: arm(0), right: arm(1), leaders_homing: t.homing }
    });
    s
}

/// p99 of the tick compute times so far, µs (`None` before the first tick).
fn recent_p99_us(compute_ns: &Histogram<u64>) -> Option<f64> {
    (!compute_ns.is_empty()).then(|| compute_ns.value_at_quantile(0.99) as f64 * 1e-3)
}

/// The pre-flight list printed before enabling (SPEC §6 / issue 12): firmware, limits, calibration, cameras, buses,
/// the commissioning profile, real time.
fn preflight(
    config: &Config,
    args: &RunArgs,
    ctl: &crate::control::ControlLoop,
    facts: &[startup::ArmFacts; 2],
    store: Option<&FrameStore>,
) -> Vec<String> {
    let mut out = vec![if store.is_some() { "hvla run: pre-flight" } else { "hvla teleop: pre-flight" }.to_string()];
    let names = ["left", "right"];
    out.push(format!(
        "  firmware: left {}, right {} (zero variant {:?})",
        facts[0].results.firmware, facts[1].results.firmware, facts[0].zero_variant
    ));
    for (i, f) in facts.iter().enumerate() {
        let limits: Vec<String> =
            f.hard_limits.iter().enumerate().map(|(j, (lo, hi))| format!("J{} [{lo:+.3}, {hi:+.3}]", j + 1)).collect();
        out.push(format!("  limits {} (asset ∩ firmware, rad): {}", names[i], limits.join(" ")));
    }
    let calibration = match &args.config {
        None => "the compiled-in simulated workcell (hil_mock's)".to_string(),
        Some(path) => {
            let file = path.parent().unwrap_or(std::path::Path::new(".")).join("calibration.toml");
            match std::fs::metadata(&file).and_then(|m| m.modified()) {
                Ok(t) => {
                    let days = t.elapsed().map_or(0.0, |d| d.as_secs_f64() / 86_400.0);
                    format!("{} written {days:.1} days ago", file.display())
                }
                Err(_) => "inline in the config (no calibration.toml beside it)".to_string(),
            }
        }
    };
    out.push(format!("  calibration: {calibration}"));
    if let Some(store) = store {
        // The camera thread started before this: wait briefly for its first frame.
        let waited = Instant::now();
        while store.latest(CameraId::High).is_none() && waited.elapsed() < Duration::from_secs(2) {
            thread::sleep(Duration::from_millis(10));
        }
        out.push(match store.latest(CameraId::High) {
            Some(f) => format!(
                "  cameras: cam_high {}×{} delivering (first frame after {} ms); wrist cameras not connected (masked)",
                f.width_px(),
                f.height_px(),
                waited.elapsed().as_millis()
            ),
            None => {
                "  cameras: cam_high has delivered no frame in 2 s (the policy will report camera_lost)".to_string()
            }
        });
    }
    if let Some(link) = ctl.teleop_link() {
        for (i, l) in link.leaders.iter().enumerate() {
            let c = l.bus.counters();
            let rate = l.reader.emission_rate_hz().map_or("no state yet".to_string(), |hz| format!("{hz:.0} Hz"));
            out.push(format!(
                "  leader {}: {} {}, rx {} frames, emitting {rate}",
                names[i],
                l.bus.name(),
                l.bus.state().name(),
                c.rx_frames
            ));
        }
        let t = &link.config;
        out.push(format!(
            "  teleop: engage within {} rad, align ≤ {} rad/s, leader stale after {} s, jump > {} rad per frame",
            t.engage_tol_rad, t.align_speed_rad_s, t.leader_stale_s, t.leader_jump_rad
        ));
    }
    for i in 0..2 {
        let io = ctl.arm_io(i);
        let c = io.bus.counters();
        out.push(format!(
            "  bus {}: {} {}, rx {} frames, {} malformed, tx dropped {}",
            names[i],
            io.bus.name(),
            io.bus.state().name(),
            c.rx_frames,
            c.rx_malformed,
            c.tx_dropped
        ));
    }
    let notes = ctl.supervisor_preflight_notes();
    if notes.is_empty() {
        out.push("  commissioning profile: present".to_string());
    }
    for n in notes {
        out.push(format!("  note: {n}"));
    }
    out.push(format!(
        "  real time: {}",
        if config.control.realtime && !args.no_rt {
            format!("SCHED_FIFO priority {}, mlockall", config.control.rt_priority)
        } else {
            "off (--no-rt or control.realtime = false): jitter is non-RT".to_string()
        }
    ));
    out
}

/// `uname -r` and whether the kernel is PREEMPT_RT, for the jitter line.
fn kernel_release() -> String {
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let rt = std::fs::read_to_string("/sys/kernel/realtime").is_ok_and(|s| s.trim() == "1");
    format!("{}{}", release.trim(), if rt { " (PREEMPT_RT)" } else { " (not PREEMPT_RT)" })
}
