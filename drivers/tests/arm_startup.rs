//! The follower driver against a scripted arm on the in-process bus: start-up that cannot move the arm.

mod common;

use std::time::Duration;

use common::scripted_arm::{PIPER_LIMITS_DECIDEG, Received, ScriptedArm};
use hvla_drivers::arm::commands::{emergency_stop, reset_drops_arm};
use hvla_drivers::arm::startup::is_motion_target;
use hvla_drivers::arm::*;
use hvla_drivers::bus::{Bus, MemBus, MemEndpoint};
use hvla_drivers::protocol::*;
use hvla_drivers::time::{Clock, MonoTime, SimClock};

const DT: Duration = Duration::from_millis(5);

struct Rig {
    clock: std::sync::Arc<SimClock>,
    host: MemEndpoint,
    arm: ScriptedArm,
    fb: FollowerFeedback,
    profile: FirmwareProfile,
}

impl Rig {
    fn new(q0: [f64; 6]) -> Rig {
        let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
        let mut eps = MemBus::endpoints("left", clock.clone(), 2, 1024);
        let arm_ep = eps.pop().unwrap();
        let host = eps.pop().unwrap();
        Rig {
            clock,
            host,
            arm: ScriptedArm::new(arm_ep, q0),
            fb: FollowerFeedback::default(),
            profile: FirmwareProfile::SDK_DEFAULT,
        }
    }

    /// One 5 ms tick: the arm runs, the host drains, then the host's frames go out.
    fn tick(&mut self, batch: &TxBatch) {
        for f in batch.frames() {
            self.host.send(f).unwrap();
        }
        self.clock.advance(DT);
        self.arm.step(self.clock.now(), DT);
        while let Some(rx) = self.host.try_recv() {
            self.fb.ingest(&rx, &self.profile).unwrap();
        }
    }

    fn queries(&mut self) -> Result<QueryResults, QueryTimeout> {
        let mut q = StartupQueries::new(QueryConfig::default());
        let mut batch = TxBatch::new();
        self.tick(&batch);
        loop {
            batch.clear();
            match q.step(self.clock.now(), &self.fb, &mut batch).unwrap() {
                Step::Pending => self.tick(&batch),
                Step::Done(r) => return Ok(r),
                Step::Failed(e) => return Err(e),
            }
        }
    }

    fn enable(
        &mut self,
        seq: &mut dyn FnMut(MonoTime, &FollowerFeedback, &mut TxBatch) -> Step<Holding, EnableError>,
    ) -> Result<Holding, EnableError> {
        let mut batch = TxBatch::new();
        for _ in 0..2000 {
            batch.clear();
            match seq(self.clock.now(), &self.fb, &mut batch) {
                Step::Pending => self.tick(&batch),
                Step::Done(h) => {
                    self.tick(&batch);
                    return Ok(h);
                }
                Step::Failed(e) => return Err(e),
            }
        }
        panic!("the sequence neither finished nor failed");
    }
}

fn asset_limits() -> [(f64, f64); 6] {
    PIPER_LIMITS_DECIDEG.map(|(lo, hi)| ((lo as f64 * 0.1).to_radians(), (hi as f64 * 0.1).to_radians()))
}

fn targets_sent(received: &[Received]) -> Vec<(MonoTime, Message)> {
    received.iter().filter(|r| is_motion_target(&r.message)).map(|r| (r.t, r.message)).collect()
}

fn target_values(m: &Message) -> [(usize, f64); 2] {
    match m {
        Message::JointTarget12(j) => [(0, j.j1_rad), (1, j.j2_rad)],
        Message::JointTarget34(j) => [(2, j.j3_rad), (3, j.j4_rad)],
        Message::JointTarget56(j) => [(4, j.j5_rad), (5, j.j6_rad)],
        other => panic!("not a joint target: {other:?}"),
    }
}

#[test]
fn entering_holding_sends_only_the_measured_pose_and_never_moves_the_arm() {
    let q0 = [0.3, 1.2, -0.9, 0.1, -0.4, 0.7];
    let mut rig = Rig::new(q0);
    // A stale target from an earlier run, far away: if anything sent MOVE J before a new target, the arm would go there.
    rig.arm.target_rad = [1.5, 2.5, -2.5, 1.5, 1.0, 2.0];

    let results = rig.queries().expect("the scripted arm answers every query");
    assert_eq!(results.firmware, FirmwareVersion::S_V1_8_6);
    assert!((results.gripper_max_stroke_m - 0.07).abs() < 1e-12);
    let limits = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap();

    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    let (profile, gate) = (rig.profile, NoGate);
    let holding = rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch)).unwrap();

    for i in 0..6 {
        assert!((holding.hold_q_rad[i] - q0[i]).abs() < 1e-5, "hold target is the measured pose");
        assert!((rig.arm.q_rad[i] - q0[i]).abs() < 1e-5, "the arm did not move: J{} at {}", i + 1, rig.arm.q_rad[i]);
    }
    // Every target the arm ever received was the measured pose (within the 0.001° quantization).
    let targets = targets_sent(&rig.arm.received);
    assert!(targets.len() >= 6);
    for (_, m) in &targets {
        for (i, v) in target_values(m) {
            assert!((v - q0[i]).abs() < 1e-5, "target {m:?} is not the measured pose");
        }
    }
    // Each enable frame is preceded and followed by the measured targets.
    let frames: Vec<&Message> = rig.arm.received.iter().map(|r| &r.message).collect();
    let enables: Vec<usize> =
        frames.iter().enumerate().filter(|(_, m)| matches!(m, Message::MotorEnable(_))).map(|(i, _)| i).collect();
    assert!(!enables.is_empty());
    let first_target = frames.iter().position(|m| is_motion_target(m)).unwrap();
    let first_mode = frames.iter().position(|m| matches!(m, Message::ModeControl(_))).unwrap();
    assert!(first_target < enables[0], "targets go out before the first enable");
    assert!(enables[0] < first_mode, "MOVE J only after enabling");
    for &i in &enables {
        assert!(matches!(frames[i + 1], Message::JointTarget12(_)), "a target follows each enable");
    }
    // Low speed during the ramp.
    let modes: Vec<u8> =
        frames.iter().filter_map(|m| if let Message::ModeControl(c) = m { Some(c.speed_pct) } else { None }).collect();
    assert!(modes.iter().all(|&s| s == EnableConfig::default().startup_speed_pct));
}

#[test]
fn a_measured_pose_just_past_a_limit_is_clamped_by_at_most_0_01_rad() {
    // J2 0.3° below its 0 limit (the rest pose sits on the J2/J3 limits).
    let q0 = [0.0, -0.3f64.to_radians(), 0.0, 0.0, 0.0, 0.0];
    let mut rig = Rig::new(q0);
    let results = rig.queries().unwrap();
    let limits = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap();
    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    let (profile, gate) = (rig.profile, NoGate);
    let holding = rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch));
    // 0.3° = 0.0052 rad < 0.01 rad: the hold target is on the limit, and the arm moves there slowly.
    let h = holding.unwrap();
    assert!(h.hold_q_rad[1].abs() < 1e-9, "J2 target on its limit, got {}", h.hold_q_rad[1]);
}

#[test]
fn enabling_times_out_with_a_clear_error() {
    let mut rig = Rig::new([0.0; 6]);
    rig.arm.enable_after = None;
    let results = rig.queries().unwrap();
    let limits = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap();
    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    let (profile, gate) = (rig.profile, NoGate);
    let start = rig.clock.now();
    let err = rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch)).unwrap_err();
    assert_eq!(err, EnableError::Timeout { not_enabled_joints: 0x3F, settle_error_rad: None });
    assert_eq!(err.reason(), "enable_timeout");
    assert!(err.to_string().contains("J1, J2, J3, J4, J5, J6 did not report enabled"), "{err}");
    let waited = rig.clock.now().secs_since(start);
    assert!((2.0..2.1).contains(&waited), "gave up after the configured 2 s (simulated), took {waited}");
    // It kept re-sending the enable frame about every 10 ms.
    let enables = rig.arm.received.iter().filter(|r| matches!(r.message, Message::MotorEnable(_))).count();
    assert!((150..=210).contains(&enables), "{enables} enable frames");
}

#[test]
fn corrupt_firmware_limits_are_refused() {
    let mut rig = Rig::new([0.0; 6]);
    // A user saw all limits corrupted to min = max = −0.1°.
    rig.arm.limits_decideg = [(-1, -1); 6];
    let results = rig.queries().unwrap();
    let err = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap_err();
    assert!(matches!(err, LimitsError::Inverted { joint: 1, .. }));
    assert!(err.to_string().contains("restore factory limits"), "{err}");
    // Limits 2° off the asset are refused too.
    let mut rig = Rig::new([0.0; 6]);
    rig.arm.limits_decideg[3] = (-1000, 1020);
    let results = rig.queries().unwrap();
    let err = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap_err();
    assert!(matches!(err, LimitsError::Disagree { joint: 4, bound: "upper", .. }), "{err}");
    // Within 1°, the intersection.
    let mut fw = results.limits;
    fw[3].max_rad = 1.74;
    let h = hard_limits(&fw, &asset_limits(), 1f64.to_radians()).unwrap();
    assert_eq!(h[3].1, 1.74);
}

/// A gate like the supervisor's: FK of the measured joints against the arm's own end pose.
struct ZeroVariantGate {
    fk_flange_xyz_m: fn(&[f64; 6]) -> [f64; 3],
}

impl EnableGate for ZeroVariantGate {
    fn check(&self, fb: &FollowerFeedback) -> Result<(), EnableError> {
        let (q, pose) =
            (fb.joint_state().ok_or(EnableError::FeedbackStale)?, fb.end_pose().ok_or(EnableError::FeedbackStale)?);
        let fk = (self.fk_flange_xyz_m)(&q.q_rad);
        let d = ((fk[0] - pose.xyz_m[0]).powi(2) + (fk[1] - pose.xyz_m[1]).powi(2) + (fk[2] - pose.xyz_m[2]).powi(2))
            .sqrt();
        if d > 0.003 {
            return Err(EnableError::ZeroVariantMismatch {
                detail: format!("FK and end pose {:.1} mm apart", d * 1e3),
            });
        }
        Ok(())
    }
}

#[test]
fn a_zero_variant_mismatch_refuses_to_enable_and_sends_nothing() {
    let mut rig = Rig::new([0.0; 6]);
    let results = rig.queries().unwrap();
    let limits = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap();
    let sent_before = rig.arm.received.len();
    // This "FK" puts the flange 1 cm from where the arm says it is (the 2° J2/J3 zero shift is about that).
    let gate = ZeroVariantGate { fk_flange_xyz_m: |_| [0.056, 0.0, 0.223] };
    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    let profile = rig.profile;
    let err = rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch)).unwrap_err();
    assert!(matches!(err, EnableError::ZeroVariantMismatch { .. }));
    assert_eq!(err.reason(), "zero_variant_mismatch");
    assert_eq!(rig.arm.received.len(), sent_before, "nothing was sent to the arm");
    assert!(!rig.arm.enabled);
    // The matching FK passes.
    let gate = ZeroVariantGate { fk_flange_xyz_m: |_| [0.056, 0.0, 0.213] };
    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    assert!(rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch)).is_ok());
}

#[test]
fn arm_status_and_teach_mode_refuse_to_enable() {
    let mut rig = Rig::new([0.0; 6]);
    rig.arm.arm_status = 0x01;
    let limits = asset_limits();
    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    let (profile, gate) = (rig.profile, NoGate);
    rig.tick(&TxBatch::new());
    let err = rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch)).unwrap_err();
    assert_eq!(err, EnableError::ArmStatus(ArmStatusCode::EmergencyStop));
    rig.arm.arm_status = 0;
    rig.arm.control_mode = 0x02;
    rig.tick(&TxBatch::new());
    let mut seq = EnableSequence::new(EnableConfig::default(), limits);
    let err = rig.enable(&mut |now, fb, batch| seq.step(now, fb, &gate, &profile, batch)).unwrap_err();
    assert_eq!(err, EnableError::TeachMode);
}

#[test]
fn stale_feedback_refuses_to_enable() {
    let mut rig = Rig::new([0.0; 6]);
    rig.tick(&TxBatch::new());
    rig.clock.advance(Duration::from_millis(30));
    let mut seq = EnableSequence::new(EnableConfig::default(), asset_limits());
    let mut batch = TxBatch::new();
    let step = seq.step(rig.clock.now(), &rig.fb, &NoGate, &rig.profile, &mut batch);
    assert_eq!(step, Step::Failed(EnableError::FeedbackStale));
    assert!(batch.is_empty());
}

#[test]
fn a_silent_arm_fails_the_queries_naming_what_is_missing() {
    let mut rig = Rig::new([0.0; 6]);
    rig.arm.firmware = b"XXXXXXXX";
    let err = rig.queries().unwrap_err();
    assert!(err.firmware && err.limits_missing == 0 && !err.gripper_params);
    assert!(err.to_string().contains("firmware version (0x4AF)"), "{err}");
}

#[test]
fn e_stop_and_reset_send_exactly_the_protocol_frames() {
    assert_eq!(emergency_stop(), Frame::from_payload(0x150, [0x01, 0, 0, 0, 0, 0, 0, 0]));
    assert_eq!(reset_drops_arm(), Frame::from_payload(0x150, [0x02, 0, 0, 0, 0, 0, 0, 0]));
    let mut batch = TxBatch::new();
    push_emergency_stop(&mut batch).unwrap();
    assert_eq!(batch.frames(), &[emergency_stop()]);

    // Reset: 0x150 02, then Entering Holding with at least two 0x471 07 02, targets = measured pose.
    let q0 = [0.1, 0.5, -0.5, 0.0, 0.2, 0.0];
    let mut rig = Rig::new(q0);
    let results = rig.queries().unwrap();
    let limits = hard_limits(&results.limits, &asset_limits(), 1f64.to_radians()).unwrap();
    rig.arm.enable_after = Some(1);
    let mut reset = ResetSequence::new(
        ResetConfirmation::operator_confirmed_arm_may_drop(),
        EnableConfig::default(),
        limits,
        Duration::from_millis(50),
        rig.clock.now(),
    );
    let (profile, gate) = (rig.profile, NoGate);
    let start = rig.arm.received.len();
    rig.enable(&mut |now, fb, batch| reset.step(now, fb, &gate, &profile, batch)).unwrap();
    let sent: Vec<&Received> = rig.arm.received[start..].iter().collect();
    assert_eq!(sent[0].frame, reset_drops_arm(), "the reset frame comes first");
    let enable_frames: Vec<&Frame> = sent.iter().map(|r| &r.frame).filter(|f| f.id() == 0x471).collect();
    assert!(enable_frames.len() >= 2, "re-enabled at least twice");
    assert!(enable_frames.iter().all(|f| f.data() == [0x07, 0x02, 0, 0, 0, 0, 0, 0]));
    for r in sent.iter().filter(|r| is_motion_target(&r.message)) {
        for (i, v) in target_values(&r.message) {
            assert!((v - q0[i]).abs() < 1e-5);
        }
    }
}

#[test]
fn per_tick_commands_are_the_five_streaming_frames() {
    let cmd = FollowerCommand {
        q_rad: [0.1, 0.2, -0.3, 0.4, -0.5, 0.6],
        gripper_stroke_m: 0.05,
        gripper_effort_n_m: 1.0,
        gripper_code: GripperCode::Enable,
        speed_pct: 100,
    };
    let mut batch = TxBatch::new();
    push_tick_commands(&mut batch, &cmd, &FirmwareProfile::SDK_DEFAULT).unwrap();
    let ids: Vec<u16> = batch.frames().iter().map(Frame::id).collect();
    assert_eq!(ids, vec![0x151, 0x155, 0x156, 0x157, 0x159]);
    assert_eq!(batch.frames()[0].data(), &[0x01, 0x01, 100, 0, 0, 0, 0, 0]);
    // A non-finite command is refused, naming the field.
    let bad = FollowerCommand { q_rad: [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], ..cmd };
    let err = push_tick_commands(&mut TxBatch::new(), &bad, &FirmwareProfile::SDK_DEFAULT).unwrap_err();
    assert!(err.to_string().contains("j1_rad"), "{err}");
}

#[test]
fn feedback_freshness_and_bad_frames_are_counted() {
    let mut rig = Rig::new([0.0; 6]);
    rig.tick(&TxBatch::new());
    let now = rig.clock.now();
    assert!(rig.fb.joints_fresh(now, Duration::from_millis(20)).is_some());
    assert!(rig.fb.joints_fresh(now + Duration::from_millis(25), Duration::from_millis(20)).is_none());
    let bad = hvla_drivers::bus::TimedFrame { frame: Frame::new(0x2A5, &[1, 2, 3]).unwrap(), rx_time: now };
    assert!(rig.fb.ingest(&bad, &rig.profile).is_err());
    let unknown = hvla_drivers::bus::TimedFrame { frame: Frame::from_payload(0x123, [0; 8]), rx_time: now };
    rig.fb.ingest(&unknown, &rig.profile).unwrap();
    let c = rig.fb.counters;
    assert_eq!((c.malformed, c.unknown_ids), (1, 1));
    // A wrong-length frame left the last good joint state alone.
    assert!(rig.fb.joint_state().is_some());
}

struct RefusingGate;

impl EnableGate for RefusingGate {
    fn check(&self, _: &FollowerFeedback) -> Result<(), EnableError> {
        Err(EnableError::Refused { reason: "driver_fault", message: "J3 driver reports over-current".into() })
    }
}

#[test]
fn a_supervisor_refusal_passes_through_with_its_reason() {
    let mut rig = Rig::new([0.0; 6]);
    rig.tick(&TxBatch::new());
    let mut seq = EnableSequence::new(EnableConfig::default(), asset_limits());
    let mut batch = TxBatch::new();
    let Step::Failed(err) = seq.step(rig.clock.now(), &rig.fb, &RefusingGate, &rig.profile, &mut batch) else {
        panic!("the gate refused")
    };
    assert_eq!((err.reason(), err.to_string().as_str()), ("driver_fault", "J3 driver reports over-current"));
    assert!(batch.is_empty(), "nothing is sent when the gate refuses");
}
