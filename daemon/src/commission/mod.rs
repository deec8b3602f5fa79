//! `hvla commission`'s checks of one arm, which settle the protocol document's VERIFY items into `firmware_profile.toml`.
//!
//! Order, and why: everything that only reads comes first (firmware, feedback rates, the leader's emission
//! rate, the current limits, the zero variant and the motor offsets at the measured pose). Then, only with
//! permission, the steps that write: the unit test of protocol section 2.8 writes flash (0x475 accel, then
//! 0x477 factory limits), so the current limits are recorded first, written back afterwards and read back to
//! prove it; the 0x477 byte-2 polarity switch is restored to what was seen. Without permission the units are
//! inferred from plausibility and marked `verified = false`. Motion (the J6 step and two more poses) only with
//! its own permission, at 10 % speed, from the measured pose and back to it; an arm found disabled is disabled
//! again there.
//!
//! Answers that fit none of the known hypotheses (a unit, a zero variant, a constant motor offset) are a
//! [`Refusal`] with a named reason: the daemon must not run on guesses about them.

pub mod link;
pub mod profile;

use std::fmt;
use std::time::Duration;

use hvla_drivers::arm::{
    EnableConfig, EnableSequence, FollowerFeedback, Holding, NoGate, Step, TxBatch,
    commands::{disable_all, firmware_query, gripper_command, limit_query, mode_move_j, push_joint_targets},
};
use hvla_drivers::protocol::{
    AeFlag, ControlMode, FirmwareProfile, FirmwareVersion, GripperCode, JointConfig, LimitQueryKind,
    LinkFeedbackSwitch, Message, ModeControl, MotorSelect, ParamQuerySet, SetDefaults, SetMotorLimits,
};
use hvla_drivers::time::MonoTime;
use hvla_safety::kinematics::{ArmModel, ZeroVariant};
use nalgebra::UnitQuaternion;

use link::ArmLink;
use profile::{ArmProfile, FeedbackRates, Item, Method, MoveJLag};

/// Why commissioning stopped without a profile. `reason` is a stable name; `detail` says what was seen and
/// what to do.
#[derive(Clone, Debug, PartialEq)]
pub struct Refusal {
    pub reason: &'static str,
    pub detail: String,
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "commissioning refused ({}): {}", self.reason, self.detail)
    }
}

impl std::error::Error for Refusal {}

fn refuse(reason: &'static str, detail: impl Into<String>) -> Refusal {
    Refusal { reason, detail: detail.into() }
}

/// What the operator allowed up front (`--allow-motion`, `--allow-flash-write`); a step not allowed here is
/// put to the `ask` callback of [`commission`] (a y/N prompt on a TTY), and skipped when it says no.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Permissions {
    pub motion: bool,
    pub flash_write: bool,
}

/// The limits the arm reports, as raw counts where the unit is in dispute.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawLimits {
    /// (min, max) per joint, rad (0.1° steps; the unit is undisputed).
    pub angle_rad: [(f64, f64); 6],
    /// 0x473 bytes 5–6 per joint.
    pub max_speed_raw: [f64; 6],
    /// 0x47C bytes 1–2 per joint.
    pub max_accel_raw: [f64; 6],
}

/// What a run produced besides the profile: the limits before and after (when flash was written) and a
/// human-readable log.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub profile: ArmProfile,
    /// The limits found at the start.
    pub recorded_limits: RawLimits,
    /// The limits read back after writing them back (flash steps only).
    pub restored_limits: Option<RawLimits>,
    pub lines: Vec<String>,
}

/// The documented factory max joint speed, rad/s (protocol section 2.8: raw ≈ 3000 or ≈ 300 for 3 rad/s).
pub const FACTORY_MAX_SPEED_RAD_S: f64 = 3.0;
/// The documented factory max acceleration, rad/s² (pyAgxArm#55's 286.48 °/s²).
pub const FACTORY_MAX_ACCEL_RAD_S2: f64 = 5.0;
/// What the 0x475 unit test writes, rad/s² (raw 500 at 0.01 rad/s², protocol section 2.8).
pub const ACCEL_TEST_RAD_S2: f64 = 5.0;
/// The units the sources propose for 0x473/0x474 speed and 0x47C acceleration, SI per raw count.
pub const UNIT_HYPOTHESES: [f64; 2] = [1e-3, 1e-2];
/// Values a unit must give for the current replies to be plausible: speed (rad/s), acceleration (rad/s²).
const PLAUSIBLE_SPEED_RAD_S: (f64, f64) = (0.05, 3.3);
const PLAUSIBLE_ACCEL_RAD_S2: (f64, f64) = (0.1, 10.0);
/// The supervisor's start-up tolerance for FK against the end pose (SPEC section 1).
pub const ZERO_FIT_MM: f64 = 3.0;
pub const ZERO_FIT_DEG: f64 = 0.5;
/// Offsets that differ by more than this between poses are not a constant offset, rad (motor positions come
/// in 0.001 rad steps).
pub const OFFSET_SPREAD_RAD: f64 = 3e-3;
/// The J6 step and the other poses' excursion, rad; motion speed, %.
pub const STEP_RAD: f64 = 0.05;
pub const MOTION_SPEED_PCT: u8 = 10;

const TICK: Duration = Duration::from_millis(5);
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);
const RATE_WINDOW: Duration = Duration::from_secs(1);

/// The codec with the disputed units set to 1 so that the decoded numbers are the raw counts.
fn raw_profile(version: Option<FirmwareVersion>) -> FirmwareProfile {
    FirmwareProfile {
        joint_max_speed_rad_s_per_raw: 1.0,
        motor_max_accel_rad_s2_per_raw: 1.0,
        ..version.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version)
    }
}

const MOTORS: [MotorSelect; 6] =
    [MotorSelect::J1, MotorSelect::J2, MotorSelect::J3, MotorSelect::J4, MotorSelect::J5, MotorSelect::J6];

struct Session<'a> {
    link: &'a mut dyn ArmLink,
    fb: FollowerFeedback,
    profile: FirmwareProfile,
    batch: TxBatch,
    /// Every follower frame's ID and time while a measurement window is open.
    ids: Option<Vec<(u16, MonoTime)>>,
    /// The leader's 0x155 times while a window is open.
    leader_rx: Option<Vec<MonoTime>>,
    lines: Vec<String>,
}

impl Session<'_> {
    fn drain(&mut self) {
        while let Some(rx) = self.link.follower().try_recv() {
            if let Some(log) = self.ids.as_mut() {
                log.push((rx.frame.id(), rx.rx_time));
            }
            // Undecodable frames are counted by the aggregator; 0x481–0x486 are only counted here.
            let _ = self.fb.ingest(&rx, &self.profile);
        }
        if let Some(leader) = self.link.leader() {
            while let Some(rx) = leader.try_recv() {
                if rx.frame.id() == 0x155
                    && let Some(log) = self.leader_rx.as_mut()
                {
                    log.push(rx.rx_time);
                }
            }
        }
    }

    fn pump(&mut self, d: Duration) {
        let step = Duration::from_millis(1);
        let mut waited = Duration::ZERO;
        while waited < d {
            self.link.wait(step);
            self.drain();
            waited += step;
        }
    }

    fn now(&self) -> MonoTime {
        self.link.now()
    }

    fn send_message(&mut self, message: Message) -> Result<(), Refusal> {
        // Verbatim: what is written back is exactly what the arm reported, even outside the SDK's ranges.
        let frame = message
            .encode_verbatim(&self.profile)
            .map_err(|e| refuse("encode_failed", format!("{e} (a defect of hvla commission; report it)")))?;
        self.send_frame(frame)
    }

    fn send_frame(&mut self, frame: hvla_drivers::protocol::Frame) -> Result<(), Refusal> {
        self.link.follower().send(&frame).map_err(|e| {
            refuse("bus_send_failed", format!("sending 0x{:03X}: {e:?}; check the bus (hvla can dump)", frame.id()))
        })
    }

    fn send_batch(&mut self) -> Result<(), Refusal> {
        let frames: Vec<_> = self.batch.frames().to_vec();
        self.batch.clear();
        for f in frames {
            self.send_frame(f)?;
        }
        Ok(())
    }

    fn read_firmware(&mut self) -> Result<FirmwareVersion, Refusal> {
        self.fb.firmware_stream.reset();
        let start = self.now();
        let mut last: Option<MonoTime> = None;
        loop {
            if let Some(v) = self.fb.firmware_version() {
                return Ok(v);
            }
            let now = self.now();
            if now.saturating_since(start) >= QUERY_TIMEOUT {
                return Err(refuse(
                    "no_answer",
                    "no firmware version (0x4AF) in 2 s: check that the arm is powered, in follower mode (0x470 \
                     0xFC) and on this bus",
                ));
            }
            if last.is_none_or(|t| now.saturating_since(t) >= Duration::from_millis(200)) {
                last = Some(now);
                self.fb.firmware_stream.reset();
                self.send_frame(firmware_query())?;
            }
            self.pump(TICK);
        }
    }

    fn read_limits(&mut self) -> Result<RawLimits, Refusal> {
        self.fb.motor_limits = [None; 6];
        self.fb.motor_max_accel = [None; 6];
        let start = self.now();
        let mut last: Option<MonoTime> = None;
        loop {
            if let (Some(limits), true) =
                (self.fb.firmware_limits(), self.fb.motor_max_accel.iter().all(Option::is_some))
            {
                return Ok(RawLimits {
                    angle_rad: std::array::from_fn(|j| (limits[j].min_rad, limits[j].max_rad)),
                    max_speed_raw: std::array::from_fn(|j| limits[j].max_speed_rad_s),
                    max_accel_raw: std::array::from_fn(|j| {
                        self.fb.motor_max_accel[j].map_or(f64::NAN, |a| a.value.max_accel_rad_s2)
                    }),
                });
            }
            let now = self.now();
            if now.saturating_since(start) >= QUERY_TIMEOUT {
                let missing: Vec<String> = (0..6)
                    .filter(|&j| self.fb.motor_limits[j].is_none() || self.fb.motor_max_accel[j].is_none())
                    .map(|j| format!("J{}", j + 1))
                    .collect();
                return Err(refuse(
                    "no_answer",
                    format!(
                        "no 0x473/0x47C reply of {} in 2 s to 0x472: check the bus and the arm",
                        missing.join(", ")
                    ),
                ));
            }
            if last.is_none_or(|t| now.saturating_since(t) >= Duration::from_millis(100)) {
                last = Some(now);
                for j in 0..6 {
                    if self.fb.motor_limits[j].is_none() {
                        self.send_frame(limit_query(j, LimitQueryKind::AngleAndMaxSpeed))?;
                    }
                    if self.fb.motor_max_accel[j].is_none() {
                        self.send_frame(limit_query(j, LimitQueryKind::MaxAccel))?;
                    }
                }
            }
            self.pump(TICK);
        }
    }

    /// Sends `message` and waits up to 1 s for its 0x476 acknowledgement.
    fn send_acked(&mut self, message: Message, what: &str) -> Result<(), Refusal> {
        let id_low = (message.id() & 0xFF) as i64;
        let since = self.now();
        self.send_message(message)?;
        let start = self.now();
        while self.now().saturating_since(start) < Duration::from_secs(1) {
            self.pump(TICK);
            if self.fb.last_ack.is_some_and(|a| a.t > since && a.value.acked_id_low_byte == id_low) {
                return Ok(());
            }
        }
        Err(refuse("no_ack", format!("{what}: no 0x476 acknowledgement in 1 s")))
    }

    /// Frames of `ids` seen in a `window` after waiting `settle`.
    fn count_ids(&mut self, ids: core::ops::RangeInclusive<u16>, settle: Duration, window: Duration) -> usize {
        self.pump(settle);
        self.ids = Some(Vec::new());
        self.pump(window);
        self.ids.take().unwrap_or_default().iter().filter(|(id, _)| ids.contains(id)).count()
    }
}

/// One pose's sample: the joints, the offsets, and FK against the arm's own end pose for each zero variant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseSample {
    pub q_rad: [f64; 6],
    pub joint_minus_motor_rad: [f64; 6],
    /// [urdf_original, shifted2_deg].
    pub fk_error_mm: [f64; 2],
    pub fk_error_deg: [f64; 2],
}

fn sample_pose(s: &mut Session, models: &[ArmModel; 2]) -> Result<PoseSample, Refusal> {
    s.pump(Duration::from_millis(50));
    const N: usize = 10;
    let mut acc =
        PoseSample { q_rad: [0.0; 6], joint_minus_motor_rad: [0.0; 6], fk_error_mm: [0.0; 2], fk_error_deg: [0.0; 2] };
    for _ in 0..N {
        s.pump(TICK);
        let (Some(joints), Some(pose)) = (s.fb.joint_state(), s.fb.end_pose()) else {
            return Err(refuse(
                "feedback_missing",
                "no joint angles (0x2A5–0x2A7) or end pose (0x2A2–0x2A4) from the arm",
            ));
        };
        let mut motor = [0.0; 6];
        for (j, m) in motor.iter_mut().enumerate() {
            *m = s.fb.high_speed[j]
                .ok_or_else(|| refuse("feedback_missing", format!("no motor feedback 0x{:03X}", 0x251 + j)))?
                .value
                .position_rad;
        }
        let [r, p, y] = pose.roll_pitch_yaw_rad;
        let reported_rot = UnitQuaternion::from_euler_angles(r, p, y);
        let reported_xyz = nalgebra::Vector3::from(pose.xyz_m);
        for (k, model) in models.iter().enumerate() {
            let fk = model.base_T_flange(&joints.q_rad);
            acc.fk_error_mm[k] += (fk.translation.vector - reported_xyz).norm() * 1e3 / N as f64;
            acc.fk_error_deg[k] += fk.rotation.angle_to(&reported_rot).to_degrees() / N as f64;
        }
        for j in 0..6 {
            acc.q_rad[j] += joints.q_rad[j] / N as f64;
            acc.joint_minus_motor_rad[j] += (joints.q_rad[j] - motor[j]) / N as f64;
        }
    }
    Ok(acc)
}

/// The units among [`UNIT_HYPOTHESES`] for which every joint's `raw` is within `rel_tol` of `expected`.
pub fn units_matching(raw: &[f64; 6], expected: f64, rel_tol: f64) -> Vec<f64> {
    UNIT_HYPOTHESES
        .into_iter()
        .filter(|u| raw.iter().all(|r| ((r * u) - expected).abs() <= rel_tol * expected))
        .collect()
}

/// A unit by plausibility of the current replies: the hypotheses that put every joint in `range`, and of those
/// the one nearest (by ratio) to the documented factory value. `Err` when none is plausible.
pub fn unit_by_plausibility(raw: &[f64; 6], range: (f64, f64), factory: f64) -> Result<(f64, usize), Vec<[f64; 2]>> {
    let plausible: Vec<f64> =
        UNIT_HYPOTHESES.into_iter().filter(|u| raw.iter().all(|r| (range.0..=range.1).contains(&(r * u)))).collect();
    let median = {
        let mut v = *raw;
        v.sort_by(f64::total_cmp);
        v[3]
    };
    let best = plausible.iter().copied().min_by(|a, b| {
        let da = (median * a / factory).ln().abs();
        let db = (median * b / factory).ln().abs();
        da.total_cmp(&db)
    });
    match best {
        Some(u) => Ok((u, plausible.len())),
        None => Err(UNIT_HYPOTHESES.iter().map(|u| [*u, median * u]).collect()),
    }
}

/// The step response of one joint: `samples` are (time, angle) from the first target frame on (`t0`).
pub fn step_response(
    t0: MonoTime,
    q_start: f64,
    step_rad: f64,
    speed_pct: u8,
    samples: &[(MonoTime, f64)],
) -> MoveJLag {
    let target = q_start + step_rad;
    let dir = step_rad.signum();
    let since = |t: MonoTime| t.saturating_since(t0).as_secs_f64();
    let first = |frac: f64| {
        samples.iter().find(|(_, q)| (q - q_start) * dir >= frac * step_rad.abs()).map_or(f64::NAN, |(t, _)| since(*t))
    };
    let dead_time_s = samples.iter().find(|(_, q)| ((q - q_start) * dir) > 1e-4).map_or(f64::NAN, |(t, _)| since(*t));
    let overshoot_rad = samples.iter().map(|(_, q)| ((q - target) * dir).max(0.0)).fold(0.0, f64::max);
    // The exponential tail: ln(error) against time where the error is between 0.1 and 1.5 mrad (below the
    // speed and acceleration limits' reach for any plausible lag, above a few 0.001° steps of quantization).
    let tail: Vec<(f64, f64)> = samples
        .iter()
        .map(|(t, q)| (since(*t), (target - q) * dir))
        .filter(|(_, e)| (1e-4..=1.5e-3).contains(e))
        .map(|(t, e)| (t, e.ln()))
        .collect();
    let tail_time_constant_s = if tail.len() >= 3 {
        let n = tail.len() as f64;
        let (mt, me) = (tail.iter().map(|p| p.0).sum::<f64>() / n, tail.iter().map(|p| p.1).sum::<f64>() / n);
        let cov: f64 = tail.iter().map(|(t, e)| (t - mt) * (e - me)).sum();
        let var: f64 = tail.iter().map(|(t, _)| (t - mt) * (t - mt)).sum();
        if var > 0.0 && cov < 0.0 { -var / cov } else { f64::NAN }
    } else {
        f64::NAN
    };
    MoveJLag {
        step_rad,
        speed_pct,
        dead_time_s,
        t63_s: first(0.63),
        t95_s: first(0.95),
        tail_time_constant_s,
        overshoot_rad,
    }
}

fn interior_step(q: f64, (lo, hi): (f64, f64)) -> f64 {
    if q + STEP_RAD <= hi - 0.02 {
        STEP_RAD
    } else if q - STEP_RAD >= lo + 0.02 {
        -STEP_RAD
    } else {
        0.0
    }
}

/// Streams `target` at [`MOTION_SPEED_PCT`] for `duration`; `each` sees the feedback after every tick.
fn stream(
    s: &mut Session,
    target: &[f64; 6],
    stroke_m: f64,
    duration: Duration,
    mut each: impl FnMut(&FollowerFeedback),
) -> Result<(), Refusal> {
    let start = s.now();
    while s.now().saturating_since(start) < duration {
        let profile = s.profile;
        let encode = |e: hvla_drivers::arm::CommandError| refuse("encode_failed", format!("{e}"));
        push_joint_targets(&mut s.batch, target, &profile).map_err(encode)?;
        for m in [mode_move_j(MOTION_SPEED_PCT), gripper_command(stroke_m, 1.0, GripperCode::Enable)] {
            let f = m.encode(&profile).map_err(|e| refuse("encode_failed", e.to_string()))?;
            s.batch.push(f).map_err(|_| refuse("encode_failed", "TX batch full"))?;
        }
        s.send_batch()?;
        s.pump(TICK);
        each(&s.fb);
    }
    Ok(())
}

/// Moves to `target` and waits until every joint is within 2 mrad (or `timeout`), then settles 0.3 s.
fn move_to(s: &mut Session, target: &[f64; 6], stroke_m: f64, timeout: Duration) -> Result<(), Refusal> {
    let start = s.now();
    loop {
        stream(s, target, stroke_m, Duration::from_millis(50), |_| {})?;
        let err =
            s.fb.joint_state()
                .map_or(f64::INFINITY, |j| (0..6).map(|i| (j.q_rad[i] - target[i]).abs()).fold(0.0, f64::max));
        if err < 2e-3 {
            return stream(s, target, stroke_m, Duration::from_millis(300), |_| {});
        }
        if s.now().saturating_since(start) >= timeout {
            return Err(refuse(
                "motion_not_reached",
                format!("the arm did not reach its target within {} s (error {err:.4} rad)", timeout.as_secs_f64()),
            ));
        }
    }
}

struct MotionResult {
    lag: MoveJLag,
    poses: Vec<PoseSample>,
}

fn motion(
    s: &mut Session,
    models: &[ArmModel; 2],
    limits: &RawLimits,
    was_enabled: bool,
) -> Result<MotionResult, Refusal> {
    let mut seq = EnableSequence::new(
        EnableConfig { startup_speed_pct: MOTION_SPEED_PCT, ..EnableConfig::default() },
        limits.angle_rad,
    );
    let hold: Holding = loop {
        let now = s.now();
        let profile = s.profile;
        match seq.step(now, &s.fb, &NoGate, &profile, &mut s.batch) {
            Step::Pending => {}
            Step::Done(h) => break h,
            Step::Failed(e) => {
                s.batch.clear();
                if !was_enabled {
                    // Some drivers may have come on before the failure: back to disabled, as found (at the pose it
                    // rested in while disabled, so nothing falls further).
                    s.send_frame(disable_all())?;
                    s.pump(Duration::from_millis(50));
                }
                return Err(refuse("enable_failed", format!("enabling for the motion steps: {e:?}; nothing moved")));
            }
        }
        s.send_batch()?;
        s.pump(TICK);
    };
    let p0 = hold.hold_q_rad;
    s.lines.push(format!("enabled, holding the measured pose {p0:.4?} rad at {MOTION_SPEED_PCT} %"));
    let result = (|| {
        // J6 step.
        let step = interior_step(p0[5], limits.angle_rad[5]);
        let mut target = p0;
        target[5] += step;
        let t0 = s.now();
        let mut samples: Vec<(MonoTime, f64)> = Vec::new();
        stream(s, &target, hold.gripper_stroke_m, Duration::from_millis(1500), |fb| {
            if let Some(j) = fb.joints_56
                && samples.last().is_none_or(|(t, _)| *t != j.t)
            {
                samples.push((j.t, j.value.j6_rad));
            }
        })?;
        let lag = step_response(t0, p0[5], step, MOTION_SPEED_PCT, &samples);
        s.lines.push(format!(
            "J6 step {step:+.3} rad: dead time {:.3} s, t63 {:.3} s, t95 {:.3} s, tail time constant {:.4} s",
            lag.dead_time_s, lag.t63_s, lag.t95_s, lag.tail_time_constant_s
        ));
        let mut poses = vec![sample_pose(s, models)?];
        // Every joint a step toward the inside of its limits.
        let p2: [f64; 6] = std::array::from_fn(|j| p0[j] + interior_step(p0[j], limits.angle_rad[j]));
        move_to(s, &p2, hold.gripper_stroke_m, Duration::from_secs(4))?;
        poses.push(sample_pose(s, models)?);
        Ok(MotionResult { lag, poses })
    })();
    // Back to the measured pose whatever happened, then as found.
    let back = move_to(s, &p0, hold.gripper_stroke_m, Duration::from_secs(4));
    if !was_enabled {
        s.send_frame(disable_all())?;
        let standby =
            Message::ModeControl(ModeControl { control_mode: ControlMode::Standby, ..ModeControl::default() });
        s.send_message(standby)?;
        s.pump(Duration::from_millis(100));
        s.lines.push("returned to the measured pose and disabled again, as found".to_string());
    } else {
        s.lines.push("returned to the measured pose; left enabled and holding it, as found".to_string());
    }
    back?;
    result
}

/// The flash step of protocol section 2.8: 0x475 writes a known acceleration (read back in 0x47C), 0x477
/// restores the factory limits (read back in 0x473), then the recorded limits are written back and read back.
struct FlashResult {
    after_accel_write: RawLimits,
    factory: RawLimits,
    restored: RawLimits,
}

fn flash_units(s: &mut Session, recorded: &RawLimits) -> Result<FlashResult, Refusal> {
    let accel = Message::JointConfig(JointConfig {
        motor: MotorSelect::All,
        accel_valid: AeFlag::Yes,
        max_accel_rad_s2: Some(ACCEL_TEST_RAD_S2),
        ..Default::default()
    });
    let first = (|| {
        s.send_acked(accel, "0x475 max acceleration")?;
        let after_accel_write = s.read_limits()?;
        let defaults =
            Message::ParamQuerySet(ParamQuerySet { set_defaults: SetDefaults::AllJointLimits, ..Default::default() });
        s.send_acked(defaults, "0x477 factory limits")?;
        let factory = s.read_limits()?;
        Ok((after_accel_write, factory))
    })();
    // Whatever happened above, the recorded values go back.
    let current = s.read_limits().unwrap_or(*recorded);
    let accel_unit = first.as_ref().ok().and_then(|(a, _)| {
        let u = units_matching(&a.max_accel_raw, ACCEL_TEST_RAD_S2, 0.05);
        (u.len() == 1).then(|| u[0])
    });
    restore(s, recorded, &current, accel_unit)?;
    let restored = s.read_limits()?;
    check_restored(recorded, &restored, accel_unit)?;
    s.lines.push("limits written back and read back equal to the recorded ones".to_string());
    let (after_accel_write, factory) = first?;
    Ok(FlashResult { after_accel_write, factory, restored })
}

fn restore(s: &mut Session, recorded: &RawLimits, current: &RawLimits, accel_unit: Option<f64>) -> Result<(), Refusal> {
    for j in 0..6 {
        // Only what differs is written (0x7FFF = "do not change" for the rest): fewer flash writes, and values that
        // already agree stay exactly as the firmware holds them.
        let ((min, max), (cur_min, cur_max)) = (recorded.angle_rad[j], current.angle_rad[j]);
        let differs = |a: f64, b: f64| (a - b).abs() > 0.05f64.to_radians();
        let m = SetMotorLimits {
            motor: MOTORS[j],
            max_angle_rad: differs(max, cur_max).then_some(max),
            min_angle_rad: differs(min, cur_min).then_some(min),
            max_speed_rad_s: (recorded.max_speed_raw[j] != current.max_speed_raw[j])
                .then_some(recorded.max_speed_raw[j]),
            ..Default::default()
        };
        if m.max_angle_rad.is_some() || m.min_angle_rad.is_some() || m.max_speed_rad_s.is_some() {
            s.send_acked(Message::SetMotorLimits(m), &format!("0x474 writing back J{}'s limits", j + 1))?;
        }
        if recorded.max_accel_raw[j] != current.max_accel_raw[j] {
            let Some(unit) = accel_unit else {
                return Err(refuse(
                    "limits_not_restored",
                    format!(
                        "J{}'s max acceleration was raw {} before and is raw {} now, and its unit is unknown, so it \
                         cannot be written back through 0x475 (0.01 rad/s²): set it by hand",
                        j + 1,
                        recorded.max_accel_raw[j],
                        current.max_accel_raw[j]
                    ),
                ));
            };
            let m = Message::JointConfig(JointConfig {
                motor: MOTORS[j],
                accel_valid: AeFlag::Yes,
                max_accel_rad_s2: Some(recorded.max_accel_raw[j] * unit),
                ..Default::default()
            });
            s.send_acked(m, &format!("0x475 writing back J{}'s max acceleration", j + 1))?;
        }
    }
    Ok(())
}

fn check_restored(recorded: &RawLimits, now: &RawLimits, accel_unit: Option<f64>) -> Result<(), Refusal> {
    let mut wrong = Vec::new();
    for j in 0..6 {
        let (a, b) = (recorded.angle_rad[j], now.angle_rad[j]);
        // 0.1° steps: equal to half a step.
        if (a.0 - b.0).abs() > 0.05f64.to_radians() || (a.1 - b.1).abs() > 0.05f64.to_radians() {
            wrong.push(format!("J{} angle limits {:?} rad, now {:?}", j + 1, a, b));
        }
        if recorded.max_speed_raw[j] != now.max_speed_raw[j] {
            wrong.push(format!("J{} max speed raw {}, now {}", j + 1, recorded.max_speed_raw[j], now.max_speed_raw[j]));
        }
        // 0x475 writes in 0.01 rad/s²: equal to half of that.
        let accel_tol = accel_unit.map_or(0.0, |u| 0.005 / u);
        if (recorded.max_accel_raw[j] - now.max_accel_raw[j]).abs() > accel_tol {
            wrong.push(format!("J{} max accel raw {}, now {}", j + 1, recorded.max_accel_raw[j], now.max_accel_raw[j]));
        }
    }
    if wrong.is_empty() {
        Ok(())
    } else {
        Err(refuse(
            "limits_not_restored",
            format!(
                "the limits read back differ from the recorded ones: {}; write these back by hand",
                wrong.join("; ")
            ),
        ))
    }
}

fn raws(v: &[f64; 6]) -> Vec<f64> {
    v.to_vec()
}

fn unit_name(u: f64) -> String {
    format!("{u}")
}

/// Settles the speed and acceleration units from the flash step (verified) or from plausibility (not).
fn decide_units(
    flash: Option<&FlashResult>,
    recorded: &RawLimits,
    lines: &mut Vec<String>,
) -> Result<(Item<f64>, Item<f64>), Refusal> {
    let Some(f) = flash else {
        let speed = match unit_by_plausibility(&recorded.max_speed_raw, PLAUSIBLE_SPEED_RAD_S, FACTORY_MAX_SPEED_RAD_S) {
            Ok((u, n)) => Item::unverified(
                Some(u),
                Method::Plausibility,
                if n == 1 {
                    format!("only {} rad/s per raw puts the current 0x473 speeds in {PLAUSIBLE_SPEED_RAD_S:?} rad/s; \
                             --allow-flash-write (factory limits, written back) would verify it", unit_name(u))
                } else {
                    format!("both units are plausible; {} rad/s per raw is nearer the documented factory {FACTORY_MAX_SPEED_RAD_S} \
                             rad/s; --allow-flash-write would verify it", unit_name(u))
                },
            ),
            Err(c) => return Err(refuse("speed_unit_unknown", format!(
                "the 0x473 max speeds (raw {:?}) are implausible in every unit: (unit, median rad/s) = {c:?}",
                recorded.max_speed_raw))),
        }
        .with("current_raw", raws(&recorded.max_speed_raw));
        let accel = match unit_by_plausibility(&recorded.max_accel_raw, PLAUSIBLE_ACCEL_RAD_S2, FACTORY_MAX_ACCEL_RAD_S2) {
            Ok((u, n)) => Item::unverified(
                Some(u),
                Method::Plausibility,
                if n == 1 {
                    format!("only {} rad/s² per raw puts the current 0x47C accelerations in {PLAUSIBLE_ACCEL_RAD_S2:?} rad/s²; \
                             --allow-flash-write (write 5 rad/s² by 0x475, read back, restore) would verify it", unit_name(u))
                } else {
                    format!("both units are plausible; {} rad/s² per raw is nearer the documented factory \
                             {FACTORY_MAX_ACCEL_RAD_S2} rad/s²; --allow-flash-write would verify it", unit_name(u))
                },
            ),
            Err(c) => return Err(refuse("accel_unit_unknown", format!(
                "the 0x47C max accelerations (raw {:?}) are implausible in every unit: (unit, median rad/s²) = {c:?}",
                recorded.max_accel_raw))),
        }
        .with("current_raw", raws(&recorded.max_accel_raw));
        lines.push("units inferred from plausibility only (no flash write allowed): verified = false".to_string());
        return Ok((speed, accel));
    };
    let speed_units = units_matching(&f.factory.max_speed_raw, FACTORY_MAX_SPEED_RAD_S, 0.1);
    let accel_units = units_matching(&f.after_accel_write.max_accel_raw, ACCEL_TEST_RAD_S2, 0.05);
    let [speed_u] = speed_units[..] else {
        return Err(refuse(
            "speed_unit_unknown",
            format!(
                "after 0x477 factory limits the 0x473 max speeds are raw {:?}, which fit {} of the units {UNIT_HYPOTHESES:?} \
             rad/s per raw for the documented {FACTORY_MAX_SPEED_RAD_S} rad/s; this firmware needs a new hypothesis \
             (the recorded limits were written back)",
                f.factory.max_speed_raw,
                speed_units.len()
            ),
        ));
    };
    let [accel_u] = accel_units[..] else {
        return Err(refuse(
            "accel_unit_unknown",
            format!(
                "after writing {ACCEL_TEST_RAD_S2} rad/s² by 0x475 the 0x47C replies are raw {:?}, which fit {} of the units \
             {UNIT_HYPOTHESES:?} rad/s² per raw; this firmware needs a new hypothesis (the recorded limits were written \
             back)",
                f.after_accel_write.max_accel_raw,
                accel_units.len()
            ),
        ));
    };
    let speed = Item::verified(speed_u, Method::FactoryDefaults)
        .with("current_raw", raws(&recorded.max_speed_raw))
        .with("factory_raw", raws(&f.factory.max_speed_raw))
        .with("documented_factory_rad_s", [FACTORY_MAX_SPEED_RAD_S])
        .with("restored_raw", raws(&f.restored.max_speed_raw));
    let accel = Item::verified(accel_u, Method::WriteAndReadBack)
        .with("current_raw", raws(&recorded.max_accel_raw))
        .with("written_0x475_rad_s2", [ACCEL_TEST_RAD_S2])
        .with("read_back_raw", raws(&f.after_accel_write.max_accel_raw))
        .with("factory_raw", raws(&f.factory.max_accel_raw))
        .with("restored_raw", raws(&f.restored.max_accel_raw));
    lines.push(format!("units verified: max speed {speed_u} rad/s per raw, max accel {accel_u} rad/s² per raw"));
    Ok((speed, accel))
}

fn rate_hz(times: &[MonoTime]) -> f64 {
    match (times.first(), times.last()) {
        (Some(a), Some(b)) if times.len() >= 2 && b > a => {
            (times.len() - 1) as f64 / b.saturating_since(*a).as_secs_f64()
        }
        _ => 0.0,
    }
}

fn measure_rates(s: &mut Session, leader_given: bool) -> Result<(Item<FeedbackRates>, Item<f64>), Refusal> {
    s.ids = Some(Vec::new());
    s.leader_rx = leader_given.then(Vec::new);
    s.pump(RATE_WINDOW);
    let log = s.ids.take().unwrap_or_default();
    let leader = s.leader_rx.take();
    let rates = |ids: core::ops::RangeInclusive<u16>| -> Vec<f64> {
        ids.map(|id| rate_hz(&log.iter().filter(|(i, _)| *i == id).map(|(_, t)| *t).collect::<Vec<_>>())).collect()
    };
    let (arm, high, low) = (rates(0x2A1..=0x2A8), rates(0x251..=0x256), rates(0x261..=0x266));
    let mut missing = Vec::new();
    for (base, r) in [(0x2A1u16, &arm), (0x251, &high), (0x261, &low)] {
        for (k, v) in r.iter().enumerate() {
            if *v <= 0.0 {
                missing.push(format!("0x{:03X}", base + k as u16));
            }
        }
    }
    if !missing.is_empty() {
        return Err(refuse(
            "feedback_missing",
            format!(
                "no periodic {} in {} s: the arm's feedback is incomplete (a leader-mode arm sends none; check 0x470)",
                missing.join(", "),
                RATE_WINDOW.as_secs_f64()
            ),
        ));
    }
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let value = FeedbackRates { arm_hz: min(&arm), motor_high_speed_hz: min(&high), motor_low_speed_hz: min(&low) };
    let off = |v: f64, e: f64| (v / e - 1.0).abs() > 0.05;
    let reason = if off(value.arm_hz, 200.0)
        || off(value.motor_high_speed_hz, 200.0)
        || off(value.motor_low_speed_hz, 40.0)
    {
        "differs from the protocol's working assumption 200 / 200 / 40 Hz by more than 5 %: the staleness limits were \
         chosen for that"
            .to_string()
    } else {
        String::new()
    };
    let mut rates_item = Item::verified(value, Method::Measured)
        .with("rate_hz_0x2A1_to_0x2A8", arm)
        .with("rate_hz_0x251_to_0x256", high)
        .with("rate_hz_0x261_to_0x266", low)
        .with("window_s", [RATE_WINDOW.as_secs_f64()]);
    rates_item.reason = reason;
    s.lines.push(format!(
        "feedback rates: 0x2A1–0x2A8 {:.1} Hz, 0x251–0x256 {:.1} Hz, 0x261–0x266 {:.1} Hz",
        value.arm_hz, value.motor_high_speed_hz, value.motor_low_speed_hz
    ));
    let leader_item = match leader {
        None => Item::unverified(
            None,
            Method::NotMeasured,
            "no leader bus given (--leader-bus, or the config's buses.<arm>_leader)",
        ),
        Some(t) if t.len() >= 2 => {
            let hz = rate_hz(&t);
            s.lines.push(format!("leader emission (0x155): {hz:.1} Hz"));
            Item::verified(hz, Method::Measured).with("frames", [t.len() as f64])
        }
        Some(t) => Item::unverified(
            None,
            Method::Measured,
            format!(
                "{} leader 0x155 frames in {} s: is the leader in teach-input mode (0x470 0xFA) and on this bus?",
                t.len(),
                RATE_WINDOW.as_secs_f64()
            ),
        ),
    };
    Ok((rates_item, leader_item))
}

/// Switches 0x481–0x486 with 0x477 byte 2 both ways, watches, and restores what was seen.
fn link_feedback_polarity(s: &mut Session) -> Result<Item<u8>, Refusal> {
    let settle = Duration::from_millis(100);
    let window = Duration::from_millis(300);
    let initial = s.count_ids(0x481..=0x486, Duration::ZERO, window);
    let switch = |s: &mut Session, v: LinkFeedbackSwitch| {
        s.send_message(Message::ParamQuerySet(ParamQuerySet { link_feedback: v, ..Default::default() }))
    };
    switch(s, LinkFeedbackSwitch::Off)?;
    let after_02 = s.count_ids(0x481..=0x486, settle, window);
    switch(s, LinkFeedbackSwitch::On)?;
    let after_01 = s.count_ids(0x481..=0x486, settle, window);
    let on_code = match (after_01 > 0, after_02 > 0) {
        (true, false) => Some(0x01u8),
        (false, true) => Some(0x02u8),
        _ => None,
    };
    // Restore: on if it was on, off if it was off.
    let restore = match (on_code, initial > 0) {
        (Some(c), true) => Some(c),
        (Some(0x01), false) => Some(0x02),
        (Some(_), false) => Some(0x01),
        (None, _) => None,
    };
    let mut restored = None;
    if let Some(code) = restore {
        switch(s, if code == 0x01 { LinkFeedbackSwitch::On } else { LinkFeedbackSwitch::Off })?;
        restored = Some(s.count_ids(0x481..=0x486, settle, window));
    }
    let counts = [initial as f64, after_02 as f64, after_01 as f64, restored.map_or(f64::NAN, |c| c as f64)];
    let item = match on_code {
        Some(code) => {
            if restored.is_some_and(|c| (c > 0) != (initial > 0)) {
                return Err(refuse(
                    "link_feedback_not_restored",
                    format!(
                        "0x481–0x486 were {} before and are {} now: send 0x477 byte 2 = 0x{code:02X} to switch them on, the \
                     other code off",
                        if initial > 0 { "on" } else { "off" },
                        if initial > 0 { "off" } else { "on" }
                    ),
                ));
            }
            s.lines.push(format!("0x477 byte 2 = 0x{code:02X} switches 0x481–0x486 on (restored as found)"));
            Item::verified(code, Method::SwitchAndWatch)
        }
        None => Item::unverified(
            Some(0x01),
            Method::SourcesMajority,
            format!(
                "0x481–0x486 did not follow 0x477 byte 2 (frames after 0x02: {after_02}, after 0x01: {after_01}): this firmware \
             may not send them at all; the value is the sources' majority"
            ),
        ),
    };
    Ok(item.with("frames_initial_after_02_after_01_restored", counts).with("window_s", [window.as_secs_f64()]))
}

fn is_enabled(fb: &FollowerFeedback) -> bool {
    fb.low_speed.iter().all(|l| l.is_some_and(|l| l.value.status.0 & 0x40 != 0))
}

/// Commissions the arm on `link`. `models`: the arm model with [`ZeroVariant::UrdfOriginal`] and with
/// [`ZeroVariant::Shifted2Deg`]. `ask` is put each step `permissions` does not already allow (its text says
/// what will happen and what was recorded); `false` skips the step.
pub fn commission(
    link: &mut dyn ArmLink,
    bus_name: &str,
    leader_given: bool,
    models: &[ArmModel; 2],
    permissions: Permissions,
    ask: &mut dyn FnMut(&str) -> bool,
) -> Result<Report, Refusal> {
    let mut s = Session {
        link,
        fb: FollowerFeedback::default(),
        profile: raw_profile(None),
        batch: TxBatch::new(),
        ids: None,
        leader_rx: None,
        lines: Vec::new(),
    };
    s.pump(Duration::from_millis(200));
    if s.fb.joint_state().is_none() {
        return Err(refuse(
            "no_feedback",
            format!(
                "no joint feedback on {bus_name} in 0.2 s: check that the arm is powered and in follower mode (0x470 0xFC)"
            ),
        ));
    }
    let firmware = s.read_firmware()?;
    s.profile = raw_profile(Some(firmware));
    s.lines.push(format!("firmware {firmware}"));
    let (rates, leader) = measure_rates(&mut s, leader_given)?;
    let recorded = s.read_limits()?;
    let was_enabled = is_enabled(&s.fb);
    let mut poses = vec![sample_pose(&mut s, models)?];

    let describe = |l: &RawLimits| {
        format!(
            "angle limits (rad) {:.4?}, max speed raw {:?}, max accel raw {:?}",
            l.angle_rad, l.max_speed_raw, l.max_accel_raw
        )
    };
    let flash_ok = permissions.flash_write
        || ask(&format!(
            "The unit check writes flash: 0x475 sets every joint's max acceleration to 5 rad/s², 0x477 restores the \
             factory limits; then the recorded values are written back and read back. Recorded: {}. Also switches \
             0x481–0x486 with 0x477 byte 2 and restores it. Allow?",
            describe(&recorded)
        ));
    let mut restored_limits = None;
    let (flash, polarity) = if flash_ok {
        let f = flash_units(&mut s, &recorded)?;
        restored_limits = Some(f.restored);
        (Some(f), link_feedback_polarity(&mut s)?)
    } else {
        let p = Item::unverified(
            Some(0x01),
            Method::SourcesMajority,
            "not switched (no --allow-flash-write): 0x01 = on is the majority of the sources (R-proto, CHANGELOG-V2, pyAgxArm)",
        );
        (None, p)
    };
    let (speed_unit, accel_unit) = decide_units(flash.as_ref(), &recorded, &mut s.lines)?;

    let motion_ok = permissions.motion
        || ask(&format!(
            "The motion steps enable the arm, step J6 by {STEP_RAD} rad and every joint by {STEP_RAD} rad toward the \
             inside of its limits at {MOTION_SPEED_PCT} % speed, from the measured pose {:.4?} rad, and return there. \
             Keep clear of the arm. Allow?",
            poses[0].q_rad
        ));
    let (lag, motion_note) = if motion_ok {
        let m = motion(&mut s, models, &recorded, was_enabled)?;
        poses.extend(m.poses);
        (Item::verified(m.lag, Method::Measured), String::new())
    } else {
        (
            Item::unverified(None, Method::NotMeasured, "needs --allow-motion (a 0.05 rad J6 step at 10 % speed)"),
            "one pose only (no --allow-motion)".to_string(),
        )
    };

    // Zero variant: the one whose FK fits the arm's own end pose at every pose.
    let variants = [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg];
    let fits: Vec<ZeroVariant> = (0..2)
        .filter(|&k| poses.iter().all(|p| p.fk_error_mm[k] <= ZERO_FIT_MM && p.fk_error_deg[k] <= ZERO_FIT_DEG))
        .map(|k| variants[k])
        .collect();
    let errs = |k: usize| -> (Vec<f64>, Vec<f64>) {
        (poses.iter().map(|p| p.fk_error_mm[k]).collect(), poses.iter().map(|p| p.fk_error_deg[k]).collect())
    };
    let [zero] = fits[..] else {
        return Err(refuse(
            "zero_variant_unknown",
            format!(
                "FK of the flange fits the arm's end pose (0x2A2–0x2A4) within {ZERO_FIT_MM} mm / {ZERO_FIT_DEG}° for {} of the \
             two zero variants: urdf_original off by {:.2?} mm / {:.3?}°, shifted2_deg off by {:.2?} mm / {:.3?}° at the {} \
             pose(s); a joint may have been re-zeroed (0x475 set zero) or this firmware uses another zero",
                fits.len(),
                errs(0).0,
                errs(0).1,
                errs(1).0,
                errs(1).1,
                poses.len()
            ),
        ));
    };
    let implied =
        firmware.to_string().parse::<hvla_safety::firmware::FirmwareVersion>().ok().map(ZeroVariant::for_firmware);
    let k = if zero == ZeroVariant::UrdfOriginal { 0 } else { 1 };
    let mut zero_item = Item::verified(zero, Method::FkVsEndPose)
        .with("fk_error_mm_urdf_original", errs(0).0)
        .with("fk_error_deg_urdf_original", errs(0).1)
        .with("fk_error_mm_shifted2_deg", errs(1).0)
        .with("fk_error_deg_shifted2_deg", errs(1).1);
    if implied.is_some_and(|v| v != zero) {
        zero_item.reason = format!(
            "the firmware string {firmware} implies the other zero variant; the daemon's start-up check goes by the \
             string and will refuse this arm: set buses.firmware to a version with this zero, or re-zero J2/J3"
        );
    }
    s.lines.push(format!(
        "zero variant {zero:?}: FK vs end pose {:.2?} mm at {} pose(s)",
        poses.iter().map(|p| p.fk_error_mm[k]).collect::<Vec<_>>(),
        poses.len()
    ));

    // Motor offsets: constant across poses, or refused.
    let mut offset = [0.0; 6];
    let mut spread = [0.0f64; 6];
    for j in 0..6 {
        let v: Vec<f64> = poses.iter().map(|p| p.joint_minus_motor_rad[j]).collect();
        offset[j] = v.iter().sum::<f64>() / v.len() as f64;
        spread[j] =
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max) - v.iter().copied().fold(f64::INFINITY, f64::min);
    }
    if let Some(j) = (0..6).find(|&j| spread[j] > OFFSET_SPREAD_RAD) {
        return Err(refuse(
            "motor_offset_not_constant",
            format!(
                "J{}'s joint angle − motor position changes by {:.4} rad between poses ({:.4?}): not a constant offset (a \
             different gear ratio or a slipping joint); the silent-drift check cannot use it",
                j + 1,
                spread[j],
                poses.iter().map(|p| p.joint_minus_motor_rad[j]).collect::<Vec<_>>()
            ),
        ));
    }
    let mut offset_item = if poses.len() >= 2 {
        Item::verified(offset, Method::Measured)
    } else {
        Item::unverified(
            Some(offset),
            Method::Measured,
            format!("{motion_note}: a pose-dependent offset is not ruled out"),
        )
    };
    offset_item = offset_item.with("spread_rad", spread);
    for (i, p) in poses.iter().enumerate() {
        offset_item = offset_item
            .with(&format!("pose{i}_q_rad"), p.q_rad)
            .with(&format!("pose{i}_joint_minus_motor_rad"), p.joint_minus_motor_rad);
    }
    s.lines.push(format!("joint − motor offsets {offset:.4?} rad (spread {spread:.4?})"));

    let camera = Item::unverified(
        None,
        Method::NotMeasured,
        "needs a physical camera and a visual event (an LED or a fast joint move seen in the images); hil_mock's \
         synthetic camera renders the simulated state with no modelled latency, so a measurement against it would \
         only measure the mock",
    );
    let profile = ArmProfile {
        firmware: firmware.to_string(),
        bus: bus_name.to_string(),
        joint_max_speed_unit: speed_unit,
        motor_max_accel_unit: accel_unit,
        feedback_rates: rates,
        leader_emit_hz: leader,
        move_j_lag: lag,
        zero_variant: zero_item,
        joint_minus_motor_rad: offset_item,
        link_feedback_on_code: polarity,
        camera_latency_s: camera,
    };
    Ok(Report { profile, recorded_limits: recorded, restored_limits, lines: s.lines })
}
