//! Start-up gating: every refusal at its threshold with SPEC's reason and an operator message, the hard limits,
//! and the zero-variant check naming the likely variant.

use hvla_safety::kinematics::{ArmModel, KinematicsConfig, ZeroVariant, bundled_urdf_path};
use hvla_safety::supervisor::{
    CommissioningProfile, EnableCheckInput, EnableRefusal, FeedbackKind, GateError, LimitProblem, Reason,
    StartupConfig, StartupGate,
};
use nalgebra::{UnitQuaternion, Vector3};

const MS: u64 = 1_000_000;

fn model(variant: ZeroVariant) -> ArmModel {
    ArmModel::from_urdf_file(bundled_urdf_path(), variant, &KinematicsConfig::default()).unwrap()
}

fn gate(variant: ZeroVariant, profile: Option<CommissioningProfile>) -> StartupGate {
    StartupGate::new(StartupConfig::default(), model(variant), model(variant.other()), profile).unwrap()
}

/// What a healthy, disabled arm at `q` reports, its end pose computed with `pose_variant`'s kinematics.
fn input(q: [f64; 6], pose_variant: ZeroVariant) -> EnableCheckInput {
    let m = model(pose_variant);
    let flange = m.base_T_flange(&q);
    let (rx, ry, rz) = flange.rotation.euler_angles();
    let l = m.limits();
    let limits = std::array::from_fn(|i| (l.lower_rad[i], l.upper_rad[i]));
    EnableCheckInput {
        joint_feedback_age_ns: Some(3 * MS),
        end_pose_age_ns: Some(3 * MS),
        motor_feedback_age_ns: Some(3 * MS),
        q_meas_rad: q,
        motor_position_rad: q,
        end_pose_xyz_m: flange.translation.vector.into(),
        end_pose_rpy_rad: [rx, ry, rz],
        control_mode: 0x00,
        arm_status: 0x00,
        driver_status: [0x00; 6],
        gripper_status: 0x80,
        firmware_limits_rad: limits,
        asset_limits_rad: limits,
        gripper_max_stroke_m: 0.07,
    }
}

const Q: [f64; 6] = [0.3, 1.2, -1.0, 0.4, -0.5, 0.7];

fn refusal(g: &StartupGate, i: &EnableCheckInput) -> EnableRefusal {
    let r = g.check(i).expect_err("expected a refusal");
    assert!(r.to_string().starts_with("not enabling: "), "{r}");
    r
}

#[test]
fn a_healthy_arm_passes_at_rest_and_elsewhere_for_both_variants() {
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        let g = gate(variant, None);
        // The rest pose sits on the J2/J3 limits and must pass.
        for q in [[0.0; 6], Q, [-1.5, 2.5, -2.5, -1.2, 1.0, -2.0]] {
            let ok = g.check(&input(q, variant)).unwrap_or_else(|e| panic!("{variant:?} {q:?}: {e}"));
            assert!(ok.position_error_m < 1e-9 && ok.rotation_error_rad < 1e-9);
        }
    }
}

#[test]
fn feedback_must_be_younger_than_20_ms() {
    let g = gate(ZeroVariant::Shifted2Deg, None);
    let mut i = input(Q, ZeroVariant::Shifted2Deg);
    i.joint_feedback_age_ns = Some(19_900_000);
    assert!(g.check(&i).is_ok());
    for age in [Some(20 * MS), Some(20_100_000), None] {
        i.joint_feedback_age_ns = age;
        let r = refusal(&g, &i);
        assert_eq!(r, EnableRefusal::FeedbackStale { what: FeedbackKind::JointAngles, age_ns: age, limit_ns: 20 * MS });
        assert_eq!(r.reason(), Reason::FeedbackStale);
    }
    i.joint_feedback_age_ns = Some(3 * MS);
    i.end_pose_age_ns = Some(20_100_000);
    assert!(matches!(refusal(&g, &i), EnableRefusal::FeedbackStale { what: FeedbackKind::EndPose, .. }));
    // Motor positions only matter with a profile.
    i.end_pose_age_ns = Some(3 * MS);
    i.motor_feedback_age_ns = None;
    assert!(g.check(&i).is_ok());
    let with_profile = gate(ZeroVariant::Shifted2Deg, Some(CommissioningProfile { joint_minus_motor_rad: [0.0; 6] }));
    assert!(matches!(
        refusal(&with_profile, &i),
        EnableRefusal::FeedbackStale { what: FeedbackKind::MotorPositions, .. }
    ));
}

#[test]
fn firmware_status_refuses_estop_codes_and_foreign_control_modes() {
    let g = gate(ZeroVariant::Shifted2Deg, None);
    let mut i = input(Q, ZeroVariant::Shifted2Deg);
    i.control_mode = 0x01; // CAN command control left from an earlier run is fine
    assert!(g.check(&i).is_ok());
    i.arm_status = 0x01;
    let r = refusal(&g, &i);
    assert_eq!((r, r.reason()), (EnableRefusal::EstopActive, Reason::FirmwareStatus));
    assert!(r.to_string().contains("reset") && r.to_string().contains("confirm"));
    i.arm_status = 0x07;
    assert_eq!(refusal(&g, &i), EnableRefusal::ArmStatus { code: 0x07 });
    assert!(refusal(&g, &i).to_string().contains("collision"));
    i.arm_status = 0x00;
    for mode in [0x02, 0x03, 0x06, 0x07] {
        i.control_mode = mode;
        let r = refusal(&g, &i);
        assert_eq!((r, r.reason()), (EnableRefusal::ControlMode { mode }, Reason::FirmwareStatus));
    }
    i.control_mode = 0x02;
    assert!(refusal(&g, &i).to_string().contains("teach"));
}

#[test]
fn driver_and_gripper_fault_bits_refuse_but_enabled_and_homed_bits_do_not() {
    let g = gate(ZeroVariant::Shifted2Deg, None);
    let mut i = input(Q, ZeroVariant::Shifted2Deg);
    i.driver_status = [0x40; 6]; // enabled bits set or clear: both fine before enabling
    i.gripper_status = 0x00; // not enabled, not homed: warn-only bits
    assert!(g.check(&i).is_ok());
    for bit in [0u8, 1, 2, 3, 4, 5, 7] {
        let mut i = i;
        i.driver_status[2] = 1 << bit;
        let r = refusal(&g, &i);
        assert_eq!((r, r.reason()), (EnableRefusal::DriverFault { joint: 3, bit }, Reason::DriverFault));
    }
    for bit in 0u8..6 {
        let mut i = i;
        i.gripper_status = 1 << bit;
        let r = refusal(&g, &i);
        assert_eq!((r, r.reason()), (EnableRefusal::GripperFault { bit }, Reason::GripperFault));
    }
}

#[test]
fn limits_must_be_sane_and_within_1_degree_of_the_asset() {
    let g = gate(ZeroVariant::Shifted2Deg, None);
    let base = input(Q, ZeroVariant::Shifted2Deg);
    let deg = 1f64.to_radians();

    let mut i = base;
    i.firmware_limits_rad[3].1 += 0.99 * deg;
    i.firmware_limits_rad[1].0 -= 0.99 * deg;
    let ok = g.check(&i).unwrap();
    // Hard limits = asset ∩ firmware.
    assert_eq!(ok.hard_limits_rad[3], base.asset_limits_rad[3]);
    assert_eq!(ok.hard_limits_rad[1], base.asset_limits_rad[1]);
    i.firmware_limits_rad[4] = (base.asset_limits_rad[4].0 + 0.5 * deg, base.asset_limits_rad[4].1 - 0.5 * deg);
    assert_eq!(g.check(&i).unwrap().hard_limits_rad[4], i.firmware_limits_rad[4]);

    let mut i = base;
    i.firmware_limits_rad[3].1 += 1.01 * deg;
    let r = refusal(&g, &i);
    assert!(matches!(
        r,
        EnableRefusal::LimitsInvalid { joint: 4, problem: LimitProblem::Disagree { bound: "upper", .. } }
    ));
    assert_eq!(r.reason(), Reason::LimitsInvalid);
    let mut i = base;
    i.firmware_limits_rad[0].0 -= 1.01 * deg;
    assert!(matches!(
        refusal(&g, &i),
        EnableRefusal::LimitsInvalid { joint: 1, problem: LimitProblem::Disagree { bound: "lower", .. } }
    ));

    // The corruption a user saw: min = max = −0.1°.
    let mut i = base;
    i.firmware_limits_rad = [(-0.1f64.to_radians(), -0.1f64.to_radians()); 6];
    let r = refusal(&g, &i);
    assert_eq!(r, EnableRefusal::LimitsInvalid { joint: 1, problem: LimitProblem::FirmwareInverted });
    assert!(r.to_string().contains("0x477 byte 1 = 0x02"), "{r}");
    let mut i = base;
    i.firmware_limits_rad[5].0 = f64::NAN;
    assert_eq!(refusal(&g, &i), EnableRefusal::LimitsInvalid { joint: 6, problem: LimitProblem::FirmwareNotFinite });
    let mut i = base;
    i.asset_limits_rad[2] = (0.0, -1.0);
    assert_eq!(refusal(&g, &i), EnableRefusal::LimitsInvalid { joint: 3, problem: LimitProblem::AssetInvalid });
}

#[test]
fn with_a_profile_joint_angle_and_motor_position_must_agree_within_0_01_rad() {
    let offset = [0.0, 0.02, -0.01, 0.0, 0.0, 0.1];
    let g = gate(ZeroVariant::Shifted2Deg, Some(CommissioningProfile { joint_minus_motor_rad: offset }));
    assert!(g.has_profile());
    let mut i = input(Q, ZeroVariant::Shifted2Deg);
    for j in 0..6 {
        i.motor_position_rad[j] = Q[j] - offset[j];
    }
    assert!(g.check(&i).is_ok());
    i.motor_position_rad[5] = Q[5] - offset[5] + 0.0099;
    assert!(g.check(&i).is_ok());
    i.motor_position_rad[5] = Q[5] - offset[5] + 0.0101;
    let r = refusal(&g, &i);
    assert!(matches!(r, EnableRefusal::FeedbackDisagree { joint: 6, .. }), "{r:?}");
    assert_eq!(r.reason(), Reason::FeedbackDisagree);
    // Without a profile the check is off.
    let g = gate(ZeroVariant::Shifted2Deg, None);
    assert!(!g.has_profile());
    assert!(g.check(&i).is_ok());
}

#[test]
fn fk_versus_end_pose_beyond_3_mm_refuses_and_names_the_likely_variant() {
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        let g = gate(variant, None);
        // The arm's own pose follows the other zero: that one is named.
        for q in [[0.0; 6], Q] {
            let r = refusal(&g, &input(q, variant.other()));
            match r {
                EnableRefusal::ZeroVariantMismatch {
                    expected,
                    position_error_m,
                    likely,
                    other_position_error_m,
                    ..
                } => {
                    assert_eq!((expected, likely), (variant, Some(variant.other())));
                    assert!(position_error_m > 0.003, "{position_error_m}");
                    assert!(other_position_error_m < 1e-9);
                }
                other => panic!("{other:?}"),
            }
            assert_eq!(r.reason(), Reason::ZeroVariantMismatch);
            assert!(r.to_string().contains("firmware version"), "{r}");
        }
    }
}

#[test]
fn the_zero_variant_thresholds_are_3_mm_and_half_a_degree() {
    let g = gate(ZeroVariant::Shifted2Deg, None);
    let base = input(Q, ZeroVariant::Shifted2Deg);
    let dir = Vector3::new(1.0, -2.0, 0.5).normalize();
    let shifted = |d: f64| {
        let mut i = base;
        let p = Vector3::from(i.end_pose_xyz_m) + dir * d;
        i.end_pose_xyz_m = p.into();
        i
    };
    assert!(g.check(&shifted(0.0029)).is_ok());
    let r = refusal(&g, &shifted(0.0031));
    match r {
        // Neither variant is within 3 mm: no likely variant, and the message says what else to check.
        EnableRefusal::ZeroVariantMismatch { likely: None, position_error_m, .. } => {
            assert!((position_error_m - 0.0031).abs() < 1e-9)
        }
        other => panic!("{other:?}"),
    }
    assert!(r.to_string().contains("neither zero variant matches"), "{r}");

    let rotated = |deg: f64| {
        let mut i = base;
        let [rx, ry, rz] = i.end_pose_rpy_rad;
        let q = UnitQuaternion::from_euler_angles(rx, ry, rz)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), deg.to_radians());
        let (a, b, c) = q.euler_angles();
        i.end_pose_rpy_rad = [a, b, c];
        i
    };
    assert!(g.check(&rotated(0.49)).is_ok());
    assert!(matches!(refusal(&g, &rotated(0.51)), EnableRefusal::ZeroVariantMismatch { likely: None, .. }));
}

#[test]
fn an_unconfigured_gripper_refuses_with_configure_the_gripper() {
    let g = gate(ZeroVariant::Shifted2Deg, None);
    let mut i = input(Q, ZeroVariant::Shifted2Deg);
    for stroke in [0.0, f64::NAN] {
        i.gripper_max_stroke_m = stroke;
        let r = refusal(&g, &i);
        assert_eq!((r, r.reason()), (EnableRefusal::GripperNotConfigured, Reason::GripperFault));
        assert!(r.to_string().contains("configure the gripper (0x47D)"), "{r}");
    }
}

#[test]
fn a_gate_needs_one_model_of_each_variant() {
    let err = StartupGate::new(
        StartupConfig::default(),
        model(ZeroVariant::Shifted2Deg),
        model(ZeroVariant::Shifted2Deg),
        None,
    )
    .unwrap_err();
    assert!(matches!(err, GateError::VariantsNotDistinct { .. }));
    assert!(err.to_string().contains("once per"), "{err}");
    let bad = StartupConfig { zero_variant_position_m: -1.0, ..StartupConfig::default() };
    let err =
        StartupGate::new(bad, model(ZeroVariant::Shifted2Deg), model(ZeroVariant::UrdfOriginal), None).unwrap_err();
    assert!(err.to_string().contains("supervisor.startup.zero_variant_position_m"), "{err}");
}
