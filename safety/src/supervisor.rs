//! The supervisor: watchdogs, the pair's state machine, start-up gating and shutdown decisions, as pure logic with time passed in.
//!
//! # Contract
//!
//! One [`Supervisor`] watches both followers. Each control tick the daemon fills a [`SupervisorInput`] with plain
//! values (its clock's `t_ns`, feedback ages, measured and commanded joints, the raw status bytes the codec
//! decoded, bus state, counters, the executor's and projection's flags, at most one operator command) and calls
//! [`Supervisor::step`]. The returned [`SupervisorOutput`] says what to do: the [`Motion`] to send, whether a
//! protective stop runs and why, whether to send the firmware e-stop, clear the gripper error, write the flight
//! recorder, and, once a shutdown has decided it, the exit code. It also carries the tick's [`Event`]s (SPEC §9)
//! and at most one [`Transition`]. No threads, no clock reads, no allocation per tick.
//!
//! Times are `u64` nanoseconds on the daemon's one clock throughout the input and output; the config writes
//! durations in seconds under SPEC's names and they are converted once in [`Supervisor::new`].
//!
//! Start-up gating is a separate pure check ([`StartupGate::check`]) the daemon calls from the driver's
//! `EnableGate`; the state machine learns the outcome through [`SupervisorInput::enable`].
//!
//! # States (SPEC §5)
//!
//! The allowed changes are [`ALLOWED_TRANSITIONS`]. Protective stops caused by a transient (`feedback_stale`,
//! `measured_distance`, `deadline_misses`, `starvation`) stay in Running (or Parking) and resume once every such
//! cause has been clear for `resume_after_s`; starvation lasting `starvation_to_holding_s` goes to Holding.
//! Every other protective stop is latched: Running → Stopping → Holding, and needs `start`. Any arm's fault makes
//! the pair Faulted, which keeps streaming the hold target the protective stop reached and needs an operator
//! `reset`. EmergencyStopped (firmware e-stop sent, or an arm reports its e-stop) needs `reset` then `confirm`,
//! because the supervised reset cuts motor power and the arms drop.

mod config;
mod startup;
mod tables;
mod types;
mod watch;

use std::fmt;

pub use config::{
    CommissioningProfile, ConfigError, MAX_TX_DROP_LIMIT_PER_S, ShutdownConfig, StartupConfig, SupervisorConfig,
};
pub use startup::{
    EnableCheckInput, EnableCheckPassed, EnableRefusal, FeedbackKind, GateError, LimitProblem, StartupGate,
};
pub use tables::{
    ANGLE_LIMIT_BIT_ACTION, ARM_STATUS_RULES, BitRule, COMM_ERROR_BIT_ACTION, CONTROL_MODE_ACTION,
    CONTROL_MODE_CAN_COMMAND, CodeRule, DRIVER_STATUS_RULES, GRIPPER_STATUS_RULES, UNKNOWN_ARM_STATUS_RULE,
    arm_status_rule,
};
pub use types::{
    ALLOWED_TRANSITIONS, Action, ArmInput, ArmTag, BusHealth, CommandRefusal, Detail, EVENT_CAPACITY, EnableReport,
    Event, Events, Exit, Motion, OperatorCommand, ProtectiveStop, Reason, RefusalWhy, State, SupervisorInput,
    SupervisorOutput, Transition,
};

use config::s_to_ns;
use watch::{
    ArmWatch, Cause, Ctx, Findings, Scope, Settings, Thresholds, all_joints_enabled, any_joint_enabled, max_abs,
};

/// Something the operator should know before the first run (printed in the pre-flight list).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PreflightNote {
    /// No `firmware_profile.toml`: the joint-angle vs motor-position checks are off.
    NoCommissioningProfile,
}

impl fmt::Display for PreflightNote {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoCommissioningProfile => write!(
                f,
                "no commissioning profile (firmware_profile.toml): the silent-drift watchdog (joint angle vs motor \
                 position) and the start-up agreement check are OFF; only the current-based drift suspicion runs. \
                 Run `hvla commission` to turn them on"
            ),
        }
    }
}

/// Flag latches of the pair-wide conditions.
#[derive(Clone, Copy, Debug, Default)]
struct PairLatches {
    deadline: bool,
    starvation: bool,
    solver: bool,
    camera: bool,
    panic: bool,
}

/// The supervisor of one pair of followers. See the module documentation for the contract.
#[derive(Clone, Debug)]
pub struct Supervisor {
    config: SupervisorConfig,
    th: Thresholds,
    profile: Option<CommissioningProfile>,
    state: State,
    /// Shutdown requested, with its reason (`signal` or `operator_park`).
    shutdown: Option<Reason>,
    /// Parking was abandoned: the shutdown ends holding, exit 3.
    parking_failed: bool,
    /// A `reset` in EmergencyStopped waits for `confirm`.
    reset_pending: bool,
    /// Entering Enabling from EmergencyStopped: the daemon sends the reset frame first.
    enable_reset_first: bool,
    /// Parked: keep asking for disable until the daemon exits.
    disable_requested: bool,
    /// The transient protective stop in Running/Parking.
    transient: Option<ProtectiveStop>,
    transient_last_active_ns: u64,
    /// The latched stop of Stopping, or the fault of Faulted.
    held_stop: Option<ProtectiveStop>,
    /// Start of the current run of starved ticks in Running.
    starved_since_ns: Option<u64>,
    /// Consecutive deadline misses.
    deadline_run: u32,
    pair: PairLatches,
    arms: [ArmWatch; 2],
    exit: Option<Exit>,
    last_t_ns: u64,
    out: SupervisorOutput,
}

impl Supervisor {
    /// A supervisor in Disabled. `profile` is the commissioning profile, if `hvla commission` made one.
    pub fn new(config: SupervisorConfig, profile: Option<CommissioningProfile>) -> Result<Self, ConfigError> {
        config.validate()?;
        if let Some(p) = &profile {
            p.validate()?;
        }
        let th = Thresholds {
            stale_ns: s_to_ns(config.feedback_stale_s),
            lost_ns: s_to_ns(config.feedback_lost_s),
            frozen_ns: s_to_ns(config.frozen_feedback_s),
            drift_suspect_ns: s_to_ns(config.drift_suspect_s),
            starvation_ns: s_to_ns(config.starvation_to_holding_s),
            resume_ns: s_to_ns(config.resume_after_s),
        };
        Ok(Self {
            config,
            th,
            profile,
            state: State::Disabled,
            shutdown: None,
            parking_failed: false,
            reset_pending: false,
            enable_reset_first: false,
            disable_requested: false,
            transient: None,
            transient_last_active_ns: 0,
            held_stop: None,
            starved_since_ns: None,
            deadline_run: 0,
            pair: PairLatches::default(),
            arms: [ArmWatch::new(), ArmWatch::new()],
            exit: None,
            last_t_ns: 0,
            out: SupervisorOutput::new(State::Disabled),
        })
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The settings in use.
    pub fn config(&self) -> &SupervisorConfig {
        &self.config
    }

    /// Whether the commissioning-profile checks (silent drift) run.
    pub fn has_profile(&self) -> bool {
        self.profile.is_some()
    }

    /// What the pre-flight list must say about this supervisor's checks.
    pub fn preflight_notes(&self) -> &'static [PreflightNote] {
        if self.profile.is_some() { &[] } else { &[PreflightNote::NoCommissioningProfile] }
    }

    /// The last tick's output.
    pub fn output(&self) -> &SupervisorOutput {
        &self.out
    }

    /// One control tick.
    pub fn step(&mut self, input: &SupervisorInput) -> &SupervisorOutput {
        // Time never runs backwards here: a decrease counts as no time passing.
        let t = input.t_ns.max(self.last_t_ns);
        self.last_t_ns = t;
        let out = &mut self.out;
        out.t_ns = t;
        out.events.clear();
        out.transition = None;
        out.command_refused = None;
        out.send_firmware_estop = [false; 2];
        out.gripper_clear_error = false;
        out.write_flight_recorder = false;

        for (watch, a) in self.arms.iter_mut().zip(&input.arms) {
            watch.track(t, a, &self.config);
        }
        self.deadline_run = if input.deadline_missed { self.deadline_run.saturating_add(1) } else { 0 };
        if self.state == State::Running && input.starved {
            self.starved_since_ns.get_or_insert(t);
        } else {
            self.starved_since_ns = None;
        }

        let findings = self.evaluate(t, input);
        self.decide(t, input, &findings);
        self.finish(input);
        &self.out
    }

    fn evaluate(&mut self, t: u64, input: &SupervisorInput) -> Findings {
        let scope = scope_of(self.state);
        let Self { arms, out, config, th, profile, pair, deadline_run, .. } = self;
        let mut ctx = Ctx { t_ns: t, events: &mut out.events, findings: Findings::default() };
        let settings = Settings { config, thresholds: th, profile: profile.as_ref() };
        for (i, (watch, a)) in arms.iter_mut().zip(&input.arms).enumerate() {
            watch.evaluate(&mut ctx, i, a, scope, &settings);
        }
        let none = |reason| Cause { arm: ArmTag::None, reason };
        ctx.observe(
            &mut pair.deadline,
            scope.full && *deadline_run >= config.deadline_miss_limit,
            none(Reason::DeadlineMisses),
            Action::ProtectiveStop,
            Detail::Count { count: *deadline_run, limit: config.deadline_miss_limit },
        );
        ctx.observe(
            &mut pair.starvation,
            scope.starvation && input.starved,
            none(Reason::Starvation),
            Action::ProtectiveStop,
            Detail::None,
        );
        ctx.observe(
            &mut pair.solver,
            scope.full && input.solver_failed,
            none(Reason::QpInfeasible),
            Action::ProtectiveStop,
            Detail::None,
        );
        ctx.observe(
            &mut pair.camera,
            scope.policy_path && input.camera_lost,
            none(Reason::CameraLost),
            Action::ProtectiveStop,
            Detail::None,
        );
        let panic_before = pair.panic;
        ctx.observe(
            &mut pair.panic,
            scope.policy_path && input.thread_panicked,
            none(Reason::ThreadPanic),
            Action::ProtectiveStop,
            Detail::None,
        );
        let findings = ctx.findings;
        if pair.panic && !panic_before {
            // SPEC §5: a panic in a non-RT thread → protective stop + flight recorder.
            out.write_flight_recorder = true;
        }
        findings
    }

    // ---------------------------------------------------------------------------------------------------------
    // The state machine.

    fn decide(&mut self, t: u64, input: &SupervisorInput, f: &Findings) {
        let op = input.operator;
        // An e-stop, from the operator or an arm, wins in every state.
        if self.state != State::EmergencyStopped {
            if op == Some(OperatorCommand::Estop) {
                self.event(t, ArmTag::None, Reason::OperatorEstop, Action::Estop);
                self.enter_estop(t, Cause { arm: ArmTag::None, reason: Reason::OperatorEstop });
                return;
            }
            if let Some(cause) = f.estop {
                self.enter_estop(t, cause);
                return;
            }
        }
        match self.state {
            State::Disabled => self.in_disabled(t, op),
            State::Enabling => self.in_enabling(t, input, f),
            State::Holding => self.in_holding(t, op, f),
            State::Running => self.in_running(t, op, f),
            State::Stopping => self.in_stopping(t, input, f),
            State::Parking => self.in_parking(t, input, f),
            State::Faulted => self.in_faulted(t, input, f),
            State::EmergencyStopped => self.in_estopped(t, input),
        }
    }

    fn in_disabled(&mut self, t: u64, op: Option<OperatorCommand>) {
        match op {
            Some(OperatorCommand::Start) if self.shutdown.is_none() => {
                self.disable_requested = false;
                self.enable_reset_first = false;
                self.go(t, State::Enabling, ArmTag::None, Reason::OperatorStart, None);
            }
            Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) => self.request_shutdown(t, cmd, false),
            Some(cmd @ OperatorCommand::Start) => self.refuse(cmd, RefusalWhy::ShuttingDown),
            Some(cmd @ (OperatorCommand::Reset | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::NotInThisState(State::Disabled))
            }
            Some(OperatorCommand::Stop | OperatorCommand::Estop) | None => {}
        }
    }

    fn in_enabling(&mut self, t: u64, input: &SupervisorInput, f: &Findings) {
        if let Some(cause) = f.fault {
            self.enter_fault(t, cause);
            return;
        }
        match input.operator {
            Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) => self.request_shutdown(t, cmd, true),
            Some(cmd @ (OperatorCommand::Reset | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::NotInThisState(State::Enabling))
            }
            // Entering Holding only ever targets the measured pose: there is nothing to stop.
            Some(OperatorCommand::Start | OperatorCommand::Stop | OperatorCommand::Estop) | None => {}
        }
        // A failure after frames were sent leaves the arm possibly powered: Faulted keeps holding.
        for (i, report) in input.enable.iter().enumerate() {
            if let EnableReport::Failed(reason) = *report {
                let cause = Cause { arm: ArmTag::follower(i), reason };
                self.event(t, cause.arm, reason, Action::Fault);
                self.enter_fault(t, cause);
                return;
            }
        }
        for (i, report) in input.enable.iter().enumerate() {
            if let EnableReport::Refused(reason) = *report {
                let arm = ArmTag::follower(i);
                self.event(t, arm, reason, Action::RefuseEnable);
                self.go(t, State::Disabled, arm, reason, Some(Action::RefuseEnable));
                return;
            }
        }
        if input.enable.iter().all(|r| *r == EnableReport::Done) {
            self.go(t, State::Holding, ArmTag::None, Reason::Enabled, None);
        }
    }

    fn in_holding(&mut self, t: u64, op: Option<OperatorCommand>, f: &Findings) {
        if let Some(cause) = f.fault {
            self.enter_fault(t, cause);
            return;
        }
        if let Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) = op {
            self.request_shutdown(t, cmd, true);
        }
        if let Some(reason) = self.shutdown {
            // Already still: the protective stop of SPEC's shutdown is immediate; park if configured, else
            // finish() decides exit 3.
            if self.parks() {
                self.go(t, State::Parking, ArmTag::None, reason, None);
            }
            return;
        }
        match op {
            Some(cmd @ OperatorCommand::Start) => match f.any_stop {
                Some(Cause { arm, reason }) => self.refuse(cmd, RefusalWhy::ConditionActive { arm, reason }),
                None => self.go(t, State::Running, ArmTag::None, Reason::OperatorStart, None),
            },
            Some(cmd @ (OperatorCommand::Reset | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::NotInThisState(State::Holding))
            }
            _ => {}
        }
    }

    fn in_running(&mut self, t: u64, op: Option<OperatorCommand>, f: &Findings) {
        if let Some(cause) = f.fault {
            self.enter_fault(t, cause);
            return;
        }
        match op {
            Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) => {
                self.request_shutdown(t, cmd, true);
                self.enter_stopping(t, Cause { arm: ArmTag::None, reason: stop_reason(cmd) });
                return;
            }
            Some(OperatorCommand::Stop) => {
                self.event(t, ArmTag::None, Reason::OperatorStop, Action::ProtectiveStop);
                self.enter_stopping(t, Cause { arm: ArmTag::None, reason: Reason::OperatorStop });
                return;
            }
            Some(cmd @ (OperatorCommand::Start | OperatorCommand::Reset | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::NotInThisState(State::Running))
            }
            Some(OperatorCommand::Estop) | None => {}
        }
        if let Some(cause) = f.latched {
            self.enter_stopping(t, cause);
            return;
        }
        if self.starved_since_ns.is_some_and(|since| t.saturating_sub(since) >= self.th.starvation_ns) {
            self.enter_stopping(t, Cause { arm: ArmTag::None, reason: Reason::Starvation });
            return;
        }
        self.update_transient(t, f);
    }

    fn in_stopping(&mut self, t: u64, input: &SupervisorInput, f: &Findings) {
        if let Some(cause) = f.fault {
            self.enter_fault(t, cause);
            return;
        }
        match input.operator {
            Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) => self.request_shutdown(t, cmd, true),
            Some(cmd @ (OperatorCommand::Start | OperatorCommand::Reset | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::NotInThisState(State::Stopping))
            }
            Some(OperatorCommand::Stop | OperatorCommand::Estop) | None => {}
        }
        if both_still(input, self.config.still_cmd_speed_rad_s) {
            match self.shutdown {
                Some(reason) if self.parks() => self.go(t, State::Parking, ArmTag::None, reason, None),
                _ => self.go(t, State::Holding, ArmTag::None, Reason::Stopped, None),
            }
        }
    }

    fn in_parking(&mut self, t: u64, input: &SupervisorInput, f: &Findings) {
        if let Some(cause) = f.fault {
            self.enter_fault(t, cause);
            return;
        }
        // Parking fails (then: stop, hold, exit 3) on a latched stop, on the operator's stop, or on a second
        // shutdown request (a second Ctrl-C means "do not move any more").
        let abort = match input.operator {
            Some(OperatorCommand::Stop) => {
                self.event(t, ArmTag::None, Reason::OperatorStop, Action::ProtectiveStop);
                Some(Cause { arm: ArmTag::None, reason: Reason::OperatorStop })
            }
            Some(cmd @ (OperatorCommand::Signal | OperatorCommand::Park)) => {
                self.event(t, ArmTag::None, stop_reason(cmd), Action::ProtectiveStop);
                Some(Cause { arm: ArmTag::None, reason: stop_reason(cmd) })
            }
            Some(cmd @ (OperatorCommand::Start | OperatorCommand::Reset | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::ShuttingDown);
                None
            }
            Some(OperatorCommand::Estop) | None => None,
        };
        if let Some(cause) = abort.or(f.latched) {
            self.parking_failed = true;
            self.enter_stopping(t, cause);
            return;
        }
        self.update_transient(t, f);
        if self.transient.is_none() && self.at_park_pose(input) {
            self.disable_requested = true;
            self.exit = Some(Exit { code: 0 });
            self.go(t, State::Disabled, ArmTag::None, Reason::Parked, None);
        }
    }

    fn in_faulted(&mut self, t: u64, input: &SupervisorInput, f: &Findings) {
        match input.operator {
            Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) => self.request_shutdown(t, cmd, false),
            Some(cmd @ OperatorCommand::Reset) => {
                if self.shutdown.is_some() {
                    self.refuse(cmd, RefusalWhy::ShuttingDown);
                } else if let Some(Cause { arm, reason }) = f.blocking_reset {
                    self.refuse(cmd, RefusalWhy::ConditionActive { arm, reason });
                } else if !both_still(input, self.config.still_cmd_speed_rad_s) {
                    // Holding would freeze a stop mid-deceleration: let the protective stop finish first.
                    self.refuse(cmd, RefusalWhy::StillStopping);
                } else {
                    self.out.gripper_clear_error = true;
                    let enabled = input.arms.iter().all(all_joints_enabled);
                    let to = if enabled { State::Holding } else { State::Disabled };
                    self.go(t, to, ArmTag::None, Reason::OperatorReset, None);
                }
            }
            Some(cmd @ (OperatorCommand::Start | OperatorCommand::Confirm)) => {
                self.refuse(cmd, RefusalWhy::NotInThisState(State::Faulted))
            }
            Some(OperatorCommand::Stop | OperatorCommand::Estop) | None => {}
        }
    }

    fn in_estopped(&mut self, t: u64, input: &SupervisorInput) {
        // Re-send the e-stop to any arm that does not report it yet (a frame may have been dropped) — until a
        // shutdown is requested: from EmergencyStopped SPEC sends nothing at all.
        if self.shutdown.is_none() && !matches!(input.operator, Some(OperatorCommand::Park | OperatorCommand::Signal)) {
            for (send, a) in self.out.send_firmware_estop.iter_mut().zip(&input.arms) {
                *send |= a.arm_status != 0x01;
            }
        }
        match input.operator {
            Some(cmd @ (OperatorCommand::Park | OperatorCommand::Signal)) => {
                self.reset_pending = false;
                self.request_shutdown(t, cmd, false);
            }
            Some(cmd @ OperatorCommand::Reset) => {
                if self.shutdown.is_some() {
                    self.refuse(cmd, RefusalWhy::ShuttingDown);
                } else {
                    self.reset_pending = true;
                }
            }
            Some(cmd @ OperatorCommand::Confirm) => {
                if self.reset_pending && self.shutdown.is_none() {
                    self.reset_pending = false;
                    self.enable_reset_first = true;
                    self.disable_requested = false;
                    self.go(t, State::Enabling, ArmTag::None, Reason::OperatorConfirm, None);
                } else {
                    self.refuse(cmd, RefusalWhy::NoResetPending);
                }
            }
            Some(cmd @ OperatorCommand::Start) => self.refuse(cmd, RefusalWhy::NotInThisState(State::EmergencyStopped)),
            // A second estop cancels a pending reset.
            Some(OperatorCommand::Estop) => self.reset_pending = false,
            Some(OperatorCommand::Stop) | None => {}
        }
    }

    // ---------------------------------------------------------------------------------------------------------
    // Helpers.

    fn parks(&self) -> bool {
        self.config.shutdown.park_enabled && !self.parking_failed
    }

    fn at_park_pose(&self, input: &SupervisorInput) -> bool {
        let pose = &self.config.shutdown.park_pose_rad;
        let tol = self.config.shutdown.park_tolerance_rad;
        input.arms.iter().all(|a| {
            a.joint_feedback_age_ns.is_some_and(|age| age <= self.th.stale_ns)
                && a.q_meas_rad.iter().zip(pose).all(|(q, p)| (q - p).abs() <= tol)
        })
    }

    /// Records a shutdown request. `powered` says whether the arms are under our control, which is when SPEC's
    /// `signal` / `operator_stop` event (a protective stop, then parking) is reported.
    fn request_shutdown(&mut self, t: u64, cmd: OperatorCommand, powered: bool) {
        if self.shutdown.is_some() {
            return;
        }
        self.shutdown = Some(if cmd == OperatorCommand::Signal { Reason::Signal } else { Reason::OperatorPark });
        if powered {
            self.event(t, ArmTag::None, stop_reason(cmd), Action::ProtectiveStop);
        }
    }

    fn update_transient(&mut self, t: u64, f: &Findings) {
        if let Some(Cause { arm, reason }) = f.transient {
            self.transient_last_active_ns = t;
            self.transient.get_or_insert(ProtectiveStop { arm, reason, latched: false, since_ns: t });
        } else if self.transient.is_some() && t.saturating_sub(self.transient_last_active_ns) >= self.th.resume_ns {
            self.transient = None;
        }
    }

    fn enter_stopping(&mut self, t: u64, cause: Cause) {
        self.go(t, State::Stopping, cause.arm, cause.reason, Some(Action::ProtectiveStop));
        self.held_stop = Some(ProtectiveStop { arm: cause.arm, reason: cause.reason, latched: true, since_ns: t });
    }

    fn enter_fault(&mut self, t: u64, cause: Cause) {
        self.go(t, State::Faulted, cause.arm, cause.reason, Some(Action::Fault));
        self.held_stop = Some(ProtectiveStop { arm: cause.arm, reason: cause.reason, latched: true, since_ns: t });
        self.out.write_flight_recorder = true;
    }

    fn enter_estop(&mut self, t: u64, cause: Cause) {
        self.go(t, State::EmergencyStopped, cause.arm, cause.reason, Some(Action::Estop));
        // Both arms: any arm's e-stop stops the pair, and SPEC's state is one for the pair.
        self.out.send_firmware_estop = [true; 2];
        self.out.write_flight_recorder = true;
        self.reset_pending = false;
    }

    fn go(&mut self, t: u64, to: State, arm: ArmTag, reason: Reason, action: Option<Action>) {
        let from = self.state;
        debug_assert!(from.can_become(to), "transition {from} → {to} is not in ALLOWED_TRANSITIONS");
        debug_assert!(self.out.transition.is_none(), "two transitions in one tick");
        self.out.transition = Some(Transition { t_ns: t, from, to, arm, reason, action });
        self.state = to;
        // Every state change starts the transient stop and starvation afresh.
        self.transient = None;
        if !matches!(to, State::Stopping | State::Faulted) {
            self.held_stop = None;
        }
        self.starved_since_ns = None;
    }

    fn event(&mut self, t: u64, arm: ArmTag, reason: Reason, action: Action) {
        self.out.events.push(Event { t_ns: t, arm, reason, action, detail: Detail::None });
    }

    fn refuse(&mut self, command: OperatorCommand, why: RefusalWhy) {
        self.out.command_refused = Some(CommandRefusal { command, why });
    }

    /// Fills the per-state part of the output and decides the exit once a shutdown has run its course.
    fn finish(&mut self, input: &SupervisorInput) {
        let still = both_still(input, self.config.still_cmd_speed_rad_s);
        if self.exit.is_none() && self.shutdown.is_some() {
            let code = match self.state {
                // Never enabled, or a reset left an arm disabled: exit 0 only if no joint reports enabled.
                State::Disabled => Some(if input.arms.iter().any(any_joint_enabled) { 3 } else { 0 }),
                State::Holding if !self.parks() => Some(3),
                // SPEC: from Faulted keep the arms enabled and holding, exit 3 — once the stop has finished, so
                // the arm is left on a still target.
                State::Faulted if still => Some(3),
                State::EmergencyStopped => Some(3),
                _ => None,
            };
            self.exit = code.map(|code| Exit { code });
        }
        let out = &mut self.out;
        out.state = self.state;
        out.exit = self.exit;
        out.awaiting_reset_confirmation = self.state == State::EmergencyStopped && self.reset_pending;
        out.protective_stop = match self.state {
            State::Running | State::Parking => self.transient,
            State::Stopping | State::Faulted => self.held_stop,
            _ => None,
        };
        out.motion = match self.state {
            State::Disabled if self.disable_requested => Motion::Disable,
            State::Disabled | State::EmergencyStopped => Motion::Nothing,
            State::Enabling => Motion::Enable { reset_first: self.enable_reset_first },
            State::Holding => Motion::Hold,
            State::Running if out.protective_stop.is_some() => Motion::Stop,
            State::Running => Motion::Track,
            State::Parking if out.protective_stop.is_some() => Motion::Stop,
            State::Parking => Motion::Park,
            State::Stopping | State::Faulted => Motion::Stop,
        };
        out.freeze_gripper = out.protective_stop.is_some();
    }
}

/// Which conditions each state evaluates.
fn scope_of(state: State) -> Scope {
    let none = Scope { link: false, full: false, estop_button: false, starvation: false, policy_path: false };
    match state {
        State::Disabled => Scope { estop_button: true, ..none },
        // The enable sequence has its own freshness and settle checks; only a dead link matters here.
        State::Enabling => Scope { link: true, ..none },
        State::Holding | State::Stopping | State::Faulted => {
            Scope { link: true, full: true, estop_button: true, starvation: false, policy_path: true }
        }
        State::Parking => Scope { link: true, full: true, estop_button: true, starvation: false, policy_path: false },
        State::Running => Scope { link: true, full: true, estop_button: true, starvation: true, policy_path: true },
        // E-stopped arms damp; nothing we could do about a condition changes that.
        State::EmergencyStopped => none,
    }
}

/// The SPEC §9 reason of the protective stop a shutdown request starts: SIGINT/SIGTERM are `signal`, the
/// operator API's `park` is `operator_stop` (`operator_park` is not an event reason, only the Parking transition's).
fn stop_reason(cmd: OperatorCommand) -> Reason {
    if cmd == OperatorCommand::Signal { Reason::Signal } else { Reason::OperatorStop }
}

/// Both arms' commanded speed is below "still".
fn both_still(input: &SupervisorInput, still_rad_s: f64) -> bool {
    input.arms.iter().all(|a| max_abs(&a.qd_cmd_rad_s) < still_rad_s)
}
