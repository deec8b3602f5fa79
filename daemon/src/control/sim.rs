//! The control loop in simulated time against the in-process hil_mock world: one thread, one clock, the same run every time — for tests, benchmarks and scenarios.
//!
//! The policy side is replaced by what a test scripts: chunks are published straight into the hand-off
//! ([`SimRig::publish`]) and inference requests are counted by a [`ScriptedTrigger`] whose latency and "busy"
//! flag the test sets.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use hvla_drivers::bus;
use hvla_drivers::protocol::FirmwareProfile;
use hvla_drivers::time::{Clock, MonoTime, SimClock};
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::{World, WorldConfig};
use hvla_policy::frames::{FrameStore, ObservationBuilder, ObservationConfig, state_sample_channel};
use hvla_policy::handoff::{ChunkPublisher, PreparedChunk, chunk_handoff};
use hvla_safety::kinematics::ArmModel;
use hvla_safety::supervisor::{OperatorCommand, State};

use super::arm_io::ArmIo;
use super::pacer::{Pacer, SimPacer};
use super::startup::{self, LoopConfig, LoopLinks, StartupError};
use super::{ControlLoop, InferenceRequests, SharedFlags, TickRecord};
use crate::config::Config;

/// Inference requests as a test sees them: counted, with a latency and a busy flag the test sets.
#[derive(Debug, Default)]
pub struct ScriptedTrigger {
    /// Requests so far.
    pub requests: AtomicU64,
    /// The time of the last request, ns.
    pub last_request_ns: AtomicU64,
    /// What `busy()` answers.
    pub busy: AtomicBool,
    /// What `latency_p95_ns()` answers (`u64::MAX` = unknown).
    pub latency_p95_ns: AtomicU64,
}

impl ScriptedTrigger {
    /// No requests, not busy, latency unknown.
    pub fn new() -> Arc<ScriptedTrigger> {
        Arc::new(ScriptedTrigger { latency_p95_ns: AtomicU64::new(u64::MAX), ..ScriptedTrigger::default() })
    }
}

/// The loop's end of a [`ScriptedTrigger`].
#[derive(Debug, Clone)]
pub struct SharedTrigger(pub Arc<ScriptedTrigger>);

impl InferenceRequests for SharedTrigger {
    fn request(&self, t_trigger_ns: u64) {
        self.0.requests.fetch_add(1, Ordering::Relaxed);
        self.0.last_request_ns.store(t_trigger_ns, Ordering::Relaxed);
    }
    fn busy(&self) -> bool {
        self.0.busy.load(Ordering::Relaxed)
    }
    fn latency_p95_ns(&self) -> Option<u64> {
        match self.0.latency_p95_ns.load(Ordering::Relaxed) {
            u64::MAX => None,
            v => Some(v),
        }
    }
}

/// A full control loop on a simulated clock with the in-process world.
pub struct SimRig {
    pub ctl: ControlLoop,
    pub pacer: SimPacer,
    pub publisher: ChunkPublisher,
    pub trigger: Arc<ScriptedTrigger>,
    pub flags: Arc<SharedFlags>,
    pub model: ArmModel,
    /// What start-up learned of each arm (firmware, hard limits).
    pub facts: [startup::ArmFacts; 2],
    /// The policy side's view, when built with [`SimRig::with_observations`]: the frame store the scenario's
    /// synthetic frames go into, and the observation builder fed by the loop's state samples.
    pub store: Arc<FrameStore>,
    pub observations: Option<ObservationBuilder>,
    period_ns: u64,
    deadline_ns: u64,
}

impl std::fmt::Debug for SimRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRig").field("ctl", &self.ctl).finish_non_exhaustive()
    }
}

impl SimRig {
    /// The loop of `config` against a world built from `world` and `faults`, its clock starting at 1 s. Runs the
    /// start-up queries (simulated time passes) and stops before the first tick.
    pub fn new(config: &Config, world: WorldConfig, faults: FaultSchedule) -> Result<SimRig, StartupError> {
        Self::build(config, world, faults, false)
    }

    /// [`SimRig::new`], with the loop's state samples feeding an [`ObservationBuilder`] (as in `hvla run`), so a
    /// scripted policy can observe at any tick.
    pub fn with_observations(
        config: &Config,
        world: WorldConfig,
        faults: FaultSchedule,
    ) -> Result<SimRig, StartupError> {
        Self::build(config, world, faults, true)
    }

    /// [`SimRig::new`] with the leaders attached (simulated `hvla teleop`): Running follows the world's leaders.
    pub fn teleop(config: &Config, world: WorldConfig, faults: FaultSchedule) -> Result<SimRig, StartupError> {
        let mut rig = Self::build(config, world, faults, false)?;
        let urls = config.buses.leader_buses().map_err(|detail| StartupError::Config { detail })?;
        let clock: Arc<dyn Clock> = rig.pacer.clock().clone();
        let network = rig.pacer.world().network().clone();
        let open = |url| {
            bus::open(url, clock.clone(), Some(&network)).map_err(|e| StartupError::Config { detail: e.to_string() })
        };
        let buses = [open(&urls[0])?, open(&urls[1])?];
        let profile = config.buses.firmware.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version);
        startup::attach_leaders(&mut rig.ctl, &config.teleop, config.gripper.max_effort_n_m, buses, profile);
        Ok(rig)
    }

    fn build(
        config: &Config,
        world: WorldConfig,
        faults: FaultSchedule,
        observe: bool,
    ) -> Result<SimRig, StartupError> {
        let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
        let dyn_clock: Arc<dyn Clock> = clock.clone();
        let world = World::new(world, dyn_clock.clone(), faults);
        let network = world.network().clone();
        let mut pacer = SimPacer::new(clock, world);
        let profile = config.buses.firmware.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version);
        let open = |url| {
            bus::open(url, dyn_clock.clone(), Some(&network))
                .map_err(|e| StartupError::Config { detail: e.to_string() })
        };
        let mut arms =
            [ArmIo::new(open(&config.buses.left)?, profile), ArmIo::new(open(&config.buses.right)?, profile)];
        let lc = LoopConfig::from_config(config);
        let results = startup::query_arms(&mut arms, &mut pacer, &lc)?;
        let (facts, model) = startup::arm_facts(&results, &lc, &|v| startup::load_model(config, v))?;
        let (publisher, consumer) = chunk_handoff();
        let trigger = ScriptedTrigger::new();
        let flags = Arc::new(SharedFlags::default());
        let gates = startup::gates(config, dyn_clock.clone())?;
        let store = Arc::new(FrameStore::new());
        let (state_tx, observations) = if observe {
            // 512 samples = 2.56 s of ticks: a scenario observes at least that often while a policy runs.
            let (tx, rx) = state_sample_channel(512);
            let builder =
                ObservationBuilder::new(store.clone(), Some(rx), config.cam_T_bases(), ObservationConfig::default());
            (Some(tx), Some(builder))
        } else {
            (None, None)
        };
        let links = LoopLinks {
            consumer,
            trigger: Box::new(SharedTrigger(trigger.clone())),
            state_tx,
            telemetry: None,
            flags: flags.clone(),
        };
        let mut ctl = startup::build(&lc, arms, &facts, model.clone(), gates, links)?;
        startup::seed_from_feedback(&mut ctl);
        let period_ns = (1e9 / lc.tick_hz).round() as u64;
        let deadline_ns = pacer.now().as_nanos();
        Ok(SimRig { ctl, pacer, publisher, trigger, flags, model, facts, store, observations, period_ns, deadline_ns })
    }

    /// The control period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Now, ns.
    pub fn now_ns(&self) -> u64 {
        self.pacer.now().as_nanos()
    }

    /// One period: the world steps to the next deadline, then the loop ticks there.
    pub fn tick(&mut self, operator: Option<OperatorCommand>) -> TickRecord {
        self.tick_with(operator, false)
    }

    /// [`SimRig::tick`], telling the loop whether this tick's deadline was missed (a scenario's `tick_overrun_s`).
    pub fn tick_with(&mut self, operator: Option<OperatorCommand>, deadline_missed: bool) -> TickRecord {
        self.deadline_ns += self.period_ns;
        let now = self.pacer.wait_until(MonoTime::from_nanos(self.deadline_ns));
        *self.ctl.tick(now, operator, deadline_missed)
    }

    /// Ticks until `until` holds for the last record or `max_ticks` passed; returns whether it held.
    pub fn run_until(&mut self, max_ticks: usize, mut until: impl FnMut(&TickRecord) -> bool) -> bool {
        for _ in 0..max_ticks {
            let rec = self.tick(None);
            if until(&rec) {
                return true;
            }
        }
        false
    }

    /// Start (enable), wait for Holding, start again (run): the pair is Running.
    pub fn enable_and_run(&mut self) -> Result<(), String> {
        self.tick(Some(OperatorCommand::Start));
        if !self.run_until(2000, |r| r.state == State::Holding) {
            return Err(format!("not Holding after enabling: {:?}", self.ctl.state()));
        }
        self.tick(Some(OperatorCommand::Start));
        if self.ctl.state() != State::Running {
            return Err(format!("not Running after start: {:?}", self.ctl.state()));
        }
        Ok(())
    }

    /// Hands a chunk to the loop as the runner would (its `seq` is assigned).
    pub fn publish(&mut self, chunk: &PreparedChunk) -> u64 {
        self.publisher.publish(chunk)
    }
}

/// A prepared chunk whose waypoints sample `q_of_t(t_s)` (both arms, 12 joints) at the due times t_obs + j/action_hz,
/// j = 1…16, with step 0 = `q_of_t(t_obs)` and its central-difference velocity, gripper `g` (1 open) throughout.
/// For tests and scenarios that script joint chunks directly (what the IK preparer would hand off).
pub fn joint_chunk(t_obs_ns: u64, action_hz: f64, g: f64, q_of_t: impl Fn(f64) -> [f64; 12]) -> PreparedChunk {
    let t0 = t_obs_ns as f64 * 1e-9;
    let mut c = PreparedChunk::EMPTY;
    c.t_obs_ns = t_obs_ns;
    c.obs_id = t_obs_ns;
    c.action_hz = action_hz;
    c.t_trigger_ns = t_obs_ns;
    c.t_handoff_ns = t_obs_ns;
    let q0 = q_of_t(t0);
    let h = 1e-4;
    let (qa, qb) = (q_of_t(t0 - h), q_of_t(t0 + h));
    for arm in 0..2 {
        for j in 0..6 {
            c.joints_at_obs.q_rad[arm][j] = q0[6 * arm + j];
            c.joints_at_obs.qd_rad_s[arm][j] = (qb[6 * arm + j] - qa[6 * arm + j]) / (2.0 * h);
        }
    }
    for step in 0..hvla_policy::CHUNK_STEPS {
        let q = q_of_t(t0 + (step + 1) as f64 / action_hz);
        for arm in 0..2 {
            for j in 0..6 {
                c.q_rad[arm][step][j] = q[6 * arm + j];
            }
            c.gripper[arm][step] = g;
        }
    }
    c
}
