//! `hvla teleop [CONFIG]`: the leaders drive the followers through hvla's safety layer at 200 Hz on four buses; or, on two shared buses (the firmware-teleop wiring), passive listening that says plainly that hvla's safety does not apply.
//!
//! Through the safety layer (`teleop.topology = "bus_per_arm"`, the default) this is `hvla run` with the leaders in
//! place of the policy: the same start-up, pre-flight, control thread, supervisor, Ruckig, projection, command
//! sanity, operator socket, telemetry, signals and shutdown (`run_cmd`). Without CONFIG it runs the built-in demo:
//! the in-process simulated arms, leaders that start away from their followers and then move; the script enables,
//! starts, aligns both followers to their leaders (≤ `teleop.align_speed_rad_s`), and parks after the demo.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use clap::Args;
use hvla_drivers::arm::FollowerFeedback;
use hvla_drivers::bus::{self, Bus};
use hvla_drivers::leader::{LeaderReader, LeaderReaderConfig};
use hvla_drivers::protocol::FirmwareProfile;
use hvla_drivers::time::{Clock, MonotonicClock};
use hvla_hil_mock::faults::{ArmName, FaultSchedule};
use hvla_hil_mock::world::{Topology, World};

use crate::config::{Config, TeleopTopology};
use crate::mock_cmd::MockLeaderConfig;
use crate::run_cmd::{self, RunArgs};

/// `hvla teleop`.
#[derive(Debug, Args)]
pub struct TeleopArgs {
    /// The config file (its `[buses]` must name both leaders' buses, `[teleop]` the rules). None: the built-in
    /// demo on in-process simulated arms and leaders.
    pub config: Option<PathBuf>,
    /// Run without SCHED_FIFO, CPU affinity and mlockall (warns once; jitter is non-RT).
    #[arg(long)]
    pub no_rt: bool,
    /// Shut down (park, disable) after this many seconds, as Ctrl-C does.
    #[arg(long, value_name = "SECONDS")]
    pub duration_s: Option<f64>,
    /// The operator socket (default `$XDG_RUNTIME_DIR/hvla.sock`); `hvla ctl align|engage|disengage|home-leaders`.
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
    #[command(flatten)]
    pub recording: crate::recording::RecordArgs,
}

/// How long the built-in demo runs once the pair is Running, s (the demo leaders' script is 14 s).
pub const DEMO_S: f64 = 16.0;

/// The built-in demo's leaders: each starts 0.3 rad from its follower's rest pose (so the demo shows `align`), holds,
/// then a person moves it to a working pose, opens and closes the handle, and back. The right one mirrors the left.
pub fn demo_leaders() -> [MockLeaderConfig; 2] {
    let rows = |mirror: f64| -> Vec<[f64; 8]> {
        [
            (0.0, [0.3, 0.3, -0.3, 0.0, 0.2, 0.0], 0.0),
            (6.0, [0.3, 0.3, -0.3, 0.0, 0.2, 0.0], 0.0),
            (9.0, [0.3, 0.9, -0.8, 0.0, 0.5, 0.0], 0.05),
            (11.0, [-0.2, 1.1, -1.0, 0.2, 0.4, 0.3], 0.0),
            (14.0, [0.0, 0.6, -0.6, 0.0, 0.3, 0.0], 0.03),
        ]
        .iter()
        .map(|(t, q, g)| {
            let m = [mirror, 1.0, 1.0, mirror, 1.0, mirror];
            [*t, m[0] * q[0], q[1], q[2], m[3] * q[3], q[4], m[5] * q[5], *g]
        })
        .collect()
    };
    [rows(1.0), rows(-1.0)].map(|samples| MockLeaderConfig { samples: Some(samples), ..MockLeaderConfig::default() })
}

/// Runs `hvla teleop`.
pub fn run(args: &TeleopArgs) -> ExitCode {
    crate::logging::init("teleop");
    crate::panic_guard::install_hook();
    let demo = args.config.is_none();
    let config = match &args.config {
        Some(path) => match Config::load(path) {
            Ok(c) => c,
            Err(e) => {
                tracing::error!("{e}");
                return ExitCode::from(1);
            }
        },
        None => {
            let mut c = Config::default_in_process();
            let [l, r] = demo_leaders();
            c.mock.left_leader = Some(l);
            c.mock.right_leader = Some(r);
            c
        }
    };
    if config.teleop.topology == TeleopTopology::SharedBus {
        return match passive(&config, args) {
            Ok(code) => code,
            Err(e) => {
                tracing::error!("{e}");
                ExitCode::from(1)
            }
        };
    }
    let run_args = RunArgs {
        config: args.config.clone(),
        no_rt: args.no_rt,
        duration_s: args.duration_s,
        speed_scale: None,
        socket: args.socket.clone(),
        hold_only: false,
        recording: args.recording.clone(),
        shadow: false,
    };
    run_cmd::run_teleop(&config, &run_args, demo.then_some(DEMO_S))
}

/// The firmware-teleop wiring: each leader on its follower's bus drives it directly. hvla opens the two buses, sends
/// nothing, and reports what it hears.
fn passive(config: &Config, args: &TeleopArgs) -> Result<ExitCode, String> {
    tracing::warn!(
        "passive listening on shared leader/follower buses: the leaders drive the followers through the arms' own \
         firmware. hvla sends NOTHING here, and its joint limits, collision avoidance, watchdogs and stops do NOT \
         apply. Keep a hand on the robot's e-stop button."
    );
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock);
    let world = if config.in_process() {
        let mut wc = config.mock.world_config()?;
        wc.topology = Topology::SharedLeaderFollowerBus;
        let mut world = World::new(wc, clock.clone(), FaultSchedule::default());
        // In the firmware wiring a person enables the followers (the Agilex tool or the teach button), never hvla.
        for arm in [ArmName::Left, ArmName::Right] {
            if let Some(f) = world.follower_mut(arm) {
                f.enabled = [true; 6];
            }
        }
        Some(world)
    } else {
        None
    };
    let network = world.as_ref().map(|w| w.network().clone());
    let mut buses: Vec<Box<dyn Bus>> = Vec::new();
    for url in [&config.buses.left, &config.buses.right] {
        buses.push(bus::open(url, clock.clone(), network.as_deref()).map_err(|e| e.to_string())?);
    }
    let profile = config.buses.firmware.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version);
    let mut followers = [FollowerFeedback::default(), FollowerFeedback::default()];
    let mut leaders =
        [LeaderReader::new(LeaderReaderConfig::default()), LeaderReader::new(LeaderReaderConfig::default())];
    let signals = Arc::new(AtomicU32::new(0));
    {
        let s = signals.clone();
        let _ = ctrlc::set_handler(move || {
            s.fetch_add(1, Ordering::AcqRel);
        });
    }
    let started = Instant::now();
    let status_every = Duration::from_secs_f64(config.telemetry.status_interval_s.max(0.1));
    let mut next_status = started + status_every;
    let mut world = world;
    while signals.load(Ordering::Acquire) == 0 && !args.duration_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d)
    {
        std::thread::sleep(Duration::from_millis(2));
        if let Some(w) = world.as_mut() {
            w.step();
        }
        for i in 0..2 {
            while let Some(rx) = buses[i].try_recv() {
                // Each frame is offered to both: the follower's feedback is foreign to the leader reader and the
                // leader's commands are foreign to the follower's aggregator (both count what they skip).
                let _ = followers[i].ingest(&rx, &profile);
                let _ = leaders[i].ingest(&rx, &profile);
            }
        }
        if Instant::now() >= next_status {
            next_status += status_every;
            let t_s = started.elapsed().as_secs_f64();
            let line = |i: usize| {
                let f = followers[i].joint_state().map_or("-".to_string(), |j| format!("{:+.3?}", j.q_rad));
                let l = leaders[i].latest().map_or("-".to_string(), |s| format!("{:+.3?}", s.q_rad));
                format!("{} follower {f} leader {l}", ["L", "R"][i])
            };
            tracing::info!(target: "hvla::status", t_s, "{t_s:8.3} s  passive  {}  {}", line(0), line(1));
        }
    }
    crate::logging::report("hvla teleop (passive): summary");
    for i in 0..2 {
        let c = leaders[i].counters();
        crate::logging::report(&format!(
            "  {}: leader states {}, leader frames {}, follower feedback frames {}, hvla sent 0 frames",
            ["left", "right"][i],
            c.states,
            c.frames - c.foreign_frames,
            c.foreign_frames
        ));
    }
    Ok(ExitCode::SUCCESS)
}
