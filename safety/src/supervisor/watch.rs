//! The per-arm watchdogs of SPEC §5: trackers that need history (frozen feedback, current drift suspicion, the
//! TX drop window) and the per-tick evaluation that turns one arm's input into events and findings.
//!
//! Conditions are level-triggered (a fault that is still there keeps the pair Faulted, a condition that was
//! present before Holding still acts in Holding) but events are edge-triggered: each condition has a latch that
//! emits one event when it starts to matter and re-arms when it clears or stops being evaluated.

use super::config::{CommissioningProfile, MAX_TX_DROP_LIMIT_PER_S, SupervisorConfig};
use super::tables::{
    ANGLE_LIMIT_BIT_ACTION, COMM_ERROR_BIT_ACTION, CONTROL_MODE_ACTION, CONTROL_MODE_CAN_COMMAND, DRIVER_STATUS_RULES,
    GRIPPER_STATUS_RULES, arm_status_rule,
};
use super::types::{Action, ArmInput, ArmTag, BusHealth, Detail, Event, Events, Reason};
use crate::kinematics::JOINT_COUNT;

/// The TX drop window is one second (SPEC: `tx_drop_limit` per second).
const TX_WINDOW_NS: u64 = 1_000_000_000;
const TX_RING: usize = MAX_TX_DROP_LIMIT_PER_S as usize + 1;

/// The config's durations in ns, converted once.
#[derive(Clone, Copy, Debug)]
pub(super) struct Thresholds {
    pub stale_ns: u64,
    pub lost_ns: u64,
    pub frozen_ns: u64,
    pub drift_suspect_ns: u64,
    pub starvation_ns: u64,
    pub resume_ns: u64,
}

/// What the evaluation reads besides the input.
pub(super) struct Settings<'a> {
    pub config: &'a SupervisorConfig,
    pub thresholds: &'a Thresholds,
    pub profile: Option<&'a CommissioningProfile>,
}

/// An arm and a reason: what a transition or a protective stop names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Cause {
    pub arm: ArmTag,
    pub reason: Reason,
}

/// The first cause per severity found in one tick.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Findings {
    pub estop: Option<Cause>,
    pub fault: Option<Cause>,
    pub latched: Option<Cause>,
    pub transient: Option<Cause>,
    /// The first protective-stop-or-worse cause (refuses `start`).
    pub any_stop: Option<Cause>,
    /// The same without "a joint is not enabled", which a reset from Faulted answers by going to Disabled.
    pub blocking_reset: Option<Cause>,
}

impl Findings {
    fn add(&mut self, cause: Cause, action: Action, is_enable_bit: bool) {
        let slot = match action {
            Action::Warn | Action::RejectChunk | Action::RefuseEnable => return,
            Action::Estop => &mut self.estop,
            Action::Fault => &mut self.fault,
            Action::ProtectiveStop if cause.reason.is_transient_stop() => &mut self.transient,
            Action::ProtectiveStop => &mut self.latched,
        };
        slot.get_or_insert(cause);
        self.any_stop.get_or_insert(cause);
        if !is_enable_bit {
            self.blocking_reset.get_or_insert(cause);
        }
    }
}

/// Which conditions the current state evaluates.
#[derive(Clone, Copy, Debug)]
pub(super) struct Scope {
    /// Bus state and TX drops (Enabling and every enabled state).
    pub link: bool,
    /// Everything else (Holding, Running, Stopping, Parking, Faulted).
    pub full: bool,
    /// The arm's e-stop code (also in Disabled, so a pressed button leads to the reset path).
    pub estop_button: bool,
    /// Starvation (Running only: elsewhere no reference is expected).
    pub starvation: bool,
    /// What only the policy path needs — the third-person camera and the non-real-time threads (Holding, Running,
    /// Stopping, Faulted; not Parking: parking uses neither, so a lost camera or a panicked thread must not keep
    /// the arms from parking on shutdown).
    pub policy_path: bool,
}

/// One tick's evaluation context: where events go and what was found.
pub(super) struct Ctx<'a> {
    pub t_ns: u64,
    pub events: &'a mut Events,
    pub findings: Findings,
}

impl Ctx<'_> {
    /// A condition with a one-bit latch: an event when it becomes active, a finding every tick it is.
    pub fn observe(&mut self, latch: &mut bool, active: bool, cause: Cause, action: Action, detail: Detail) {
        self.observe_inner(latch, active, cause, action, detail, false);
    }

    fn observe_inner(
        &mut self,
        latch: &mut bool,
        active: bool,
        cause: Cause,
        action: Action,
        detail: Detail,
        is_enable_bit: bool,
    ) {
        if !active {
            *latch = false;
            return;
        }
        if !*latch {
            *latch = true;
            self.events.push(Event { t_ns: self.t_ns, arm: cause.arm, reason: cause.reason, action, detail });
        }
        self.findings.add(cause, action, is_enable_bit);
    }

    /// The same with bit `bit` of `mask` as the latch (per-joint or per-bit conditions).
    fn observe_bit(&mut self, mask: &mut u8, bit: usize, active: bool, cause: Cause, action: Action, detail: Detail) {
        self.observe_bit_inner(mask, bit, active, cause, action, detail, false);
    }

    #[allow(clippy::too_many_arguments)] // a private helper; a struct for its arguments would only rename them
    fn observe_bit_inner(
        &mut self,
        mask: &mut u8,
        bit: usize,
        active: bool,
        cause: Cause,
        action: Action,
        detail: Detail,
        is_enable_bit: bool,
    ) {
        let mut latch = *mask & (1 << bit) != 0;
        self.observe_inner(&mut latch, active, cause, action, detail, is_enable_bit);
        if latch {
            *mask |= 1 << bit;
        } else {
            *mask &= !(1 << bit);
        }
    }
}

/// Event latches of one arm.
#[derive(Clone, Copy, Debug, Default)]
struct Latches {
    bus_passive: bool,
    bus_off: bool,
    tx: bool,
    stale: bool,
    lost: bool,
    tracking: u8,
    frozen: bool,
    drift: u8,
    suspect: u8,
    control_mode: bool,
    /// The arm status code last reported (codes change without clearing in between).
    arm_status: Option<u8>,
    angle_bits: u8,
    comm_bits: u8,
    driver: [u8; JOINT_COUNT],
    gripper: u8,
    distance: bool,
    sanity: bool,
}

/// History and latches of one arm's watchdogs.
#[derive(Clone, Copy, Debug)]
pub(super) struct ArmWatch {
    prev_q_bits: Option<[u64; JOINT_COUNT]>,
    /// When the measured joints last changed (any bit of any joint).
    last_change_ns: u64,
    /// When |q̇_cmd|∞ last rose above the frozen check's speed (None while below).
    moving_since_ns: Option<u64>,
    frozen_elapsed_ns: u64,
    /// Per joint, since when the current has been high while the command is still.
    current_high_since_ns: [Option<u64>; JOINT_COUNT],
    prev_tx_total: Option<u64>,
    /// Times of the most recent TX drops: a ring of `tx_drop_limit_per_s + 1` entries.
    drops_ns: [u64; TX_RING],
    drop_next: usize,
    drop_len: usize,
    last_drop_ns: Option<u64>,
    latches: Latches,
}

impl ArmWatch {
    pub const fn new() -> Self {
        Self {
            prev_q_bits: None,
            last_change_ns: 0,
            moving_since_ns: None,
            frozen_elapsed_ns: 0,
            current_high_since_ns: [None; JOINT_COUNT],
            prev_tx_total: None,
            drops_ns: [0; TX_RING],
            drop_next: 0,
            drop_len: 0,
            last_drop_ns: None,
            latches: Latches {
                bus_passive: false,
                bus_off: false,
                tx: false,
                stale: false,
                lost: false,
                tracking: 0,
                frozen: false,
                drift: 0,
                suspect: 0,
                control_mode: false,
                arm_status: None,
                angle_bits: 0,
                comm_bits: 0,
                driver: [0; JOINT_COUNT],
                gripper: 0,
                distance: false,
                sanity: false,
            },
        }
    }

    /// Advances the trackers; runs every tick in every state so their timings are right when a state starts
    /// evaluating them.
    pub fn track(&mut self, t_ns: u64, a: &ArmInput, c: &SupervisorConfig) {
        // Frozen feedback: time since the later of "the values last changed" and "the command started moving".
        let bits = a.q_meas_rad.map(f64::to_bits);
        let unchanged = self.prev_q_bits == Some(bits);
        if !unchanged {
            self.last_change_ns = t_ns;
        }
        self.prev_q_bits = Some(bits);
        let cmd_speed = max_abs(&a.qd_cmd_rad_s);
        if cmd_speed > c.frozen_min_cmd_speed_rad_s {
            self.moving_since_ns.get_or_insert(t_ns);
        } else {
            self.moving_since_ns = None;
        }
        self.frozen_elapsed_ns = match self.moving_since_ns {
            Some(moving) if unchanged => t_ns.saturating_sub(self.last_change_ns.max(moving)),
            _ => 0,
        };

        // Drift suspicion: a high current while the command is still (a link pushed away from where the encoder
        // says it is makes the motor work).
        let still = cmd_speed < c.still_cmd_speed_rad_s;
        for j in 0..JOINT_COUNT {
            let high = a.current_a[j].abs() > c.holding_current_a[j];
            if high && still {
                self.current_high_since_ns[j].get_or_insert(t_ns);
            } else {
                self.current_high_since_ns[j] = None;
            }
        }

        // TX drops: difference the cumulative counter (a counter that went backwards was reset: rebase).
        let total = a.tx_dropped_total;
        let new = match self.prev_tx_total {
            Some(prev) if total >= prev => total - prev,
            _ => 0,
        };
        self.prev_tx_total = Some(total);
        let cap = c.tx_drop_limit_per_s as usize + 1;
        for _ in 0..new.min(cap as u64) {
            self.drops_ns[self.drop_next] = t_ns;
            self.drop_next = (self.drop_next + 1) % cap;
            self.drop_len = (self.drop_len + 1).min(cap);
        }
        if new > 0 {
            self.last_drop_ns = Some(t_ns);
        }
    }

    /// More than `tx_drop_limit_per_s` drops within the last second: the ring is full and its oldest entry
    /// (the limit+1-th most recent drop) is inside the window.
    fn tx_over_limit(&self, t_ns: u64, c: &SupervisorConfig) -> bool {
        let cap = c.tx_drop_limit_per_s as usize + 1;
        let oldest = if self.drop_len == cap { self.drop_next } else { 0 };
        self.drop_len == cap && t_ns.saturating_sub(self.drops_ns[oldest]) < TX_WINDOW_NS
    }

    /// TX is healthy for the feedback-loss e-stop: the bus sends and nothing was dropped in the last second.
    fn tx_healthy(&self, t_ns: u64, a: &ArmInput) -> bool {
        a.bus.can_send() && self.last_drop_ns.is_none_or(|d| t_ns.saturating_sub(d) >= TX_WINDOW_NS)
    }

    /// Evaluates one arm's conditions in `scope`, pushing events and findings into `ctx`.
    pub fn evaluate(&mut self, ctx: &mut Ctx<'_>, index: usize, a: &ArmInput, scope: Scope, s: &Settings<'_>) {
        let (c, th, profile) = (s.config, s.thresholds, s.profile);
        let arm = ArmTag::follower(index);
        let cause = |reason| Cause { arm, reason };
        let t = ctx.t_ns;
        let tx_over = self.tx_over_limit(t, c);
        let tx_healthy = self.tx_healthy(t, a);
        let frozen_elapsed_ns = self.frozen_elapsed_ns;
        let current_high_since_ns = self.current_high_since_ns;
        let l = &mut self.latches;

        // The link: nothing else matters if frames cannot reach the arm.
        let bus = Detail::Bus { state: a.bus };
        ctx.observe(
            &mut l.bus_passive,
            scope.link && a.bus == BusHealth::ErrorPassive,
            cause(Reason::BusErrorPassive),
            Action::Warn,
            bus,
        );
        ctx.observe(&mut l.bus_off, scope.link && !a.bus.can_send(), cause(Reason::BusOff), Action::Fault, bus);
        ctx.observe(
            &mut l.tx,
            scope.link && tx_over,
            cause(Reason::TxDropped),
            Action::Fault,
            Detail::Count { count: c.tx_drop_limit_per_s + 1, limit: c.tx_drop_limit_per_s },
        );

        // Feedback age. Lost → Faulted, or the firmware e-stop when configured and TX can deliver it.
        let age = a.joint_feedback_age_ns.unwrap_or(u64::MAX);
        let (stale, lost) = (age > th.stale_ns, age > th.lost_ns);
        let lost_action = if c.estop_on_feedback_loss && tx_healthy { Action::Estop } else { Action::Fault };
        ctx.observe(
            &mut l.lost,
            scope.full && lost,
            cause(Reason::FeedbackLost),
            lost_action,
            Detail::Age { age_ns: a.joint_feedback_age_ns, limit_ns: th.lost_ns },
        );
        ctx.observe(
            &mut l.stale,
            scope.full && stale,
            cause(Reason::FeedbackStale),
            Action::ProtectiveStop,
            Detail::Age { age_ns: a.joint_feedback_age_ns, limit_ns: th.stale_ns },
        );
        // The checks below compare measured values; on stale feedback that is the staleness watchdog's job.
        let fresh = scope.full && !stale;

        for j in 0..JOINT_COUNT {
            let err = (a.q_cmd_rad[j] - a.q_meas_rad[j]).abs();
            let limit = c.track_err_base_rad + c.track_lag_s * a.qd_cmd_rad_s[j].abs();
            ctx.observe_bit(
                &mut l.tracking,
                j,
                fresh && exceeds(err, limit),
                cause(Reason::TrackingError),
                Action::Fault,
                Detail::Joint { joint: j as u8 + 1, value: err, limit },
            );
        }
        ctx.observe(
            &mut l.frozen,
            fresh && frozen_elapsed_ns > th.frozen_ns,
            cause(Reason::FrozenFeedback),
            Action::Fault,
            Detail::Frozen { elapsed_ns: frozen_elapsed_ns },
        );

        let motor_fresh = fresh && a.motor_feedback_age_ns.is_some_and(|m| m <= th.stale_ns);
        for j in 0..JOINT_COUNT {
            let (active, value) = match profile {
                Some(p) => {
                    let d = (a.q_meas_rad[j] - a.motor_position_rad[j] - p.joint_minus_motor_rad[j]).abs();
                    (motor_fresh && exceeds(d, c.silent_drift_rad), d)
                }
                None => (false, 0.0),
            };
            ctx.observe_bit(
                &mut l.drift,
                j,
                active,
                cause(Reason::SilentDrift),
                Action::ProtectiveStop,
                Detail::Joint { joint: j as u8 + 1, value, limit: c.silent_drift_rad },
            );
            let suspect = motor_fresh
                && current_high_since_ns[j].is_some_and(|since| t.saturating_sub(since) > th.drift_suspect_ns);
            ctx.observe_bit(
                &mut l.suspect,
                j,
                suspect,
                cause(Reason::SilentDriftSuspected),
                Action::ProtectiveStop,
                Detail::Joint { joint: j as u8 + 1, value: a.current_a[j].abs(), limit: c.holding_current_a[j] },
            );
        }

        // 0x2A1.
        ctx.observe(
            &mut l.control_mode,
            scope.full && a.control_mode != CONTROL_MODE_CAN_COMMAND,
            cause(Reason::FirmwareStatus),
            CONTROL_MODE_ACTION,
            Detail::ControlMode { mode: a.control_mode },
        );
        let rule = arm_status_rule(a.arm_status);
        let in_scope = scope.full || (scope.estop_button && a.arm_status == 0x01);
        match rule.action {
            Some(action) if in_scope => {
                if l.arm_status != Some(a.arm_status) {
                    l.arm_status = Some(a.arm_status);
                    ctx.events.push(Event {
                        t_ns: t,
                        arm,
                        reason: rule.reason(),
                        action,
                        detail: Detail::ArmStatus { code: a.arm_status },
                    });
                }
                ctx.findings.add(cause(rule.reason()), action, false);
            }
            _ => l.arm_status = None,
        }
        for j in 0..JOINT_COUNT {
            let joint = j as u8 + 1;
            let angle = a.angle_limit_bits & (1 << j) != 0;
            ctx.observe_bit(
                &mut l.angle_bits,
                j,
                scope.full && angle,
                cause(Reason::FirmwareStatus),
                ANGLE_LIMIT_BIT_ACTION,
                Detail::JointBit { joint, bit: 0, set: true },
            );
            let comm = a.comm_error_bits & (1 << j) != 0;
            ctx.observe_bit(
                &mut l.comm_bits,
                j,
                scope.full && comm,
                cause(Reason::FirmwareStatus),
                COMM_ERROR_BIT_ACTION,
                Detail::JointBit { joint, bit: 1, set: true },
            );
        }

        // 0x261–0x266 byte 5 and 0x2A8 byte 6.
        for j in 0..JOINT_COUNT {
            let status = a.driver_status[j];
            for rule in &DRIVER_STATUS_RULES {
                let Some(action) = rule.action else { continue };
                ctx.observe_bit_inner(
                    &mut l.driver[j],
                    usize::from(rule.bit),
                    scope.full && rule.fires(status),
                    cause(Reason::DriverFault),
                    action,
                    Detail::JointBit { joint: j as u8 + 1, bit: rule.bit, set: rule.acts_when_set },
                    !rule.acts_when_set,
                );
            }
        }
        for rule in &GRIPPER_STATUS_RULES {
            let Some(action) = rule.action else { continue };
            ctx.observe_bit(
                &mut l.gripper,
                usize::from(rule.bit),
                scope.full && rule.fires(a.gripper_status),
                cause(Reason::GripperFault),
                action,
                Detail::GripperBit { bit: rule.bit, set: rule.acts_when_set },
            );
        }

        // Flags the daemon computed this tick.
        ctx.observe(
            &mut l.distance,
            scope.full && a.measured_distance_violation,
            cause(Reason::MeasuredDistance),
            Action::ProtectiveStop,
            Detail::None,
        );
        ctx.observe(
            &mut l.sanity,
            scope.full && a.sanity_rejected,
            cause(Reason::SanityReject),
            Action::ProtectiveStop,
            Detail::None,
        );
    }
}

/// `value > limit`, and also true when either is NaN: a measurement that is not a number never passes a check.
pub(super) fn exceeds(value: f64, limit: f64) -> bool {
    !matches!(value.partial_cmp(&limit), Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal))
}

/// |v|∞ (NaN counts as large, so a non-finite command never reads as still).
pub(super) fn max_abs(v: &[f64; JOINT_COUNT]) -> f64 {
    v.iter().fold(0.0, |m: f64, x| if x.is_nan() { f64::INFINITY } else { m.max(x.abs()) })
}

/// Whether every joint of this arm reports its driver enabled (0x261–0x266 byte 5 bit 6).
pub(super) fn all_joints_enabled(a: &ArmInput) -> bool {
    a.driver_status.iter().all(|s| s & 0x40 != 0)
}

/// Whether any joint of this arm reports its driver enabled.
pub(super) fn any_joint_enabled(a: &ArmInput) -> bool {
    a.driver_status.iter().any(|s| s & 0x40 != 0)
}
