//! Fault injection: what can go wrong, when, on which arm and joint, and how each fault reaches the frames.
//!
//! A [`FaultSchedule`] holds the scenario's `[[fault]]` entries (SPEC sections 7 and 9). Each
//! simulation step the world asks it for the faults active now and applies them: arm faults change
//! what the firmware model reports ([`ArmFaults`]), bus faults act on frames through hooks on both
//! endpoints of a bus ([`BusFaultCell`], shared lock-free with the hooks), and daemon-side faults
//! (cameras, tick overruns, solver failures, panics) are handed to the daemon ([`DaemonFaults`]).

use core::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use hvla_drivers::bus::{Delivery, FrameHook};
use hvla_drivers::protocol::Frame;
use hvla_drivers::time::MonoTime;
use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use serde::Deserialize;

/// The arms and leaders of the world, as scenario files name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum ArmName {
    Left,
    Right,
    LeftLeader,
    RightLeader,
}

impl ArmName {
    pub const ALL: [ArmName; 4] = [ArmName::Left, ArmName::Right, ArmName::LeftLeader, ArmName::RightLeader];

    pub fn as_str(self) -> &'static str {
        match self {
            ArmName::Left => "left",
            ArmName::Right => "right",
            ArmName::LeftLeader => "left_leader",
            ArmName::RightLeader => "right_leader",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn is_leader(self) -> bool {
        matches!(self, ArmName::LeftLeader | ArmName::RightLeader)
    }
}

/// Which way a bus fault acts, seen from hvla: `rx` = frames hvla receives, `tx` = frames hvla sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    Rx,
    Tx,
    #[default]
    Both,
}

/// Every fault kind of SPEC section 7, with the unit of its `value`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// value: fraction of frames lost (0–1), per `direction`.
    FrameDropRate,
    /// value: seconds of added latency, per `direction`.
    DelayS,
    /// value: seconds of uniform random extra latency (0..value), per `direction`.
    JitterS,
    /// The arm sends nothing.
    FeedbackStop,
    /// The arm keeps sending, but its joint angles and end pose stay bit-identical.
    FeedbackFrozenValues,
    BusOff,
    BusErrorPassive,
    /// hvla's TX queue refuses frames.
    TxQueueFull,
    /// value: fraction of hvla's received frames with flipped payload bits (default 1).
    CorruptFrames,
    /// value: fraction of hvla's received frames cut to 7 bytes (default 1).
    WrongLength,
    /// `joint`: its driver drops out (enable bit 0; J2/J3 fall).
    MotorDisable,
    /// `joint`: motor over-temperature bit in 0x26x.
    TemperatureBit,
    /// `joint`: communication-error bit in 0x2A1 (status 0x05).
    CommErrorBit,
    /// value: the 0x2A1 arm_status code reported.
    ArmStatus,
    /// value: the 0x2A8 status bit (0–7) set.
    GripperStatusBit,
    /// 0x473 reports min = max = −0.1° and the firmware refuses every target.
    CorruptLimits,
    /// `joint`, value: rad the joint drifts physically while its angle feedback does not show it;
    /// `motor_pos_follows`: whether 0x25x motor position sees the drift.
    SilentDrift,
    /// value: rad added to every joint of the held firmware target (a stale target from an earlier run).
    StaleFirmwareTarget,
    /// value: Hz a leader emits at (0 = silent).
    LeaderEmitHz,
    /// value: rad a leader's joint angles jump by (`joint`, else all).
    LeaderJumpRad,
    /// The arm's e-stop button: status 0x01, joints damp.
    EstopButton,
    /// `camera`: that camera delivers no frames.
    CameraStop,
    /// value: seconds of simulated compute added to each control tick.
    TickOverrunS,
    /// The projection QP reports failure.
    SolverFail,
    /// `thread`: that thread panics.
    ThreadPanic,
}

impl FaultKind {
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::FrameDropRate => "frame_drop_rate",
            FaultKind::DelayS => "delay_s",
            FaultKind::JitterS => "jitter_s",
            FaultKind::FeedbackStop => "feedback_stop",
            FaultKind::FeedbackFrozenValues => "feedback_frozen_values",
            FaultKind::BusOff => "bus_off",
            FaultKind::BusErrorPassive => "bus_error_passive",
            FaultKind::TxQueueFull => "tx_queue_full",
            FaultKind::CorruptFrames => "corrupt_frames",
            FaultKind::WrongLength => "wrong_length",
            FaultKind::MotorDisable => "motor_disable",
            FaultKind::TemperatureBit => "temperature_bit",
            FaultKind::CommErrorBit => "comm_error_bit",
            FaultKind::ArmStatus => "arm_status",
            FaultKind::GripperStatusBit => "gripper_status_bit",
            FaultKind::CorruptLimits => "corrupt_limits",
            FaultKind::SilentDrift => "silent_drift",
            FaultKind::StaleFirmwareTarget => "stale_firmware_target",
            FaultKind::LeaderEmitHz => "leader_emit_hz",
            FaultKind::LeaderJumpRad => "leader_jump_rad",
            FaultKind::EstopButton => "estop_button",
            FaultKind::CameraStop => "camera_stop",
            FaultKind::TickOverrunS => "tick_overrun_s",
            FaultKind::SolverFail => "solver_fail",
            FaultKind::ThreadPanic => "thread_panic",
        }
    }

    fn needs_joint(self) -> bool {
        matches!(
            self,
            FaultKind::MotorDisable | FaultKind::TemperatureBit | FaultKind::CommErrorBit | FaultKind::SilentDrift
        )
    }

    fn needs_value(self) -> bool {
        matches!(
            self,
            FaultKind::FrameDropRate
                | FaultKind::DelayS
                | FaultKind::JitterS
                | FaultKind::ArmStatus
                | FaultKind::GripperStatusBit
                | FaultKind::SilentDrift
                | FaultKind::StaleFirmwareTarget
                | FaultKind::LeaderEmitHz
                | FaultKind::LeaderJumpRad
                | FaultKind::TickOverrunS
        )
    }

    fn is_daemon_side(self) -> bool {
        matches!(self, FaultKind::CameraStop | FaultKind::TickOverrunS | FaultKind::SolverFail | FaultKind::ThreadPanic)
    }

    fn has_direction(self) -> bool {
        matches!(self, FaultKind::FrameDropRate | FaultKind::DelayS | FaultKind::JitterS)
    }

    fn is_leader_only(self) -> bool {
        matches!(self, FaultKind::LeaderEmitHz | FaultKind::LeaderJumpRad)
    }
}

/// One `[[fault]]` entry of a scenario file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// When it starts, seconds of simulated time.
    pub t_s: f64,
    #[serde(default)]
    pub arm: Option<ArmName>,
    /// 1–6.
    #[serde(default)]
    pub joint: Option<u8>,
    pub kind: FaultKind,
    #[serde(default)]
    pub value: Option<f64>,
    /// How long it lasts; absent = to the end.
    #[serde(default)]
    pub duration_s: Option<f64>,
    #[serde(default)]
    pub direction: Option<Direction>,
    #[serde(default)]
    pub motor_pos_follows: Option<bool>,
    #[serde(default)]
    pub camera: Option<String>,
    #[serde(default)]
    pub thread: Option<String>,
}

/// A fault entry that cannot be run, naming the key.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultSpecError {
    pub index: usize,
    pub key: &'static str,
    pub reason: String,
}

impl fmt::Display for FaultSpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "fault {} (`[[fault]]` number {}): `{}` {}", self.index, self.index + 1, self.key, self.reason)
    }
}

impl std::error::Error for FaultSpecError {}

/// The cameras a scenario may stop.
pub const CAMERAS: [&str; 3] = ["cam_high", "cam_left_wrist", "cam_right_wrist"];

impl FaultSpec {
    /// Checks the entry; `index` is its position in the file, for the message.
    pub fn validate(&self, index: usize) -> Result<(), FaultSpecError> {
        let err = |key: &'static str, reason: String| Err(FaultSpecError { index, key, reason });
        let kind = self.kind.name();
        if !self.t_s.is_finite() || self.t_s < 0.0 {
            return err("t_s", format!("must be a time ≥ 0 s, got {}", self.t_s));
        }
        if let Some(d) = self.duration_s
            && (!d.is_finite() || d <= 0.0)
        {
            return err("duration_s", format!("must be > 0 s, got {d}"));
        }
        if self.kind.is_daemon_side() {
            if self.arm.is_some() && self.kind != FaultKind::TickOverrunS && self.kind != FaultKind::SolverFail {
                return err("arm", format!("does not apply to {kind}"));
            }
        } else if self.arm.is_none() {
            return err("arm", format!("is required for {kind} (left, right, left_leader or right_leader)"));
        }
        if let Some(arm) = self.arm
            && self.kind.is_leader_only()
            && !arm.is_leader()
        {
            return err(
                "arm",
                format!("{kind} applies to a leader (left_leader or right_leader), not {}", arm.as_str()),
            );
        }
        match (self.kind.needs_joint(), self.joint) {
            (true, None) => return err("joint", format!("is required for {kind} (1–6)")),
            (_, Some(j)) if !(1..=6).contains(&j) => return err("joint", format!("must be 1–6, got {j}")),
            (false, Some(_)) if self.kind != FaultKind::LeaderJumpRad => {
                return err("joint", format!("does not apply to {kind}"));
            }
            _ => {}
        }
        if self.kind.needs_value() && self.value.is_none() {
            return err("value", format!("is required for {kind}"));
        }
        if let Some(v) = self.value {
            if !v.is_finite() {
                return err("value", format!("must be a finite number, got {v}"));
            }
            let bad = match self.kind {
                FaultKind::FrameDropRate | FaultKind::CorruptFrames | FaultKind::WrongLength => {
                    !(0.0..=1.0).contains(&v)
                }
                FaultKind::DelayS | FaultKind::JitterS | FaultKind::TickOverrunS | FaultKind::LeaderEmitHz => v < 0.0,
                FaultKind::ArmStatus => !(0.0..=255.0).contains(&v) || v.fract() != 0.0,
                FaultKind::GripperStatusBit => !(0.0..=7.0).contains(&v) || v.fract() != 0.0,
                _ => false,
            };
            if bad {
                return err("value", format!("{v} is not a valid value for {kind}"));
            }
        }
        if self.direction.is_some() && !self.kind.has_direction() {
            return err("direction", format!("does not apply to {kind}"));
        }
        if self.motor_pos_follows.is_some() && self.kind != FaultKind::SilentDrift {
            return err("motor_pos_follows", format!("only applies to silent_drift, not {kind}"));
        }
        match (self.kind, &self.camera) {
            (FaultKind::CameraStop, None) => {
                return err("camera", format!("is required: one of {}", CAMERAS.join(", ")));
            }
            (FaultKind::CameraStop, Some(c)) if !CAMERAS.contains(&c.as_str()) => {
                return err("camera", format!("`{c}` is not one of {}", CAMERAS.join(", ")));
            }
            (k, Some(_)) if k != FaultKind::CameraStop => return err("camera", format!("does not apply to {kind}")),
            _ => {}
        }
        match (self.kind, &self.thread) {
            (FaultKind::ThreadPanic, None) => {
                return err("thread", "is required (e.g. \"policy\", \"telemetry\")".into());
            }
            (k, Some(_)) if k != FaultKind::ThreadPanic => return err("thread", format!("does not apply to {kind}")),
            _ => {}
        }
        Ok(())
    }

    fn active_at(&self, t_s: f64) -> bool {
        t_s >= self.t_s && self.duration_s.is_none_or(|d| t_s < self.t_s + d)
    }
}

/// The faults of one arm active now, as the firmware model applies them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArmFaults {
    pub feedback_stop: bool,
    pub feedback_frozen: bool,
    pub motor_disabled_bits: u8,
    pub temperature_bits: u8,
    pub comm_error_bits: u8,
    pub arm_status: Option<u8>,
    pub gripper_status_bits: u8,
    pub corrupt_limits: bool,
    pub silent_drift_rad: [f64; 6],
    pub motor_pos_follows_drift: bool,
    pub extra_current_a: [f64; 6],
    pub estop_button: bool,
    /// Set for one step when a stale-target fault starts.
    pub stale_target_offset_rad: Option<f64>,
    /// Leaders: the emission rate override and the jump added to the angles.
    pub leader_emit_hz: Option<f64>,
    pub leader_jump_rad: [f64; 6],
}

impl ArmFaults {
    pub fn motor_disabled(&self, joint_index: usize) -> bool {
        self.motor_disabled_bits & (1 << joint_index) != 0
    }
}

/// Daemon-side faults active now.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DaemonFaults {
    pub cameras_stopped: Vec<&'static str>,
    pub tick_overrun_s: f64,
    pub solver_fail: bool,
    pub threads_panicking: Vec<String>,
}

/// Bus faults active now on one bus, written by the world, read by the two hooks (lock-free).
#[derive(Debug, Default)]
pub struct BusFaultCell {
    drop_rx: AtomicU64,
    drop_tx: AtomicU64,
    delay_rx_s: AtomicU64,
    delay_tx_s: AtomicU64,
    jitter_rx_s: AtomicU64,
    jitter_tx_s: AtomicU64,
    corrupt_rate: AtomicU64,
    wrong_length_rate: AtomicU64,
    tx_queue_full: AtomicBool,
}

/// The bus faults of one bus as plain values.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BusFaults {
    pub drop_rx: f64,
    pub drop_tx: f64,
    pub delay_rx_s: f64,
    pub delay_tx_s: f64,
    pub jitter_rx_s: f64,
    pub jitter_tx_s: f64,
    pub corrupt_rate: f64,
    pub wrong_length_rate: f64,
    pub tx_queue_full: bool,
    pub bus_off: bool,
    pub error_passive: bool,
}

fn load(a: &AtomicU64) -> f64 {
    f64::from_bits(a.load(Ordering::Acquire))
}

fn store(a: &AtomicU64, v: f64) {
    a.store(v.to_bits(), Ordering::Release);
}

impl BusFaultCell {
    pub fn set(&self, f: &BusFaults) {
        store(&self.drop_rx, f.drop_rx);
        store(&self.drop_tx, f.drop_tx);
        store(&self.delay_rx_s, f.delay_rx_s);
        store(&self.delay_tx_s, f.delay_tx_s);
        store(&self.jitter_rx_s, f.jitter_rx_s);
        store(&self.jitter_tx_s, f.jitter_tx_s);
        store(&self.corrupt_rate, f.corrupt_rate);
        store(&self.wrong_length_rate, f.wrong_length_rate);
        self.tx_queue_full.store(f.tx_queue_full, Ordering::Release);
    }
}

fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn delayed(now: MonoTime, delay_s: f64, jitter_s: f64, rng: &mut ChaCha8Rng) -> Delivery {
    let extra = if jitter_s > 0.0 { unit(rng) * jitter_s } else { 0.0 };
    let total = delay_s + extra;
    if total > 0.0 { Delivery::At(now + std::time::Duration::from_secs_f64(total)) } else { Delivery::Now }
}

/// On the mock's endpoint: the faults of frames hvla receives.
#[derive(Debug)]
pub struct MockSideHook {
    cell: Arc<BusFaultCell>,
    rng: ChaCha8Rng,
}

impl MockSideHook {
    pub fn new(cell: Arc<BusFaultCell>, seed: u64) -> MockSideHook {
        MockSideHook { cell, rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl FrameHook for MockSideHook {
    fn outgoing(&mut self, frame: &mut Frame, now: MonoTime) -> Delivery {
        let c = &self.cell;
        if unit(&mut self.rng) < load(&c.drop_rx) {
            return Delivery::Drop;
        }
        if unit(&mut self.rng) < load(&c.corrupt_rate) {
            let mut data = [0u8; 8];
            data[..frame.len()].copy_from_slice(frame.data());
            let flip = self.rng.next_u64().to_be_bytes();
            for (d, f) in data.iter_mut().zip(flip) {
                *d ^= f | 1;
            }
            if let Ok(f) = Frame::new(frame.id() as u32, &data[..frame.len()]) {
                *frame = f;
            }
        }
        if unit(&mut self.rng) < load(&c.wrong_length_rate)
            && !frame.is_empty()
            && let Ok(f) = Frame::new(frame.id() as u32, &frame.data()[..frame.len() - 1])
        {
            *frame = f;
        }
        delayed(now, load(&c.delay_rx_s), load(&c.jitter_rx_s), &mut self.rng)
    }
}

/// On hvla's endpoint: the faults of frames hvla sends.
#[derive(Debug)]
pub struct HostSideHook {
    cell: Arc<BusFaultCell>,
    rng: ChaCha8Rng,
}

impl HostSideHook {
    pub fn new(cell: Arc<BusFaultCell>, seed: u64) -> HostSideHook {
        HostSideHook { cell, rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl FrameHook for HostSideHook {
    fn outgoing(&mut self, _frame: &mut Frame, now: MonoTime) -> Delivery {
        let c = &self.cell;
        if c.tx_queue_full.load(Ordering::Acquire) {
            return Delivery::QueueFull;
        }
        if unit(&mut self.rng) < load(&c.drop_tx) {
            return Delivery::Drop;
        }
        delayed(now, load(&c.delay_tx_s), load(&c.jitter_tx_s), &mut self.rng)
    }
}

/// The scenario's faults, validated.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultSchedule {
    specs: Vec<FaultSpec>,
}

impl FaultSchedule {
    /// Validates every entry; the first bad one is reported with its key.
    pub fn new(specs: Vec<FaultSpec>) -> Result<FaultSchedule, FaultSpecError> {
        for (i, s) in specs.iter().enumerate() {
            s.validate(i)?;
        }
        Ok(FaultSchedule { specs })
    }

    pub fn specs(&self) -> &[FaultSpec] {
        &self.specs
    }

    /// The faults of `arm` active at `t_s`. `prev_t_s` is the previous step's time, for one-shot faults.
    pub fn arm_faults(&self, arm: ArmName, t_s: f64, prev_t_s: f64) -> ArmFaults {
        let mut f = ArmFaults::default();
        for s in self.specs.iter().filter(|s| s.arm == Some(arm) && s.active_at(t_s)) {
            let joint_bit = s.joint.map_or(0u8, |j| 1 << (j - 1));
            let value = s.value.unwrap_or(0.0);
            match s.kind {
                FaultKind::FeedbackStop => f.feedback_stop = true,
                FaultKind::FeedbackFrozenValues => f.feedback_frozen = true,
                FaultKind::MotorDisable => f.motor_disabled_bits |= joint_bit,
                FaultKind::TemperatureBit => f.temperature_bits |= joint_bit,
                FaultKind::CommErrorBit => f.comm_error_bits |= joint_bit,
                FaultKind::ArmStatus => f.arm_status = Some(value as u8),
                FaultKind::GripperStatusBit => f.gripper_status_bits |= 1 << (value as u8),
                FaultKind::CorruptLimits => f.corrupt_limits = true,
                FaultKind::SilentDrift => {
                    if let Some(j) = s.joint {
                        f.silent_drift_rad[j as usize - 1] += value;
                    }
                    f.motor_pos_follows_drift |= s.motor_pos_follows.unwrap_or(false);
                }
                FaultKind::StaleFirmwareTarget if prev_t_s < s.t_s => f.stale_target_offset_rad = Some(value),
                FaultKind::LeaderEmitHz => f.leader_emit_hz = Some(value),
                FaultKind::LeaderJumpRad => match s.joint {
                    Some(j) => f.leader_jump_rad[j as usize - 1] += value,
                    None => f.leader_jump_rad.iter_mut().for_each(|q| *q += value),
                },
                FaultKind::EstopButton => f.estop_button = true,
                _ => {}
            }
        }
        f
    }

    /// The bus faults on the bus of `arm` at `t_s`.
    pub fn bus_faults(&self, arm: ArmName, t_s: f64) -> BusFaults {
        let mut f = BusFaults::default();
        for s in self.specs.iter().filter(|s| s.arm == Some(arm) && s.active_at(t_s)) {
            let value = s.value.unwrap_or(1.0);
            let dir = s.direction.unwrap_or_default();
            let (rx, tx) = (dir != Direction::Tx, dir != Direction::Rx);
            match s.kind {
                FaultKind::FrameDropRate => {
                    if rx {
                        f.drop_rx = f.drop_rx.max(value);
                    }
                    if tx {
                        f.drop_tx = f.drop_tx.max(value);
                    }
                }
                FaultKind::DelayS => {
                    if rx {
                        f.delay_rx_s += value;
                    }
                    if tx {
                        f.delay_tx_s += value;
                    }
                }
                FaultKind::JitterS => {
                    if rx {
                        f.jitter_rx_s += value;
                    }
                    if tx {
                        f.jitter_tx_s += value;
                    }
                }
                FaultKind::BusOff => f.bus_off = true,
                FaultKind::BusErrorPassive => f.error_passive = true,
                FaultKind::TxQueueFull => f.tx_queue_full = true,
                FaultKind::CorruptFrames => f.corrupt_rate = f.corrupt_rate.max(value),
                FaultKind::WrongLength => f.wrong_length_rate = f.wrong_length_rate.max(value),
                _ => {}
            }
        }
        f
    }

    /// The daemon-side faults at `t_s`.
    pub fn daemon_faults(&self, t_s: f64) -> DaemonFaults {
        let mut f = DaemonFaults::default();
        for s in self.specs.iter().filter(|s| s.active_at(t_s)) {
            match s.kind {
                FaultKind::CameraStop => {
                    if let Some(c) = CAMERAS.iter().find(|c| Some(**c) == s.camera.as_deref()) {
                        f.cameras_stopped.push(c);
                    }
                }
                FaultKind::TickOverrunS => f.tick_overrun_s += s.value.unwrap_or(0.0),
                FaultKind::SolverFail => f.solver_fail = true,
                FaultKind::ThreadPanic => f.threads_panicking.extend(s.thread.clone()),
                _ => {}
            }
        }
        f
    }
}
