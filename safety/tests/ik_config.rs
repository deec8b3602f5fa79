//! `IkConfig`: SPEC section 5 defaults, TOML with unknown keys refused, and validation errors that name the key.

use hvla_safety::ik::{IkConfig, IkPreparer};
use hvla_safety::kinematics::{ArmModel, KinematicsConfig, ZeroVariant, bundled_urdf_path};

#[test]
fn defaults_are_the_spec_values() {
    let c = IkConfig::default();
    assert_eq!(c.ik_rot_weight_m_per_rad, 0.1);
    assert_eq!(c.ik_sigma_threshold, 0.02);
    assert_eq!(c.ik_damping_max_m, 0.05);
    assert_eq!(c.joint_margin_rad, 0.05);
    assert_eq!((c.residual_limit_m, c.residual_limit_rad), (0.002, 0.02));
    assert_eq!((c.branch_jump_factor, c.v_max_rad_s), (1.5, 1.5));
    assert!(c.iterations >= 1 && !c.always_clarabel);
    assert_eq!(c.branch_jump_limit_rad(30.0), 1.5 * 1.5 / 30.0);
    c.validate().expect("defaults validate");
}

#[test]
fn toml_fills_defaults_and_refuses_unknown_keys() {
    let c: IkConfig = toml::from_str("").expect("empty table");
    assert_eq!(c, IkConfig::default());
    let c: IkConfig = toml::from_str("iterations = 12\nik_sigma_threshold = 0.01").expect("partial table");
    assert_eq!((c.iterations, c.ik_sigma_threshold, c.ik_damping_max_m), (12, 0.01, 0.05));
    let err = toml::from_str::<IkConfig>("ik_sigma = 0.01").expect_err("typo");
    assert!(err.to_string().contains("ik_sigma"), "{err}");
}

#[test]
fn invalid_values_are_named() {
    let model = ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default())
        .expect("asset loads");
    let cases = [
        (IkConfig { iterations: 0, ..IkConfig::default() }, "ik.iterations = 0"),
        (IkConfig { ik_rot_weight_m_per_rad: -0.1, ..IkConfig::default() }, "ik.ik_rot_weight_m_per_rad = -0.1"),
        (IkConfig { residual_limit_m: f64::NAN, ..IkConfig::default() }, "ik.residual_limit_m = NaN"),
        (IkConfig { v_max_rad_s: f64::INFINITY, ..IkConfig::default() }, "ik.v_max_rad_s = inf"),
    ];
    for (config, expected) in cases {
        let err = IkPreparer::new(config, [model.clone(), model.clone()]).expect_err("invalid");
        let text = err.to_string();
        assert!(text.starts_with(expected) && text.contains("must be"), "{text}");
    }
}
