//! The daemon's start-up gate against the in-process hil_mock world on simulated time: a healthy arm passes and enables (both zero variants); a wrong zero variant, corrupt or disagreeing limits, an unconfigured gripper, stale feedback, a driver fault, a commissioning-profile disagreement and missing query replies are each refused with the SPEC reason, before any enable frame is sent.

use std::sync::Arc;
use std::time::Duration;

use hvla_daemon::gate::{
    GateOutcome, GateRefusal, MissingFeedback, SupervisorEnableGate, ZeroVariantChoice, reason_of,
};
use hvla_drivers::arm::{
    EnableConfig, EnableError, EnableGate, EnableSequence, FollowerFeedback, Holding, LimitsError, QueryConfig,
    QueryResults, Stamped, StartupQueries, Step, TxBatch, hard_limits,
};
use hvla_drivers::bus::{Bus, MemEndpoint};
use hvla_drivers::protocol::{ArmStatusCode, FirmwareProfile, FirmwareVersion};
use hvla_drivers::time::{Clock, MonoTime, SimClock};
use hvla_hil_mock::faults::{ArmName, FaultKind, FaultSchedule, FaultSpec};
use hvla_hil_mock::firmware::FollowerConfig;
use hvla_hil_mock::world::{World, WorldConfig};
use hvla_safety::kinematics::{ArmModel, ArmSide, KinematicsConfig, ZeroVariant, bundled_urdf_path};
use hvla_safety::supervisor::{CommissioningProfile, EnableRefusal, FeedbackKind, LimitProblem, Reason, StartupConfig};

const DT: Duration = Duration::from_millis(5);
/// The last firmware with the URDF's original J2/J3 zero.
const OLD_ZERO_FIRMWARE: FirmwareVersion = FirmwareVersion { major: 1, minor: 6, build: 2 };
/// A pose away from the rest pose and every limit, so FK is compared somewhere it matters.
const POSE_RAD: [f64; 6] = [0.3, 1.2, -1.0, 0.4, -0.5, 0.7];

fn fault(t_s: f64, kind: FaultKind) -> FaultSpec {
    FaultSpec {
        t_s,
        arm: Some(ArmName::Left),
        joint: None,
        kind,
        value: None,
        duration_s: None,
        direction: None,
        motor_pos_follows: None,
        camera: None,
        thread: None,
    }
}

fn models() -> [ArmModel; 2] {
    let load = |v| ArmModel::from_urdf_file(bundled_urdf_path(), v, &KinematicsConfig::default()).expect("URDF");
    [load(ZeroVariant::Shifted2Deg), load(ZeroVariant::UrdfOriginal)]
}

/// The left follower of a simulated world, its feedback, and the gate under test on the same simulated clock.
struct Rig {
    clock: Arc<SimClock>,
    world: World,
    left: MemEndpoint,
    fb: FollowerFeedback,
    profile: FirmwareProfile,
}

impl Rig {
    fn new(left: FollowerConfig, faults: Vec<FaultSpec>) -> Rig {
        let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
        let config = WorldConfig { left, ..WorldConfig::default() };
        let world = World::new(config, clock.clone(), FaultSchedule::new(faults).expect("valid faults"));
        let left = world.network().take("left").expect("the left bus");
        Rig { clock, world, left, fb: FollowerFeedback::default(), profile: FirmwareProfile::SDK_DEFAULT }
    }

    fn at_pose(firmware: FirmwareVersion) -> Rig {
        Rig::new(FollowerConfig { firmware, initial_q_rad: POSE_RAD, ..FollowerConfig::default() }, vec![])
    }

    fn gate_with(&self, choice: ZeroVariantChoice, profile: Option<CommissioningProfile>) -> SupervisorEnableGate {
        SupervisorEnableGate::new(
            ArmSide::Left,
            &StartupConfig::default(),
            profile,
            models(),
            choice,
            self.clock.clone(),
        )
        .expect("a valid gate")
    }

    fn gate(&self) -> SupervisorEnableGate {
        self.gate_with(ZeroVariantChoice::FromFirmware, None)
    }

    fn tick(&mut self, batch: &TxBatch) {
        let _ = batch.send_all(&mut self.left);
        self.clock.advance(DT);
        self.world.step();
        while let Some(rx) = self.left.try_recv() {
            let _ = self.fb.ingest(&rx, &self.profile);
        }
    }

    fn run(&mut self, seconds: f64) {
        let empty = TxBatch::new();
        for _ in 0..(seconds / DT.as_secs_f64()).round() as usize {
            self.tick(&empty);
        }
    }

    fn queries(&mut self) -> QueryResults {
        let mut q = StartupQueries::new(QueryConfig::default());
        let mut batch = TxBatch::new();
        self.tick(&batch);
        loop {
            batch.clear();
            match q.step(self.clock.now(), &self.fb, &mut batch).expect("query frames encode") {
                Step::Pending => self.tick(&batch),
                Step::Done(r) => return r,
                Step::Failed(e) => panic!("the mock answers every query: {e}"),
            }
        }
    }

    /// "Entering Holding" through the gate, with the model's (asset) limits as the sequence's clamp limits.
    fn enable(&mut self, gate: &dyn EnableGate) -> Result<Holding, EnableError> {
        let asset = models()[0].limits().to_owned();
        let limits = std::array::from_fn(|j| (asset.lower_rad[j], asset.upper_rad[j]));
        let mut seq = EnableSequence::new(EnableConfig::default(), limits);
        let mut batch = TxBatch::new();
        for _ in 0..2000 {
            batch.clear();
            match seq.step(self.clock.now(), &self.fb, gate, &self.profile, &mut batch) {
                Step::Pending => self.tick(&batch),
                Step::Done(h) => return Ok(h),
                Step::Failed(e) => return Err(e),
            }
        }
        panic!("the enable sequence neither finished nor failed in 10 simulated s");
    }

    fn enable_frames_received(&self) -> u64 {
        self.world.follower(ArmName::Left).expect("the left follower").stats.enable_frames
    }
}

/// A refusal through the enable sequence: nothing enabled, the reason as named, the gate's record agrees.
fn assert_refused_before_enabling(rig: &Rig, gate: &SupervisorEnableGate, err: &EnableError, reason: &str) {
    println!("refused ({}): {err}", err.reason());
    assert_eq!(err.reason(), reason, "{err}");
    assert_eq!(reason_of(err).map(Reason::as_str), Some(reason));
    assert_eq!(gate.last_refusal_reason().map(Reason::as_str), Some(reason), "{:?}", gate.last_outcome());
    assert_eq!(rig.enable_frames_received(), 0, "the gate refused before any enable frame was sent");
}

#[test]
fn a_healthy_arm_passes_and_enables_for_either_zero_variant() {
    for (firmware, variant) in
        [(FirmwareVersion::S_V1_8_6, ZeroVariant::Shifted2Deg), (OLD_ZERO_FIRMWARE, ZeroVariant::UrdfOriginal)]
    {
        let mut rig = Rig::at_pose(firmware);
        let gate = rig.gate();
        assert_eq!(gate.last_outcome(), None);
        let results = rig.queries();
        let hold = rig.enable(&gate).unwrap_or_else(|e| panic!("{firmware}: {e}"));
        for j in 0..6 {
            assert!((hold.hold_q_rad[j] - POSE_RAD[j]).abs() < 1e-4, "holds where it stands: {:?}", hold.hold_q_rad);
        }
        assert!(rig.enable_frames_received() >= 1 && rig.fb.all_joints_enabled_since(MonoTime::ZERO));
        let Some(GateOutcome::Passed(pass)) = gate.last_outcome() else {
            panic!("expected a pass, got {:?}", gate.last_outcome());
        };
        println!(
            "{firmware}: {variant:?} confirmed, FK vs end pose {:.3} mm / {:.4}°",
            pass.check.position_error_m * 1e3,
            pass.check.rotation_error_rad.to_degrees()
        );
        assert_eq!((pass.zero_variant, pass.firmware), (variant, Some(firmware)));
        assert!(pass.check.position_error_m < 1e-3 && pass.check.rotation_error_rad < 0.1f64.to_radians());
        // The pass's hard limits are the driver's asset ∩ firmware.
        let asset = models()[0].limits().to_owned();
        let asset_pairs = std::array::from_fn(|j| (asset.lower_rad[j], asset.upper_rad[j]));
        let driver = hard_limits(&results.limits, &asset_pairs, 1f64.to_radians()).expect("factory limits");
        assert_eq!(pass.check.hard_limits_rad, driver);
        assert_eq!(gate.last_refusal_reason(), None);
    }
}

#[test]
fn a_firmware_string_that_names_the_wrong_zero_is_refused_as_zero_variant_mismatch() {
    // The arm runs the new (shifted) zero but reports S-V1.6-2, which selects the original one: FK with the
    // expected variant misses the arm's own end pose, FK with the other matches.
    let mut rig = Rig::at_pose(FirmwareVersion::S_V1_8_6);
    rig.world.follower_mut(ArmName::Left).expect("left").config.firmware = OLD_ZERO_FIRMWARE;
    let gate = rig.gate();
    rig.queries();
    assert_eq!(rig.fb.firmware_version(), Some(OLD_ZERO_FIRMWARE));
    let err = rig.enable(&gate).expect_err("the zero does not match the version");
    assert_refused_before_enabling(&rig, &gate, &err, "zero_variant_mismatch");
    let EnableError::ZeroVariantMismatch { detail } = &err else { panic!("expected ZeroVariantMismatch, got {err:?}") };
    assert!(detail.contains("0x4AF reports S-V1.6-2") && detail.contains("but the J2 +2°"), "{detail}");
    let Some(GateOutcome::Refused { refusal: GateRefusal::Supervisor(r), firmware }) = gate.last_outcome() else {
        panic!("{:?}", gate.last_outcome());
    };
    assert_eq!(firmware, Some(OLD_ZERO_FIRMWARE));
    assert!(
        matches!(
            r,
            EnableRefusal::ZeroVariantMismatch {
                expected: ZeroVariant::UrdfOriginal,
                likely: Some(ZeroVariant::Shifted2Deg),
                ..
            }
        ),
        "{r:?}"
    );
    assert_eq!(r.reason(), Reason::ZeroVariantMismatch);

    // A config that fixes the wrong variant is refused the same way, whatever the version says.
    let mut rig = Rig::at_pose(FirmwareVersion::S_V1_8_6);
    let gate = rig.gate_with(ZeroVariantChoice::Fixed(ZeroVariant::UrdfOriginal), None);
    rig.queries();
    let err = rig.enable(&gate).expect_err("fixed to the wrong zero");
    assert_refused_before_enabling(&rig, &gate, &err, "zero_variant_mismatch");
    assert!(err.to_string().contains("the config fixes the zero variant to UrdfOriginal"), "{err}");
    // ... and fixing the right one passes.
    let gate = rig.gate_with(ZeroVariantChoice::Fixed(ZeroVariant::Shifted2Deg), None);
    rig.enable(&gate).expect("fixed to the arm's zero");
}

#[test]
fn corrupt_firmware_limits_are_refused_as_limits_invalid() {
    // The firmware reports min = max = −0.1° on every joint (a user saw this). The sequence is given the asset
    // limits, as if the daemon had skipped its own hard_limits check: the gate still refuses.
    let mut rig = Rig::new(FollowerConfig::default(), vec![fault(0.0, FaultKind::CorruptLimits)]);
    let gate = rig.gate();
    rig.queries();
    let err = rig.enable(&gate).expect_err("corrupt limits");
    assert_refused_before_enabling(&rig, &gate, &err, "limits_invalid");
    let EnableError::Limits(LimitsError::Inverted { joint: 1, min_rad, max_rad }) = err else {
        panic!("expected the driver's Inverted limits error for J1, got {err:?}");
    };
    assert!((min_rad - max_rad).abs() < 1e-12 && (min_rad + 0.1f64.to_radians()).abs() < 1e-3, "{min_rad}");
    assert!(err.to_string().contains("restore factory limits"), "{err}");

    // Sane but 2° from the URDF on J4's upper bound: refused as a disagreement, with the numbers.
    let mut config = FollowerConfig::default();
    config.limits_rad[3].1 += 2f64.to_radians();
    let mut rig = Rig::new(config, vec![]);
    let gate = rig.gate();
    rig.queries();
    let err = rig.enable(&gate).expect_err("limits apart");
    assert_refused_before_enabling(&rig, &gate, &err, "limits_invalid");
    assert!(matches!(err, EnableError::Limits(LimitsError::Disagree { joint: 4, bound: "upper", .. })), "{err:?}");
    assert!(matches!(
        gate.last_outcome(),
        Some(GateOutcome::Refused {
            refusal: GateRefusal::Supervisor(EnableRefusal::LimitsInvalid {
                joint: 4,
                problem: LimitProblem::Disagree { bound: "upper", .. }
            }),
            ..
        })
    ));
}

#[test]
fn a_gripper_that_was_never_configured_is_refused_with_configure_the_gripper() {
    let mut rig = Rig::new(FollowerConfig { gripper_max_stroke_m: 0.0, ..FollowerConfig::default() }, vec![]);
    let gate = rig.gate();
    let results = rig.queries();
    assert_eq!(results.gripper_max_stroke_m, 0.0);
    let err = rig.enable(&gate).expect_err("max stroke 0");
    assert_refused_before_enabling(&rig, &gate, &err, "gripper_fault");
    assert_eq!(err, EnableError::GripperNotConfigured);
    assert!(err.to_string().contains("configure the gripper (0x47D)"), "{err}");
}

#[test]
fn stale_feedback_is_refused_as_feedback_stale() {
    // Feedback stops at 0.5 s (after the queries are done) for 0.2 s. The enable sequence's own freshness check
    // would refuse first, so the gate is asked directly, as the daemon does for both arms before enabling.
    let mut spec = fault(0.5, FaultKind::FeedbackStop);
    spec.duration_s = Some(0.2);
    let mut rig = Rig::new(FollowerConfig::default(), vec![spec]);
    let gate = rig.gate();
    rig.queries();
    assert!(rig.world.t_s() < 0.45, "the queries finished before the fault: {} s", rig.world.t_s());
    assert_eq!(gate.check(&rig.fb), Ok(()), "fresh before the fault");
    rig.run(0.6 - rig.world.t_s());
    let err = gate.check(&rig.fb).expect_err("nothing has arrived for ~0.1 s");
    assert_eq!((err.clone(), err.reason()), (EnableError::FeedbackStale, "feedback_stale"));
    assert_eq!(gate.last_refusal_reason(), Some(Reason::FeedbackStale));
    let Some(GateOutcome::Refused {
        refusal: GateRefusal::Supervisor(EnableRefusal::FeedbackStale { what, age_ns: Some(age), limit_ns }),
        ..
    }) = gate.last_outcome()
    else {
        panic!("{:?}", gate.last_outcome());
    };
    println!("joint angles {:.1} ms old (limit {:.1} ms)", age as f64 / 1e6, limit_ns as f64 / 1e6);
    assert!(what == FeedbackKind::JointAngles && age > 80_000_000 && limit_ns == 20_000_000);
    rig.run(0.2);
    assert_eq!(gate.check(&rig.fb), Ok(()), "fresh again after the fault");

    // Only the end pose old (25 ms): refused by the supervisor's message, which names it.
    let mut fb = rig.fb.clone();
    fb.pose_xy = fb.pose_xy.map(|s| Stamped { t: rig.clock.now() - Duration::from_millis(25), ..s });
    let err = gate.check(&fb).expect_err("end pose stale");
    let EnableError::Refused { reason, message } = &err else { panic!("expected Refused, got {err:?}") };
    println!("{message}");
    assert_eq!(*reason, "feedback_stale");
    assert!(message.contains("end pose (0x2A2–0x2A4)") && message.contains("25.0 ms old"), "{message}");
}

#[test]
fn a_driver_fault_and_an_e_stop_are_refused_by_their_reasons() {
    // Motor over-temperature on J5 (0x265 byte 5 bit 1): passed through with the supervisor's message.
    let mut spec = fault(0.0, FaultKind::TemperatureBit);
    spec.joint = Some(5);
    let mut rig = Rig::new(FollowerConfig::default(), vec![spec]);
    let gate = rig.gate();
    rig.queries();
    let err = rig.enable(&gate).expect_err("J5 too hot");
    assert_refused_before_enabling(&rig, &gate, &err, "driver_fault");
    let EnableError::Refused { message, .. } = &err else { panic!("expected Refused, got {err:?}") };
    assert!(message.contains("J5 driver reports motor over-temperature"), "{message}");

    // The arm's e-stop: the driver's own check refuses first in the sequence; the gate agrees when asked.
    let mut rig = Rig::new(FollowerConfig::default(), vec![fault(0.0, FaultKind::EstopButton)]);
    let gate = rig.gate();
    rig.queries();
    let err = gate.check(&rig.fb).expect_err("e-stop");
    assert_eq!((err.clone(), err.reason()), (EnableError::ArmStatus(ArmStatusCode::EmergencyStop), "firmware_status"));
    assert_eq!(gate.last_refusal_reason(), Some(Reason::FirmwareStatus));
}

#[test]
fn with_a_commissioning_profile_joint_angle_and_motor_position_must_agree() {
    let mut rig = Rig::at_pose(FirmwareVersion::S_V1_8_6);
    rig.queries();
    // The mock's motor positions equal its joint angles (to their 1 mrad resolution): a zero profile agrees.
    let agree =
        rig.gate_with(ZeroVariantChoice::FromFirmware, Some(CommissioningProfile { joint_minus_motor_rad: [0.0; 6] }));
    assert_eq!(agree.check(&rig.fb), Ok(()));
    // A profile measured with J2 0.05 rad apart: the joint has slipped since, refused.
    let mut offsets = [0.0; 6];
    offsets[1] = 0.05;
    let slipped =
        rig.gate_with(ZeroVariantChoice::FromFirmware, Some(CommissioningProfile { joint_minus_motor_rad: offsets }));
    let err = slipped.check(&rig.fb).expect_err("J2 disagrees");
    let EnableError::Refused { reason, message } = &err else { panic!("expected Refused, got {err:?}") };
    println!("{message}");
    assert_eq!(*reason, "feedback_disagree");
    assert!(message.contains("J2") && message.contains("hvla commission"), "{message}");
    assert_eq!(slipped.last_refusal_reason(), Some(Reason::FeedbackDisagree));
}

#[test]
fn before_the_start_up_queries_the_missing_replies_are_named() {
    let mut rig = Rig::new(FollowerConfig::default(), vec![]);
    let gate = rig.gate();
    rig.run(0.1); // feedback at 200/40 Hz, no queries sent
    let err = gate.check(&rig.fb).expect_err("no limits read");
    let EnableError::Refused { reason, message } = &err else { panic!("expected Refused, got {err:?}") };
    println!("{message}");
    assert_eq!(*reason, "limits_invalid");
    assert!(message.contains("(0x473)") && message.contains("run the start-up queries"), "{message}");
    assert_eq!(
        gate.last_outcome(),
        Some(GateOutcome::Refused {
            refusal: GateRefusal::Missing(MissingFeedback::FirmwareLimits { joints: 0x3F }),
            firmware: None
        })
    );
    // Stale feedback still comes first: it says more than a missing reply.
    let mut stale = rig.fb.clone();
    stale.joints_12 = stale.joints_12.map(|s| Stamped { t: rig.clock.now() - Duration::from_millis(50), ..s });
    assert_eq!(gate.check(&stale), Err(EnableError::FeedbackStale));

    // The refusal's error depends on the feedback only for the driver variants' numbers.
    let refusal = GateRefusal::Missing(MissingFeedback::GripperParams);
    assert_eq!(refusal.reason(), Reason::GripperFault);
    assert!(matches!(gate.enable_error(&refusal, &rig.fb), EnableError::Refused { reason: "gripper_fault", .. }));
    assert_eq!(GateRefusal::Missing(MissingFeedback::FirmwareVersion).reason(), Reason::ZeroVariantMismatch);
}

#[test]
fn the_gate_refuses_two_models_of_one_variant() {
    let clock = SimClock::new(MonoTime::ZERO);
    let [shifted, _] = models();
    let err = SupervisorEnableGate::new(
        ArmSide::Right,
        &StartupConfig::default(),
        None,
        [shifted.clone(), shifted],
        ZeroVariantChoice::FromFirmware,
        clock,
    )
    .expect_err("two of one variant");
    assert!(err.to_string().contains("once per zero variant"), "{err}");
    // The driver's own errors map onto supervisor reasons too.
    let timeout = EnableError::Timeout { not_enabled_joints: 0x01, settle_error_rad: None };
    assert_eq!(reason_of(&timeout), Some(Reason::EnableTimeout));
    // The gate moves to the control thread with its sequence.
    fn send<T: Send>(_: &T) {}
    send(&Rig::new(FollowerConfig::default(), vec![]).gate());
}
