//! `hvla commission` against hil_mock in simulated time: for each firmware variant it picks the right units and zero
//! variant, measures rates, the MOVE J lag and the motor offsets within tolerance, writes a profile that loads back,
//! puts the limits back after the flash step, refuses an arm that fits no hypothesis, and without permission infers
//! the units by plausibility (unverified) and writes nothing. Plus `hvla commission` itself on `mem:` buses.

use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};

use hvla_daemon::commission::link::SimLink;
use hvla_daemon::commission::profile::{FirmwareProfileFile, Method};
use hvla_daemon::commission::{
    Permissions, Refusal, Report, commission, step_response, unit_by_plausibility, units_matching,
};
use hvla_daemon::config::Config;
use hvla_drivers::protocol::FirmwareVersion;
use hvla_drivers::time::MonoTime;
use hvla_hil_mock::dh::DhOffsets;
use hvla_hil_mock::faults::ArmName;
use hvla_hil_mock::firmware::{FirmwareVariant, FollowerConfig};
use hvla_hil_mock::world::WorldConfig;
use hvla_safety::kinematics::{ArmModel, ZeroVariant};

const ALL: Permissions = Permissions { motion: true, flash_write: true };
const NONE: Permissions = Permissions { motion: false, flash_write: false };

fn scratch() -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "hvla-commission-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("create a scratch folder");
    dir
}

fn models() -> [ArmModel; 2] {
    let c = Config::default_in_process();
    [c.arm_model(ZeroVariant::UrdfOriginal).unwrap(), c.arm_model(ZeroVariant::Shifted2Deg).unwrap()]
}

fn rig(left: FollowerConfig) -> SimLink {
    let world = WorldConfig { left, ..WorldConfig::default() };
    SimLink::new(world, &"mem:left".parse().unwrap(), Some(&"mem:left_leader".parse().unwrap())).unwrap()
}

fn run(link: &mut SimLink, permissions: Permissions) -> Result<Report, Refusal> {
    commission(link, "mem:left", true, &models(), permissions, &mut |_| false)
}

fn follower(variant: FirmwareVariant) -> FollowerConfig {
    FollowerConfig { variant, ..FollowerConfig::default() }
}

#[test]
fn picks_the_units_and_zero_variant_of_each_firmware_variant() {
    struct Case {
        name: &'static str,
        firmware: &'static str,
        variant: FirmwareVariant,
        speed_unit: f64,
        accel_unit: f64,
        zero: ZeroVariant,
        string_disagrees: bool,
    }
    let v = FirmwareVariant::default;
    let cases = [
        Case {
            name: "piper_sdk units",
            firmware: "S-V1.8-6",
            variant: v(),
            speed_unit: 1e-3,
            accel_unit: 1e-3,
            zero: ZeroVariant::Shifted2Deg,
            string_disagrees: false,
        },
        Case {
            name: "pyAgxArm units",
            firmware: "S-V1.8-6",
            variant: FirmwareVariant { speed_rad_s_per_raw: 1e-2, accel_rad_s2_per_raw: 1e-2, ..v() },
            speed_unit: 1e-2,
            accel_unit: 1e-2,
            zero: ZeroVariant::Shifted2Deg,
            string_disagrees: false,
        },
        Case {
            name: "mixed units, old zero",
            firmware: "S-V1.6-2",
            variant: FirmwareVariant { speed_rad_s_per_raw: 1e-2, ..v() },
            speed_unit: 1e-2,
            accel_unit: 1e-3,
            zero: ZeroVariant::UrdfOriginal,
            string_disagrees: false,
        },
        Case {
            name: "new string, old zero",
            firmware: "S-V1.8-6",
            variant: FirmwareVariant { end_pose_zero: Some(DhOffsets::Old), accel_rad_s2_per_raw: 1e-2, ..v() },
            speed_unit: 1e-3,
            accel_unit: 1e-2,
            zero: ZeroVariant::UrdfOriginal,
            string_disagrees: true,
        },
        Case {
            name: "old string, new zero",
            firmware: "S-V1.5-2",
            variant: FirmwareVariant { end_pose_zero: Some(DhOffsets::New), ..v() },
            speed_unit: 1e-3,
            accel_unit: 1e-3,
            zero: ZeroVariant::Shifted2Deg,
            string_disagrees: true,
        },
    ];
    for c in cases {
        let firmware: FirmwareVersion = c.firmware.parse().unwrap();
        let mut link = rig(FollowerConfig { firmware, ..follower(c.variant) });
        let r = run(&mut link, ALL).unwrap_or_else(|e| panic!("{}: {e}", c.name));
        let p = &r.profile;
        assert_eq!(p.firmware, c.firmware, "{}", c.name);
        assert_eq!(p.joint_max_speed_unit.value, Some(c.speed_unit), "{}", c.name);
        assert!(p.joint_max_speed_unit.verified, "{}", c.name);
        assert_eq!(p.joint_max_speed_unit.method, Method::FactoryDefaults, "{}", c.name);
        assert_eq!(p.motor_max_accel_unit.value, Some(c.accel_unit), "{}", c.name);
        assert!(p.motor_max_accel_unit.verified, "{}", c.name);
        assert_eq!(p.motor_max_accel_unit.method, Method::WriteAndReadBack, "{}", c.name);
        assert_eq!(p.zero_variant.value, Some(c.zero), "{}", c.name);
        assert!(p.zero_variant.verified, "{}", c.name);
        assert_eq!(!p.zero_variant.reason.is_empty(), c.string_disagrees, "{}: {}", c.name, p.zero_variant.reason);
        // The right variant fits to well under the start-up tolerance at every pose (three with motion).
        let k = if c.zero == ZeroVariant::UrdfOriginal { "urdf_original" } else { "shifted2_deg" };
        let errs = &p.zero_variant.evidence[&format!("fk_error_mm_{k}")];
        assert_eq!(errs.len(), 3, "{}", c.name);
        assert!(errs.iter().all(|e| *e < 0.5), "{}: {errs:?}", c.name);
        // The codec profile the daemon derives speaks these units.
        let codec = p.codec_profile(firmware);
        assert_eq!(codec.joint_max_speed_rad_s_per_raw, c.speed_unit);
        assert_eq!(codec.motor_max_accel_rad_s2_per_raw, c.accel_unit);
    }
}

#[test]
fn detects_the_0x477_polarity_and_restores_the_switch() {
    for (on_code, initially_on) in [(0x01u8, false), (0x02, true), (0x02, false)] {
        let variant = FirmwareVariant {
            link_feedback_on_code: on_code,
            link_feedback_initially_on: initially_on,
            ..Default::default()
        };
        let mut link = rig(follower(variant));
        let r = run(&mut link, ALL).unwrap();
        let item = &r.profile.link_feedback_on_code;
        assert_eq!(item.value, Some(on_code));
        assert!(item.verified);
        assert_eq!(item.method, Method::SwitchAndWatch);
        assert_eq!(link.world().follower(ArmName::Left).unwrap().link_feedback_on, initially_on, "restored as found");
    }
}

#[test]
fn measures_rates_lag_and_offsets_within_tolerance() {
    let offsets = [0.0, 0.02, -0.015, 0.003, 0.01, -0.005];
    let initial = [0.2, 0.0, 0.0, 0.1, -0.1, 0.3];
    for (lag_s, high_hz, low_hz) in [(0.02, 200.0, 40.0), (0.05, 200.0, 40.0), (0.1, 100.0, 20.0)] {
        let variant = FirmwareVariant {
            joint_minus_motor_rad: offsets,
            high_rate_hz: high_hz,
            low_rate_hz: low_hz,
            ..Default::default()
        };
        let mut link = rig(FollowerConfig { track_lag_s: lag_s, initial_q_rad: initial, ..follower(variant) });
        let r = run(&mut link, ALL).unwrap();
        let p = &r.profile;
        let rates = p.feedback_rates.value.unwrap();
        assert!((rates.arm_hz / high_hz - 1.0).abs() < 0.01, "{rates:?}");
        assert!((rates.motor_high_speed_hz / high_hz - 1.0).abs() < 0.01, "{rates:?}");
        assert!((rates.motor_low_speed_hz / low_hz - 1.0).abs() < 0.01, "{rates:?}");
        assert_eq!(p.feedback_rates.reason.is_empty(), high_hz == 200.0, "{}", p.feedback_rates.reason);
        let leader = p.leader_emit_hz.value.unwrap();
        assert!((leader / 200.0 - 1.0).abs() < 0.01, "leader {leader} Hz");

        let lag = p.move_j_lag.value.unwrap();
        assert!(p.move_j_lag.verified);
        assert!((lag.step_rad - 0.05).abs() < 1e-12 && lag.speed_pct == 10);
        if lag_s * lag_s * 5.0 >= 1e-2 {
            // The mock's approach settles into its loop's exponential well before 1.5 mrad when accel · lag² is far
            // above that: the time constant is the lag itself.
            assert!((lag.tail_time_constant_s / lag_s - 1.0).abs() < 0.15, "lag {lag_s} s: {lag:?}");
        } else {
            // A fast loop: the 5 rad/s² limit shapes the end, so it can only be faster than the step's t95.
            assert!(lag.tail_time_constant_s < lag.t95_s, "lag {lag_s} s: {lag:?}");
        }
        // 0.05 rad at 10 % of 3 rad/s takes at least 0.17 s.
        assert!(lag.t95_s > 0.15 && lag.t95_s < 0.6, "{lag:?}");
        assert!(lag.dead_time_s <= 0.02, "{lag:?}");
        assert!(lag.overshoot_rad < 1e-3, "{lag:?}");

        let measured = p.joint_minus_motor_rad.value.unwrap();
        assert!(p.joint_minus_motor_rad.verified);
        for j in 0..6 {
            // Motor positions come in 0.001 rad steps.
            assert!((measured[j] - offsets[j]).abs() <= 1e-3, "J{}: {measured:?}", j + 1);
        }
        assert!(p.joint_minus_motor_rad.evidence.contains_key("pose2_joint_minus_motor_rad"));
        assert_eq!(p.commissioning_profile().unwrap().joint_minus_motor_rad, measured);

        // Back where it was, and disabled as found.
        let fw = link.world().follower(ArmName::Left).unwrap();
        for j in 0..6 {
            assert!((fw.q_rad[j] - initial[j]).abs() < 2e-3, "J{} at {} not {}", j + 1, fw.q_rad[j], initial[j]);
        }
        assert!(fw.enabled.iter().all(|e| !e));
        assert!(!p.camera_latency_s.verified);
        assert!(p.camera_latency_s.reason.contains("physical camera"));
    }
}

#[test]
fn restores_the_recorded_limits_after_the_flash_step() {
    let variant = FirmwareVariant {
        flash_max_speed_rad_s: Some([2.0, 2.0, 2.5, 1.5, 3.0, 2.0]),
        flash_max_accel_rad_s2: Some([3.0, 3.0, 2.0, 4.0, 5.0, 3.5]),
        ..Default::default()
    };
    let mut link = rig(follower(variant.clone()));
    let before = link.world().follower(ArmName::Left).unwrap().clone();
    let r = run(&mut link, ALL).unwrap();
    assert_eq!(r.restored_limits, Some(r.recorded_limits));
    assert_eq!(r.recorded_limits.max_speed_raw, [2000.0, 2000.0, 2500.0, 1500.0, 3000.0, 2000.0]);
    let after = link.world().follower(ArmName::Left).unwrap();
    assert_eq!(after.limits_rad, before.limits_rad);
    for j in 0..6 {
        assert!((after.max_speed_rad_s[j] - before.max_speed_rad_s[j]).abs() < 1e-9, "J{} speed", j + 1);
        assert!((after.max_accel_rad_s2[j] - before.max_accel_rad_s2[j]).abs() < 1e-9, "J{} accel", j + 1);
    }
    // The evidence shows the factory values it learned from, and the unit.
    let speed = &r.profile.joint_max_speed_unit;
    assert_eq!(speed.evidence["factory_raw"], vec![3000.0; 6]);
    assert_eq!(speed.evidence["current_raw"], r.recorded_limits.max_speed_raw.to_vec());
}

#[test]
fn refuses_an_arm_that_fits_no_hypothesis() {
    let v = FirmwareVariant::default;
    let cases: [(&str, FirmwareVariant, Permissions, &str); 4] = [
        (
            "accel reply implausible in every unit",
            FirmwareVariant { accel_rad_s2_per_raw: 1e-4, ..v() },
            ALL,
            "accel_unit_unknown",
        ),
        (
            "the same without flash writes",
            FirmwareVariant { accel_rad_s2_per_raw: 1e-4, ..v() },
            NONE,
            "accel_unit_unknown",
        ),
        (
            "FK matching neither zero",
            FirmwareVariant { end_pose_joint_bias_rad: [0.0, 0.02, 0.0, 0.0, 0.0, 0.0], ..v() },
            ALL,
            "zero_variant_unknown",
        ),
        (
            "speed reply implausible in every unit",
            FirmwareVariant { speed_rad_s_per_raw: 1e-1, ..v() },
            ALL,
            "speed_unit_unknown",
        ),
    ];
    for (name, variant, permissions, reason) in cases {
        let mut link = rig(follower(variant));
        let before = link.world().follower(ArmName::Left).unwrap().clone();
        let e = run(&mut link, permissions).map(|r| r.profile).expect_err(name);
        assert_eq!(e.reason, reason, "{name}: {e}");
        assert!(!e.detail.is_empty());
        // Refused after the flash step: the limits are back all the same.
        let after = link.world().follower(ArmName::Left).unwrap();
        assert_eq!(after.limits_rad, before.limits_rad, "{name}");
        assert_eq!(after.max_speed_rad_s, before.max_speed_rad_s, "{name}");
        assert_eq!(after.max_accel_rad_s2, before.max_accel_rad_s2, "{name}");
    }
}

#[test]
fn without_permission_units_are_inferred_by_plausibility_and_nothing_is_written_or_moved() {
    for (speed_unit, accel_unit) in [(1e-3, 1e-3), (1e-2, 1e-2)] {
        let variant =
            FirmwareVariant { speed_rad_s_per_raw: speed_unit, accel_rad_s2_per_raw: accel_unit, ..Default::default() };
        let mut link = rig(follower(variant));
        let mut asked = Vec::new();
        let r = commission(&mut link, "mem:left", false, &models(), NONE, &mut |q: &str| {
            asked.push(q.to_string());
            false
        })
        .unwrap();
        assert_eq!(asked.len(), 2, "asked for flash writes and for motion: {asked:?}");
        assert!(asked[0].contains("Recorded:"), "the question shows the recorded values: {}", asked[0]);
        let p = &r.profile;
        for item in [&p.joint_max_speed_unit, &p.motor_max_accel_unit] {
            assert!(!item.verified);
            assert_eq!(item.method, Method::Plausibility);
            assert!(item.reason.contains("--allow-flash-write"), "{}", item.reason);
        }
        assert_eq!(p.joint_max_speed_unit.value, Some(speed_unit));
        assert_eq!(p.motor_max_accel_unit.value, Some(accel_unit));
        assert!(r.restored_limits.is_none());
        assert_eq!(p.move_j_lag.value, None);
        assert!(!p.move_j_lag.verified);
        assert_eq!(p.link_feedback_on_code.method, Method::SourcesMajority);
        assert!(!p.joint_minus_motor_rad.verified, "one pose only");
        assert_eq!(p.leader_emit_hz.method, Method::NotMeasured);
        let fw = link.world().follower(ArmName::Left).unwrap();
        assert_eq!(fw.stats.enable_frames, 0, "nothing enabled");
        assert_eq!(fw.stats.targets_received, 0, "no target sent");
    }
}

#[test]
fn the_profile_file_loads_back_and_keeps_the_other_arm() {
    let dir = scratch();
    let path = dir.join("firmware_profile.toml");
    let mut link =
        rig(follower(FirmwareVariant { joint_minus_motor_rad: [0.0, 0.01, 0.0, 0.0, 0.0, 0.0], ..Default::default() }));
    let left = run(&mut link, ALL).unwrap().profile;
    let written = FirmwareProfileFile::write_merged(&path, "left", left.clone()).unwrap();
    assert_eq!(written.left.as_ref(), Some(&left));
    let mut right = left.clone();
    right.bus = "mem:right".to_string();
    FirmwareProfileFile::write_merged(&path, "right", right.clone()).unwrap();
    let loaded = FirmwareProfileFile::load(&path).unwrap();
    assert_eq!(loaded.left, Some(left.clone()));
    assert_eq!(loaded.right, Some(right));
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("[left.joint_max_speed_unit]") && text.contains("verified = true"), "{text}");
    // A file of another format or with a bad value is refused by name.
    let e = FirmwareProfileFile::parse(&text.replace("hvla-firmware-profile-1", "v0")).unwrap_err();
    assert!(e.contains("format"), "{e}");
    let e = FirmwareProfileFile::parse(&text.replace("firmware = \"S-V1.8-6\"", "firmware = \"x\"")).unwrap_err();
    assert!(e.contains("left.firmware"), "{e}");
    // The daemon config reads it.
    let config_text =
        format!("firmware_profile = \"firmware_profile.toml\"\n{}", hvla_daemon::config::DEFAULT_CONFIG_TOML);
    std::fs::write(dir.join("hvla.toml"), config_text).unwrap();
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).unwrap();
    let config = Config::load(&dir.join("hvla.toml")).unwrap();
    let profiles = config.commissioning_profiles();
    assert_eq!(profiles[0], left.commissioning_profile());
    assert!(profiles[1].is_some());
}

#[test]
fn the_cli_commissions_an_in_process_arm() {
    let dir = scratch();
    let mut table: toml::Table = toml::from_str(hvla_daemon::config::DEFAULT_CONFIG_TOML).unwrap();
    let buses = table.get_mut("buses").and_then(|b| b.as_table_mut()).unwrap();
    buses.insert("left_leader".into(), "mem:left_leader".into());
    std::fs::write(dir.join("hvla.toml"), toml::to_string(&table).unwrap()).unwrap();
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).unwrap();
    let out = dir.join("out.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["commission", "--arm", "left", "--allow-motion", "--allow-flash-write", "--out"])
        .arg(&out)
        .arg(dir.join("hvla.toml"))
        .output()
        .expect("run hvla commission");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert_eq!(String::from_utf8_lossy(&run.stdout).trim(), out.display().to_string());
    assert!(stderr.contains("written back and read back"), "{stderr}");
    let file = FirmwareProfileFile::load(&out).unwrap();
    let left = file.left.unwrap();
    assert!(left.joint_max_speed_unit.verified && left.move_j_lag.verified && left.leader_emit_hz.verified);
    assert_eq!(left.zero_variant.value, Some(ZeroVariant::Shifted2Deg));
    assert!(file.right.is_none());

    // Without the flags and without a terminal: nothing written or moved, the items say why, exit 0.
    let run = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["commission", "--arm", "right", "--out"])
        .arg(&out)
        .arg(dir.join("hvla.toml"))
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("stdin is not a terminal"), "{stderr}");
    let file = FirmwareProfileFile::load(&out).unwrap();
    assert!(file.left.is_some(), "the left arm's table is kept");
    assert!(!file.right.unwrap().joint_max_speed_unit.verified);
}

#[test]
fn the_cli_refuses_an_arm_that_fits_no_hypothesis() {
    let dir = scratch();
    // `[mock.left.variant]`: a simulated unit whose 0x47C is in neither documented unit.
    let mut table: toml::Table = toml::from_str(hvla_daemon::config::DEFAULT_CONFIG_TOML).unwrap();
    let variant: toml::Table = toml::from_str("accel_rad_s2_per_raw = 0.0001\ntrack_lag_s = 0.05").unwrap();
    let mut left = toml::Table::new();
    left.insert("variant".into(), variant.into());
    table.get_mut("mock").and_then(|m| m.as_table_mut()).unwrap().insert("left".into(), left.into());
    std::fs::write(dir.join("hvla.toml"), toml::to_string(&table).unwrap()).unwrap();
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).unwrap();
    let out = dir.join("p.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["commission", "--arm", "left", "--allow-motion", "--allow-flash-write", "--out"])
        .arg(&out)
        .arg(dir.join("hvla.toml"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("commissioning refused (accel_unit_unknown)"), "{stderr}");
    assert!(!out.exists(), "no profile from a refused arm");
    // The same config resolves and loads back through `hvla check` (the variant is part of [mock]).
    let check = Command::new(env!("CARGO_BIN_EXE_hvla")).arg("check").arg(dir.join("hvla.toml")).output().unwrap();
    let resolved = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success() && resolved.contains("accel_rad_s2_per_raw"), "{resolved}");
}

#[test]
fn the_cli_refuses_with_exit_1_and_the_reason() {
    let dir = scratch();
    // Bus to an arm that is not there: a mem: bus the world does not offer.
    let config_text = hvla_daemon::config::DEFAULT_CONFIG_TOML.replace("left = \"mem:left\"", "left = \"mem:nowhere\"");
    std::fs::write(dir.join("hvla.toml"), config_text).unwrap();
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["commission", "--arm", "left", "--out"])
        .arg(dir.join("p.toml"))
        .arg(dir.join("hvla.toml"))
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("hvla commission:"), "{stderr}");
    assert!(!dir.join("p.toml").exists());
}

/// Commissions both arms (each in its own in-process world of `variant` followers) into `dir`, and
/// returns the daemon config that names the profile.
fn commissioned_config(dir: &std::path::Path, variant: FirmwareVariant) -> Config {
    let path = dir.join("firmware_profile.toml");
    for side in ["left", "right"] {
        let world =
            WorldConfig { left: follower(variant.clone()), right: follower(variant.clone()), ..Default::default() };
        let url = format!("mem:{side}").parse().unwrap();
        let mut link = SimLink::new(world, &url, None).unwrap();
        let r = commission(&mut link, &url.to_string(), false, &models(), ALL, &mut |_| false).unwrap();
        FirmwareProfileFile::write_merged(&path, side, r.profile).unwrap();
    }
    let text = format!("firmware_profile = \"firmware_profile.toml\"\n{}", hvla_daemon::config::DEFAULT_CONFIG_TOML);
    std::fs::write(dir.join("hvla.toml"), text).unwrap();
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).unwrap();
    Config::load(&dir.join("hvla.toml")).unwrap()
}

#[test]
fn the_daemon_uses_the_profile_in_pre_flight_and_at_enable() {
    use hvla_daemon::control::sim::SimRig;
    use hvla_hil_mock::faults::FaultSchedule;

    // Without a profile the pre-flight list says the checks are off.
    let plain = SimRig::new(&Config::default_in_process(), WorldConfig::default(), FaultSchedule::default()).unwrap();
    assert!(!plain.ctl.supervisor_preflight_notes().is_empty());

    // With the profile of these arms: the note is gone and the arms enable and run (joint and motor agree).
    let config = commissioned_config(&scratch(), FirmwareVariant::default());
    assert!(config.commissioning_profiles().iter().all(Option::is_some));
    let mut rig = SimRig::new(&config, WorldConfig::default(), FaultSchedule::default()).unwrap();
    assert!(rig.ctl.supervisor_preflight_notes().is_empty(), "{:?}", rig.ctl.supervisor_preflight_notes());
    rig.enable_and_run().unwrap();

    // A profile measured on other arms (J2's motor 0.02 rad off): the start-up gate refuses to enable.
    let offsets = FirmwareVariant { joint_minus_motor_rad: [0.0, 0.02, 0.0, 0.0, 0.0, 0.0], ..Default::default() };
    let config = commissioned_config(&scratch(), offsets);
    let mut rig = SimRig::new(&config, WorldConfig::default(), FaultSchedule::default()).unwrap();
    let e = rig.enable_and_run().unwrap_err();
    assert!(e.contains("Holding"), "{e}");
}

#[test]
fn the_unit_and_step_rules_on_their_own() {
    // Factory replies: only one hypothesis fits 3 rad/s within 10 %.
    assert_eq!(units_matching(&[3000.0; 6], 3.0, 0.1), vec![1e-3]);
    assert_eq!(units_matching(&[300.0; 6], 3.0, 0.1), vec![1e-2]);
    assert!(units_matching(&[30.0; 6], 3.0, 0.1).is_empty());
    // Plausibility: raw 2000 is 2 rad/s or 20 rad/s (implausible): one fits. Raw 300 is 0.3 or 3 rad/s: both,
    // the nearer the documented 3 rad/s wins. Raw 50000 accel is 50 or 500 rad/s²: none, with both candidates.
    assert_eq!(unit_by_plausibility(&[2000.0; 6], (0.05, 3.3), 3.0), Ok((1e-3, 1)));
    assert_eq!(unit_by_plausibility(&[300.0; 6], (0.05, 3.3), 3.0), Ok((1e-2, 2)));
    let none = unit_by_plausibility(&[50000.0; 6], (0.1, 10.0), 5.0).unwrap_err();
    assert_eq!(none.len(), 2);
    assert!((none[0][1] - 50.0).abs() < 1e-9 && (none[1][1] - 500.0).abs() < 1e-9, "{none:?}");

    // A first-order response with 10 ms dead time and τ = 40 ms, sampled at 200 Hz: recovered exactly enough.
    let t0 = MonoTime::from_nanos(1_000_000_000);
    let samples: Vec<(MonoTime, f64)> = (1..200)
        .map(|k| {
            let t = k as f64 * 0.005;
            let q = if t < 0.01 { 0.0 } else { 0.05 * (1.0 - (-(t - 0.01) / 0.04).exp()) };
            (MonoTime::from_nanos(1_000_000_000 + k * 5_000_000), q)
        })
        .collect();
    let lag = step_response(t0, 0.0, 0.05, 10, &samples);
    assert!((lag.tail_time_constant_s - 0.04).abs() < 1e-6, "{lag:?}");
    assert!((lag.dead_time_s - 0.015).abs() < 1e-9, "{lag:?}");
    assert!((lag.t63_s - (0.01 + 0.04)).abs() <= 0.005, "{lag:?}");
    assert!((lag.t95_s - (0.01 + 0.04 * 20f64.ln())).abs() <= 0.005, "{lag:?}");
    assert_eq!(lag.overshoot_rad, 0.0);
}

#[test]
fn the_cli_commissions_over_socketcand_on_the_wall_clock() {
    use std::io::BufRead;
    // `hvla mock --listen` as the real arms: the same procedure through `WallLink` (real sleeps, socketcand
    // stamps). Nothing here asserts a duration; the wall clock only paces the run (about 7 s).
    let mut mock = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["mock", "--listen", "127.0.0.1:0", "--duration-s", "120"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start hvla mock");
    let mut line = String::new();
    std::io::BufReader::new(mock.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let addr = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("first line {line:?}")).to_string();

    let dir = scratch();
    let mut table: toml::Table = toml::from_str(hvla_daemon::config::DEFAULT_CONFIG_TOML).unwrap();
    let buses = table.get_mut("buses").and_then(|b| b.as_table_mut()).unwrap();
    buses.insert("left".into(), format!("socketcand://{addr}/can_left").into());
    buses.insert("right".into(), format!("socketcand://{addr}/can_right").into());
    buses.insert("left_leader".into(), format!("socketcand://{addr}/can_left_ld").into());
    std::fs::write(dir.join("hvla.toml"), toml::to_string(&table).unwrap()).unwrap();
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).unwrap();
    let out = dir.join("p.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["commission", "--arm", "left", "--allow-motion", "--allow-flash-write", "--out"])
        .arg(&out)
        .arg(dir.join("hvla.toml"))
        .output()
        .unwrap();
    let _ = mock.kill();
    let _ = mock.wait();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let left = FirmwareProfileFile::load(&out).unwrap().left.unwrap();
    assert!(left.bus.starts_with("socketcand://"));
    assert_eq!(left.joint_max_speed_unit.value, Some(1e-3));
    assert!(left.joint_max_speed_unit.verified && left.motor_max_accel_unit.verified);
    assert_eq!(left.zero_variant.value, Some(ZeroVariant::Shifted2Deg));
    assert!(left.move_j_lag.verified && left.leader_emit_hz.verified);
    assert!(stderr.contains("written back and read back"), "{stderr}");
}
