//! The supervisor's config: SPEC §5's defaults under their names, unknown keys refused, invalid values explained.

use hvla_safety::supervisor::{
    CommissioningProfile, MAX_TX_DROP_LIMIT_PER_S, ShutdownConfig, StartupConfig, Supervisor, SupervisorConfig,
};

#[test]
fn defaults_are_spec_section_5s() {
    let c = SupervisorConfig::default();
    assert_eq!((c.feedback_stale_s, c.feedback_lost_s, c.estop_on_feedback_loss), (0.025, 0.1, false));
    assert_eq!((c.track_err_base_rad, c.track_lag_s), (0.05, 0.05));
    assert_eq!((c.frozen_feedback_s, c.frozen_min_cmd_speed_rad_s), (0.1, 0.05));
    assert_eq!((c.silent_drift_rad, c.drift_suspect_s), (0.03, 0.5));
    assert_eq!((c.deadline_miss_limit, c.tx_drop_limit_per_s), (3, 10));
    assert_eq!((c.starvation_to_holding_s, c.resume_after_s), (2.0, 0.5));
    let s = StartupConfig::default();
    assert_eq!((s.fresh_feedback_s, s.feedback_agree_rad, s.zero_variant_position_m), (0.02, 0.01, 0.003));
    assert!((s.limits_tolerance_rad.to_degrees() - 1.0).abs() < 1e-12);
    assert!((s.zero_variant_rotation_rad.to_degrees() - 0.5).abs() < 1e-12);
    let p = ShutdownConfig::default();
    assert_eq!((p.park_enabled, p.park_pose_rad, p.park_tolerance_rad), (true, [0.0; 6], 0.02));
    assert_eq!((p.park_speed_rad_s, p.park_margin_rad), (0.3, 0.005));
    c.validate().unwrap();
}

#[test]
fn toml_with_a_few_keys_keeps_the_other_defaults_and_unknown_keys_are_errors() {
    let c: SupervisorConfig = toml::from_str(
        "feedback_stale_s = 0.03\nestop_on_feedback_loss = true\n[shutdown]\npark_enabled = false\n\
         [startup]\nzero_variant_position_m = 0.004\n",
    )
    .unwrap();
    assert_eq!((c.feedback_stale_s, c.estop_on_feedback_loss, c.shutdown.park_enabled), (0.03, true, false));
    assert_eq!((c.feedback_lost_s, c.startup.zero_variant_position_m), (0.1, 0.004));
    for bad in ["feedback_stale_ms = 25", "[shutdown]\npark = true", "[startup]\nfresh_s = 0.02"] {
        let e = toml::from_str::<SupervisorConfig>(bad).unwrap_err();
        assert!(e.to_string().contains("unknown field"), "{e}");
    }
    let p: CommissioningProfile = toml::from_str("joint_minus_motor_rad = [0.0, 0.01, 0.0, 0.0, 0.0, -0.02]").unwrap();
    assert_eq!(p.joint_minus_motor_rad[5], -0.02);
}

#[test]
fn invalid_values_are_refused_with_the_key_and_what_is_allowed() {
    type Edit = fn(&mut SupervisorConfig);
    let cases: [(Edit, &str); 7] = [
        (|c| c.feedback_stale_s = -0.01, "supervisor.feedback_stale_s"),
        (|c| c.feedback_lost_s = 0.02, "supervisor.feedback_lost_s"),
        (|c| c.holding_current_a[2] = f64::NAN, "supervisor.holding_current_a"),
        (|c| c.deadline_miss_limit = 0, "supervisor.deadline_miss_limit"),
        (|c| c.tx_drop_limit_per_s = MAX_TX_DROP_LIMIT_PER_S + 1, "supervisor.tx_drop_limit_per_s"),
        (|c| c.startup.fresh_feedback_s = 0.0, "supervisor.startup.fresh_feedback_s"),
        (|c| c.shutdown.park_pose_rad[1] = f64::INFINITY, "shutdown.park_pose_rad"),
    ];
    for (edit, key) in cases {
        let mut c = SupervisorConfig::default();
        edit(&mut c);
        let e = Supervisor::new(c, None).unwrap_err();
        assert_eq!(e.key, key);
        assert!(e.to_string().contains("must be"), "{e}");
    }
    let bad = CommissioningProfile { joint_minus_motor_rad: [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0] };
    let e = Supervisor::new(SupervisorConfig::default(), Some(bad)).unwrap_err();
    assert!(e.to_string().contains("hvla commission"), "{e}");
}
