//! Forward kinematics against two independent oracles: the `k` crate on the same URDF, and the SDK's DH table
//! (protocol §5.4) for both zero variants; plus the model's loading errors and the project asset.
#![allow(non_snake_case)] // frame names: world_T_base, base_T_ee

mod common;

use common::{Rng, model};
use hvla_safety::firmware::FirmwareVersion;
use hvla_safety::kinematics::{
    ArmModel, JOINT_COUNT, KinematicsConfig, KinematicsError, LinkId, ZeroVariant, bundled_urdf_path,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::FRAC_PI_2;

const CONFIGS: usize = 5000;
const POS_TOL_M: f64 = 1e-4;
const ROT_TOL_RAD: f64 = 0.01 * std::f64::consts::PI / 180.0;

/// Position and rotation difference of two poses.
fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    ((a.translation.vector - b.translation.vector).norm(), a.rotation.angle_to(&b.rotation))
}

fn from_k(t: &k::nalgebra::Isometry3<f64>) -> Isometry3<f64> {
    let v = t.translation.vector;
    let q = t.rotation.quaternion().coords;
    Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

/// The URDF's joint6 origin is 8.8259e-5 m off the J5 axis along link5 x; the SDK's DH table has a₅ = 0.
const URDF_JOINT6_X_OFFSET_MM: f64 = 0.088259;

/// The SDK's modified-DH forward kinematics to the flange (protocol §5.4), metres; `a5_mm` = 0 is the
/// published table.
fn dh_flange(q: &[f64; JOINT_COUNT], variant: ZeroVariant, a5_mm: f64) -> Isometry3<f64> {
    let alpha = [0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2];
    let a_mm = [0.0, 0.0, 285.03, -21.98, 0.0, a5_mm];
    let d_mm = [123.0, 0.0, 0.0, 250.75, 0.0, 91.0];
    let offset_deg: [f64; JOINT_COUNT] = match variant {
        ZeroVariant::UrdfOriginal => [0.0, -174.22, -100.78, 0.0, 0.0, 0.0],
        ZeroVariant::Shifted2Deg => [0.0, -172.22, -102.78, 0.0, 0.0, 0.0],
    };
    let mut t = Isometry3::identity();
    for i in 0..JOINT_COUNT {
        t = t
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha[i])
            * Translation3::new(a_mm[i] / 1000.0, 0.0, 0.0)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i] + offset_deg[i].to_radians())
            * Translation3::new(0.0, 0.0, d_mm[i] / 1000.0);
    }
    t
}

fn k_chain() -> k::Chain<f64> {
    k::Chain::<f64>::from_urdf_file(bundled_urdf_path()).expect("k loads the asset")
}

#[test]
fn fk_matches_k_for_every_link_in_both_variants() {
    let chain = k_chain();
    let names = ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6"];
    let nodes: Vec<_> = names.iter().map(|n| chain.find(n).expect(n).clone()).collect();
    let mut rng = Rng::new(0x6b5f_6f72_6163_6c65);
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        let m = model(variant);
        let offsets = variant.urdf_minus_firmware_rad();
        let (mut max_p, mut max_r) = (0.0_f64, 0.0_f64);
        for _ in 0..CONFIGS {
            let q = rng.joints(&m, 0.2);
            for (node, (qi, oi)) in nodes.iter().zip(q.iter().zip(offsets)) {
                // k sees the unmodified URDF, so it gets URDF angles: q_urdf = q_fw + offset.
                node.set_joint_position_unchecked(qi + oi);
            }
            chain.update_transforms();
            let f = m.frames(&q, &Isometry3::identity());
            for (i, node) in nodes.iter().enumerate() {
                let k_pose = from_k(&node.world_transform().expect("updated"));
                let (p, r) = pose_error(&k_pose, &f.world_T_link[i + 1]);
                max_p = max_p.max(p);
                max_r = max_r.max(r);
            }
            let (p, r) = pose_error(&m.base_T_flange(&q), f.world_T(LinkId::Link6));
            assert!(p < 1e-12 && r < 1e-12, "base_T_flange disagrees with frames()");
        }
        println!("{variant:?} vs k over {CONFIGS} configs: {max_p:.3e} m, {max_r:.3e} rad");
        // Same file, same maths: agreement is at rounding level, far inside the 0.1 mm / 0.01° requirement.
        assert!(max_p < 1e-9 && max_r < 1e-9, "{variant:?}: {max_p} m, {max_r} rad");
    }
}

/// Worst flange position and rotation error against the DH table over `CONFIGS` random configurations, and
/// the smallest position error against the *other* variant's table.
fn dh_errors(variant: ZeroVariant, a5_mm: f64, seed: u64) -> (f64, f64, f64) {
    let m = model(variant);
    let mut rng = Rng::new(seed);
    let (mut max_p, mut max_r, mut other_min) = (0.0_f64, 0.0_f64, f64::INFINITY);
    for _ in 0..CONFIGS {
        let q = rng.joints(&m, 0.0);
        let fk = m.base_T_flange(&q);
        let (p, r) = pose_error(&fk, &dh_flange(&q, variant, a5_mm));
        max_p = max_p.max(p);
        max_r = max_r.max(r);
        let (p_other, _) = pose_error(&fk, &dh_flange(&q, variant.other(), a5_mm));
        other_min = other_min.min(p_other);
    }
    println!(
        "{variant:?} vs DH (a5 = {a5_mm} mm) over {CONFIGS} configs: {:.4} mm, {:.5}°; other variant ≥ {:.2} mm",
        max_p * 1e3,
        max_r.to_degrees(),
        other_min * 1e3
    );
    (max_p, max_r, other_min)
}

#[test]
fn fk_matches_the_sdk_dh_table_for_both_variants() {
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        // The DH table with the URDF's own J6 offset: the requirement, < 0.1 mm and < 0.01°.
        let (p, r, other) = dh_errors(variant, URDF_JOINT6_X_OFFSET_MM, 0x0064_685f_7461_626c);
        assert!(p < POS_TOL_M, "{variant:?}: {} mm", p * 1e3);
        assert!(r < ROT_TOL_RAD, "{variant:?}: {}°", r.to_degrees());
        // The variants are really told apart: the wrong table is ~1 cm off everywhere.
        assert!(other > 50.0 * POS_TOL_M, "{variant:?}: {other}");

        // The published table as is: the 0.088 mm J6 offset it lacks (plus its 0.01°-rounded J2/J3 offsets)
        // puts about a quarter of the configurations a little over 0.1 mm; measured worst 0.110 mm.
        let (p, r, _) = dh_errors(variant, 0.0, 0x7075_626c_6973_6864);
        assert!(p < 0.12e-3, "{variant:?}: {} mm", p * 1e3);
        assert!(r < ROT_TOL_RAD, "{variant:?}: {}°", r.to_degrees());
    }
}

#[test]
fn zero_pose_flange_matches_the_documented_recomputation() {
    // Protocol §5.4: old (54.95, 0, 203.39) mm, new (56.13, 0, 213.27) mm, pitch 85° both.
    for (variant, expected_mm) in
        [(ZeroVariant::UrdfOriginal, [54.95, 0.0, 203.39]), (ZeroVariant::Shifted2Deg, [56.13, 0.0, 213.27])]
    {
        let t = model(variant).base_T_flange(&[0.0; JOINT_COUNT]);
        let p_mm = t.translation.vector * 1e3;
        for k in 0..3 {
            assert!((p_mm[k] - expected_mm[k]).abs() < 0.1, "{variant:?}: {p_mm:?}");
        }
        let (roll, pitch, yaw) = t.rotation.euler_angles();
        assert!(roll.abs() < 1e-3 && yaw.abs() < 1e-3, "{variant:?}: {roll} {yaw}");
        assert!((pitch.to_degrees() - 85.0).abs() < 0.05, "{variant:?}: {pitch}");
    }
}

#[test]
fn tcp_is_the_configured_distance_along_the_flange_z() {
    let mut rng = Rng::new(7);
    for tcp_offset_m in [0.145, 0.2] {
        let m =
            ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig { tcp_offset_m })
                .unwrap();
        for _ in 0..100 {
            let q = rng.joints(&m, 0.0);
            let flange = m.base_T_flange(&q);
            let expected = flange * Translation3::new(0.0, 0.0, tcp_offset_m);
            let (p, r) = pose_error(&expected, &m.base_T_ee(&q));
            assert!(p < 1e-12 && r < 1e-12);
        }
    }
    assert_eq!(KinematicsConfig::default().tcp_offset_m, 0.145);
}

#[test]
fn zero_variant_follows_the_firmware_version() {
    let v = |s: &str| ZeroVariant::for_firmware(s.parse::<FirmwareVersion>().unwrap());
    assert_eq!(v("S-V1.5-8"), ZeroVariant::UrdfOriginal);
    assert_eq!(v("S-V1.6-2"), ZeroVariant::UrdfOriginal);
    assert_eq!(v("S-V1.6-3"), ZeroVariant::Shifted2Deg);
    assert_eq!(v("S-V1.8-9"), ZeroVariant::Shifted2Deg);
    assert_eq!(v("S-V2.0-0"), ZeroVariant::Shifted2Deg);
    let d = ZeroVariant::Shifted2Deg.urdf_minus_firmware_rad();
    assert_eq!(d[1], 2.0_f64.to_radians());
    assert_eq!(d[2], -(2.0_f64.to_radians()));
    assert_eq!(ZeroVariant::UrdfOriginal.urdf_minus_firmware_rad(), [0.0; 6]);
}

#[test]
fn asset_limits_are_firmware_limits_with_joint1_corrected() {
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        let l = *model(variant).limits();
        // Never shifted by the zero variant (SPEC §1).
        assert_eq!(l.lower_rad, [-2.618, 0.0, -2.967, -1.745, -1.22, -2.0944]);
        // 3.14 is the file's J2 limit, not π.
        #[allow(clippy::approx_constant)]
        let upper = [2.618, 3.14, 0.0, 1.745, 1.22, 2.0944];
        assert_eq!(l.upper_rad, upper);
    }
    let text = std::fs::read_to_string(bundled_urdf_path()).unwrap();
    let head: String = text.lines().take(10).collect();
    assert!(head.contains("2.168") && head.contains("2.618") && head.contains("piper_ros#23"));
    // The shared original, where this checkout has it beside the repository: one line differs besides the
    // added comment.
    let shared = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/robot/piper_description.urdf");
    if let Ok(original) = std::fs::read_to_string(shared) {
        let ours: Vec<&str> = text.lines().filter(|l| !l.is_empty()).collect();
        let theirs: Vec<&str> = original.lines().filter(|l| !l.is_empty()).collect();
        let comment_lines = ours.len() - theirs.len();
        assert_eq!(ours[0], theirs[0]);
        let differing: Vec<_> = ours[1 + comment_lines..].iter().zip(&theirs[1..]).filter(|(a, b)| a != b).collect();
        assert_eq!(differing.len(), 1, "{differing:?}");
        assert!(differing[0].0.contains("upper=\"2.618\"") && differing[0].1.contains("upper=\"2.168\""));
    } else {
        println!("shared/ not beside the checkout: skipped the diff against the original URDF");
    }
}

fn load_err(urdf: &str) -> KinematicsError {
    ArmModel::from_urdf_str(urdf, ZeroVariant::UrdfOriginal, &KinematicsConfig::default()).expect_err("must be refused")
}

#[test]
fn loading_errors_are_typed_and_say_what_to_do() {
    let missing = ArmModel::from_urdf_file(
        std::path::Path::new("/nonexistent/piper.urdf"),
        ZeroVariant::UrdfOriginal,
        &KinematicsConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(missing, KinematicsError::UrdfNotFound { .. }));
    assert!(missing.to_string().contains("assets/piper_description.urdf"));

    let asset = std::fs::read_to_string(bundled_urdf_path()).unwrap();
    let e = load_err(&asset.replace("name=\"joint4\"", "name=\"jointX\""));
    assert_eq!(e, KinematicsError::MissingJoint { joint: "joint4" });
    assert!(e.to_string().contains("joint1..joint6"));

    let e = load_err(
        &asset.replace("<joint name=\"joint3\" type=\"revolute\">", "<joint name=\"joint3\" type=\"prismatic\">"),
    );
    assert!(
        matches!(&e, KinematicsError::WrongJointType { joint, expected: "revolute", .. } if joint == "joint3"),
        "{e:?}"
    );
    assert!(e.to_string().contains("revolute"));

    let e = load_err(&asset.replacen("<parent link=\"link4\" />", "<parent link=\"link2\" />", 1));
    assert!(matches!(&e, KinematicsError::BrokenChain { joint, .. } if joint == "joint5"), "{e:?}");

    let e = load_err("<robot name=\"x\"><link name=");
    assert!(matches!(e, KinematicsError::UrdfInvalid { .. }), "{e:?}");

    let e = load_err(&asset.replace("upper=\"3.14\"", "upper=\"-1\""));
    assert!(matches!(&e, KinematicsError::BadLimits { joint, .. } if joint == "joint2"), "{e:?}");

    let e = ArmModel::from_urdf_str(&asset, ZeroVariant::UrdfOriginal, &KinematicsConfig { tcp_offset_m: f64::NAN })
        .unwrap_err();
    assert!(matches!(e, KinematicsError::BadTcpOffset { .. }));

    // A file without the gripper still gives an arm, just no fingers.
    let no_gripper: String = {
        let cut = asset.find("<joint name=\"joint7\"").unwrap();
        let end = asset[cut..].find("</joint>").unwrap() + cut + "</joint>".len();
        let mut s = asset.clone();
        s.replace_range(cut..end, "");
        s
    };
    let m = ArmModel::from_urdf_str(&no_gripper, ZeroVariant::UrdfOriginal, &KinematicsConfig::default()).unwrap();
    assert!(m.fingers().is_none());
}

#[test]
fn fingers_open_symmetrically_by_half_the_stroke() {
    let m = model(ZeroVariant::UrdfOriginal);
    let [f1, f2] = m.fingers().expect("the asset has a gripper");
    let stroke_m = 0.05;
    let p1 = f1.link6_T_finger(0.5 * stroke_m).translation.vector;
    let p2 = f2.link6_T_finger(-0.5 * stroke_m).translation.vector;
    assert!((p1 - p2).norm() - stroke_m < 1e-9, "{p1:?} {p2:?}");
    assert!((p1.z - 0.1358).abs() < 1e-6 && (p2.z - 0.1358).abs() < 1e-6);
    assert!(p1.y < 0.0 && p2.y > 0.0);
    // Clamped to the URDF's 35 mm per finger.
    let wide = f1.link6_T_finger(1.0).translation.vector;
    assert!((wide.y + 0.035).abs() < 1e-6, "{wide:?}");
}

#[test]
fn kinematics_config_parses_with_defaults_and_rejects_unknown_keys() {
    let c: KinematicsConfig = toml::from_str("tcp_offset_m = 0.2").unwrap();
    assert_eq!(c.tcp_offset_m, 0.2);
    let c: KinematicsConfig = toml::from_str("").unwrap();
    assert_eq!(c, KinematicsConfig::default());
    let e = toml::from_str::<KinematicsConfig>("tcp_offset = 0.2").unwrap_err();
    assert!(e.to_string().contains("tcp_offset"), "{e}");
}
