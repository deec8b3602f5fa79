//! The daemon's config: the default loads and matches hil_mock's workcell, unknown keys are refused by name,
//! every check across sections (rotations, d_infl, latency, duplicated values, the model contract) names its
//! key, and the resolved TOML loads back into the same config.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use hvla_daemon::config::{
    BackendKind, Config, ConfigError, ConfigKeyError, DEFAULT_CALIBRATION_TOML, DEFAULT_CONFIG_TOML, PoseConfig,
};
use hvla_daemon::executor::ExecutionMode;
use hvla_drivers::bus::BusUrl;
use hvla_hil_mock::camera::{CameraMount, Intrinsics, SyntheticSceneConfig};
use hvla_hil_mock::contact::default_world_T_base;
use hvla_safety::kinematics::ArmSide;
use nalgebra::{Isometry3, Point3};

/// A fresh folder for one test's files (tests run in parallel).
fn scratch() -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "hvla-config-test-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("create a scratch folder");
    dir
}

/// Writes `main` (with `include = "calibration.toml"` prepended) and the default calibration; loads it.
fn load_with(main: &str) -> Result<Config, ConfigError> {
    load_files(&format!("include = \"calibration.toml\"\n{main}"), DEFAULT_CALIBRATION_TOML)
}

fn load_files(main: &str, calibration: &str) -> Result<Config, ConfigError> {
    let dir = scratch();
    std::fs::write(dir.join("hvla.toml"), main).unwrap();
    std::fs::write(dir.join("calibration.toml"), calibration).unwrap();
    Config::load(&dir.join("hvla.toml"))
}

fn problems(result: Result<Config, ConfigError>) -> Vec<ConfigKeyError> {
    match result {
        Err(ConfigError::Invalid(p)) => p,
        Err(other) => panic!("expected key errors, got: {other}"),
        Ok(_) => panic!("expected key errors, the config loaded"),
    }
}

/// The one problem with `key`, its text.
fn problem_at(problems: &[ConfigKeyError], key: &str) -> String {
    let found: Vec<_> = problems.iter().filter(|p| p.key == key).collect();
    assert_eq!(found.len(), 1, "one problem at {key} expected, got {problems:#?}");
    found[0].to_string()
}

fn contract_fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../policy/tests/fixtures/model_contract.json")
}

fn assert_isometry_close(a: &Isometry3<f64>, b: &Isometry3<f64>, what: &str) {
    let d = a.inverse() * b;
    assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9, "{what}: {a} vs {b}");
}

#[test]
fn the_default_loads_validates_and_is_the_asset_on_disk() {
    let config = Config::default_in_process();
    assert!(config.problems().is_empty(), "{:#?}", config.problems());
    assert!(config.in_process());
    assert_eq!(config.control.tick_hz, 200);
    assert_eq!(config.policy.backend, BackendKind::Demo);
    assert_eq!(config.executor.mode, ExecutionMode::Async);
    assert_eq!(config.buses.left, BusUrl::Mem { name: "left".into() });
    // The mock's defaults are written out.
    assert_eq!(config.mock.firmware.as_deref(), Some("S-V1.8-6"));
    assert_eq!(config.mock.left.initial_q_rad, Some([0.0; 6]));
    // The compiled-in texts are the files in assets/config.
    let asset = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/config/hvla.toml");
    assert_eq!(std::fs::read_to_string(&asset).unwrap(), DEFAULT_CONFIG_TOML);
    assert_eq!(Config::load(&asset).unwrap(), config);
}

#[test]
fn the_default_calibration_is_hil_mocks_workcell() {
    let config = Config::default_in_process();
    let [left, right] = default_world_T_base();
    assert_isometry_close(&config.world_T_base(ArmSide::Left), &left, "left world_T_base");
    assert_isometry_close(&config.world_T_base(ArmSide::Right), &right, "right world_T_base");
    assert!((left.translation.y - right.translation.y - 0.6).abs() < 1e-12, "arms 0.6 m apart on world y");

    let scene = SyntheticSceneConfig::default();
    assert_eq!(scene.world_T_base, default_world_T_base());
    let CameraMount::World { cam_T_world } = scene.views[0].mount else { panic!("cam_high is fixed in the world") };
    assert_isometry_close(&config.cam_T_world(), &cam_T_world, "cam_T_world");
    let cam = &config.calibration.cam_high;
    let ours = Intrinsics {
        fx_px: cam.fx_px,
        fy_px: cam.fy_px,
        cx_px: cam.cx_px,
        cy_px: cam.cy_px,
        width_px: cam.width_px,
        height_px: cam.height_px,
    };
    assert_eq!(ours, scene.views[0].intrinsics);
    // The same point lands on the same pixel through our calibration and the simulated camera: each base
    // origin, in view, the left arm left of the right one (OpenCV x right, seen from behind the robot).
    let pixel = |arm| {
        let p_cam = config.cam_T_base(arm) * Point3::origin();
        ours.project(&p_cam).expect("in front of the camera")
    };
    let sim_pixel = |arm: ArmSide| {
        let p_cam = cam_T_world * scene.world_T_base[arm.index()] * Point3::origin();
        scene.views[0].intrinsics.project(&p_cam).unwrap()
    };
    for arm in ArmSide::BOTH {
        let (a, b) = (pixel(arm), sim_pixel(arm));
        assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6, "{arm:?}: {a:?} vs {b:?}");
        assert!((0.0..640.0).contains(&a[0]) && (0.0..480.0).contains(&a[1]), "{arm:?} base at {a:?}");
    }
    assert!(pixel(ArmSide::Left)[0] < pixel(ArmSide::Right)[0]);
    // The workcell the safety layer gets is the same calibration.
    let workcell = config.workcell();
    assert_eq!(workcell.cam_T_world, config.cam_T_world());
    assert_eq!(config.cam_T_bases()[1], workcell.cam_T_base(ArmSide::Right));
}

#[test]
fn every_sections_unknown_key_is_refused_by_name() {
    let sections = [
        "control",
        "buses",
        "mock",
        "mock.left",
        "policy",
        "executor",
        "ruckig",
        "projection",
        "projection.solver",
        "collision",
        "collision.capsules",
        "collision.table",
        "collision.exclude",
        "ik",
        "supervisor",
        "supervisor.startup",
        "shutdown",
        "enable",
        "gripper",
        "telemetry",
        "kinematics",
        "teleop",
        "teleop.left",
        "cameras",
        "mock.left_leader",
    ];
    for section in sections {
        let e = load_with(&format!("[{section}]\nbogus_key_s = 1\n")).unwrap_err();
        let ConfigError::Parse { path, message } = &e else { panic!("[{section}]: {e}") };
        assert!(path.ends_with("hvla.toml"), "[{section}]: {}", path.display());
        assert!(
            message.contains("unknown field `bogus_key_s`") && message.contains("line 3"),
            "[{section}]: {message}"
        );
        assert!(e.to_string().contains("unknown keys are errors"), "{e}");
    }
    // A table the config does not have, and a top-level key.
    for (text, needle) in
        [("[controll]\ntick_hz = 200\n", "unknown field `controll`"), ("tick_hz = 200\n", "unknown field `tick_hz`")]
    {
        let e = load_with(text).unwrap_err();
        assert!(matches!(&e, ConfigError::Parse { message, .. } if message.contains(needle)), "{text}: {e}");
    }
    // The calibration file: its sections, and anything but [calibration].
    for (text, needle) in [
        (DEFAULT_CALIBRATION_TOML.replace("[calibration.cam_high]\n", "[calibration.cam_high]\nk1 = 0.1\n"), "`k1`"),
        (
            DEFAULT_CALIBRATION_TOML.replace("[calibration.cam_T_world]\n", "[calibration.cam_T_world]\nscale = 1.0\n"),
            "`scale`",
        ),
        (format!("{DEFAULT_CALIBRATION_TOML}\n[calibration.cam_top]\ncamera_latency_s = 0.0\n"), "`cam_top`"),
        (format!("[control]\ntick_hz = 200\n{DEFAULT_CALIBRATION_TOML}"), "`control`"),
    ] {
        let e = load_files("include = \"calibration.toml\"\n", &text).unwrap_err();
        let ConfigError::Parse { path, message } = &e else { panic!("{needle}: {e}") };
        assert!(
            path.ends_with("calibration.toml") && message.contains(needle),
            "{needle}: {}: {message}",
            path.display()
        );
    }
}

#[test]
fn a_non_orthonormal_rotation_is_refused_with_its_product() {
    let scaled = DEFAULT_CALIBRATION_TOML.replace("[0.0, -1.0, 0.0],", "[0.0, -1.01, 0.0],");
    assert_ne!(scaled, DEFAULT_CALIBRATION_TOML);
    let p = problems(load_files("include = \"calibration.toml\"\n", &scaled));
    let text = problem_at(&p, "calibration.cam_T_world.rotation");
    assert!(text.contains("[[0.0, -1.01, 0.0]") && text.contains("orthonormal") && text.contains("RᵀR"), "{text}");
    assert!(text.contains("1.020100000"), "the offending product entry: {text}");

    // A mirror (det −1) is orthonormal but not a rotation.
    let mirror = DEFAULT_CALIBRATION_TOML.replacen(
        "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation_m = [0.0, 0.3, 0.0]",
        "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]\ntranslation_m = [0.0, 0.3, 0.0]",
        1,
    );
    assert_ne!(mirror, DEFAULT_CALIBRATION_TOML);
    let p = problems(load_files("include = \"calibration.toml\"\n", &mirror));
    let text = problem_at(&p, "calibration.left.world_T_base.rotation");
    assert!(text.contains("det = -1.000000000"), "{text}");

    // Within the tolerance (1e-6) is accepted: a rotation written to 7 decimals.
    let rounded = DEFAULT_CALIBRATION_TOML
        .replace("-0.8050558373533679", "-0.8050558")
        .replace("-0.5931990380498502", "-0.5931990")
        .replace("0.5931990380498501", "0.5931990");
    let config = load_files("include = \"calibration.toml\"\n", &rounded).unwrap();
    assert!(
        (config.cam_T_world().rotation.angle() - Config::default_in_process().cam_T_world().rotation.angle()).abs()
            < 1e-6
    );

    // A pose survives the file's form.
    let pose = Config::default_in_process().cam_T_world();
    assert_isometry_close(&PoseConfig::from_isometry(&pose).isometry(), &pose, "round trip");
}

#[test]
fn the_per_class_influence_distance_is_derived_and_checked_against_the_tick() {
    let derived = Config::default_in_process().derived().unwrap();
    let by_name = |name: &str| derived.classes.iter().find(|c| c.class.config_name() == name).unwrap().params;
    // d_infl = d_safe + v_pair²/(2·a_sep) + v_pair·t_react; v_pair = 0.5 m/s, twice that for arm–arm.
    for (name, d_safe_m, v_pair_m_s) in [
        ("arm_arm", 0.03, 1.0),
        ("link_table", 0.02, 0.5),
        ("finger_table", 0.005, 0.5),
        ("workspace", 0.0, 0.5),
        ("obstacle", 0.02, 0.5),
    ] {
        let c = by_name(name);
        let expected = d_safe_m + v_pair_m_s * v_pair_m_s / 2.0 + v_pair_m_s * 0.02;
        assert!((c.d_infl_m - expected).abs() < 1e-12 && c.v_pair_m_s == v_pair_m_s, "{name}: {c:?}");
    }
    assert!((by_name("arm_arm").d_infl_m - 0.55).abs() < 1e-12);
    assert!(derived.classes.iter().all(|c| (c.bound_at_entry_m_s - c.params.v_pair_m_s).abs() < 1e-12));
    assert!((derived.v_hw_rad_s - 1.8).abs() < 1e-12 && derived.tick_period_s == 0.005);

    // The derivation follows the config.
    let config = load_with("[collision]\ntcp_speed_cap_m_s = 0.25\nt_react_s = 0.04\n[collision.link_table]\nd_safe_m = 0.03\na_sep_m_s2 = 2.0\n").unwrap();
    let derived = config.derived().unwrap();
    let link_table = derived.classes.iter().find(|c| c.class.config_name() == "link_table").unwrap().params;
    assert!((link_table.d_infl_m - (0.03 + 0.0625 / 4.0 + 0.25 * 0.04)).abs() < 1e-12, "{link_table:?}");

    // A deceleration so high, and no reaction time, at 50 Hz: entering the zone would step the bound (the
    // x/(2·dt) term is below v_pair at d_infl).
    let p = problems(load_with(
        "[control]\ntick_hz = 50\n[collision]\nt_react_s = 0.0\n[collision.obstacle]\nd_safe_m = 0.02\na_sep_m_s2 = 100.0\n",
    ));
    let text = problem_at(&p, "collision.obstacle.a_sep_m_s2");
    assert!(text.contains("100 is not allowed") && text.contains("the bound would step"), "{text}");
    // A collision setting the scene refuses is named too.
    let p = problems(load_with("[collision.workspace_left]\nmin_m = [0.5, -1.0, -0.2]\nmax_m = [0.4, 1.0, 1.2]\n"));
    assert!(problem_at(&p, "collision.workspace_left.min_m[0]").contains("box is empty"), "{p:#?}");
}

#[test]
fn async_needs_the_latency_to_fit_the_chunk_and_each_mode_says_its_rule() {
    // 30 Hz: (16 − 1)/30 = 0.5 s; minus margin 0.05 and blend 0.1 leaves 0.35 s.
    let config = load_with("[policy]\nexpected_latency_s = 0.3\n").unwrap();
    let b = config.derived().unwrap().latency;
    assert!((b.max_latency_s - 0.35).abs() < 1e-12 && b.rule.contains("async"), "{b:?}");
    let p = problems(load_with("[policy]\nexpected_latency_s = 0.4\n"));
    let text = problem_at(&p, "policy.expected_latency_s");
    assert!(
        text.contains("0.4 is not allowed")
            && text.contains("below 0.3500 s")
            && text.contains("executor.blend_s (0.1)"),
        "{text}"
    );
    assert!(text.contains("executor.mode = \"sync\""), "says what to do: {text}");
    // A lower blend makes room; a slower policy rate (longer chunks) too.
    assert!(load_with("[policy]\nexpected_latency_s = 0.4\n[executor]\nblend_s = 0.04\n").is_ok());
    assert!(load_with("[policy]\nexpected_latency_s = 0.4\naction_hz = 20.0\n").is_ok());
    // The stale rule binds too: latency < stale_after_steps/action_hz.
    let p = problems(load_with("[policy]\nexpected_latency_s = 0.3\n[executor]\nstale_after_steps = 8\n"));
    assert!(problem_at(&p, "policy.expected_latency_s").contains("below 0.2667 s"), "{p:#?}");
    // Margins that leave nothing, whatever the latency.
    let p = problems(load_with("[executor]\nblend_s = 0.3\ntrigger_margin_s = 0.25\n"));
    assert!(problem_at(&p, "executor.blend_s").contains("leaves time for inference"), "{p:#?}");

    // sync: the chunk must arrive before it is stale.
    assert!(load_with("[policy]\nexpected_latency_s = 0.45\n[executor]\nmode = \"sync\"\n").is_ok());
    let p = problems(load_with("[policy]\nexpected_latency_s = 0.5\n[executor]\nmode = \"sync\"\n"));
    assert!(problem_at(&p, "policy.expected_latency_s").contains("sync: the chunk is observed at rest"), "{p:#?}");
    // ensemble: a query every step.
    let p = problems(load_with("[policy]\nexpected_latency_s = 0.05\n[executor]\nmode = \"ensemble\"\n"));
    assert!(problem_at(&p, "policy.expected_latency_s").contains("below 0.0333 s"), "{p:#?}");
    // Unknown latency: no verdict, the rule is still stated.
    let b = Config::default_in_process().derived().unwrap().latency;
    assert_eq!(b.expected_latency_s, None);
    assert!((b.chunk_s - 16.0 / 30.0).abs() < 1e-12 && (b.stale_after_s - 0.5).abs() < 1e-12);
}

#[test]
fn values_with_two_homes_are_written_once() {
    // [ruckig] fills the projection's and the IK's copies.
    let config =
        load_with("[ruckig]\nvelocity_rad_s = 2.0\naccel_rad_s2 = 3.0\njerk_rad_s3 = 40.0\nstop_jerk_rad_s3 = 60.0\n")
            .unwrap();
    assert_eq!(config.projection.ruckig_velocity_rad_s, 2.0);
    assert_eq!(config.projection.ruckig_accel_rad_s2, 3.0);
    assert_eq!(config.projection.ruckig_jerk_rad_s3, 40.0);
    assert_eq!(config.projection.stop_jerk_rad_s3(), 60.0);
    assert_eq!(config.ik.v_max_rad_s, 2.0);
    assert!((config.derived().unwrap().v_hw_rad_s - 2.4).abs() < 1e-12);

    // A copy that disagrees names both keys; one that agrees is fine.
    for (text, key, source) in [
        ("[projection]\nruckig_velocity_rad_s = 2.0\n", "projection.ruckig_velocity_rad_s", "ruckig.velocity_rad_s"),
        ("[projection]\nruckig_accel_rad_s2 = 5.0\n", "projection.ruckig_accel_rad_s2", "ruckig.accel_rad_s2"),
        ("[projection]\nruckig_jerk_rad_s3 = 10.0\n", "projection.ruckig_jerk_rad_s3", "ruckig.jerk_rad_s3"),
        (
            "[projection]\nhardware_velocity_max_rad_s = 2.5\n",
            "projection.hardware_velocity_max_rad_s",
            "ruckig.hardware_velocity_max_rad_s",
        ),
        ("[projection]\nstop_jerk_rad_s3 = 80.0\n", "projection.stop_jerk_rad_s3", "ruckig.stop_jerk_rad_s3"),
        ("[ik]\nv_max_rad_s = 1.0\n", "ik.v_max_rad_s", "ruckig.velocity_rad_s"),
        ("[ruckig]\nvelocity_rad_s = 2.0\n[ik]\nv_max_rad_s = 1.5\n", "ik.v_max_rad_s", "ruckig.velocity_rad_s"),
        (
            "[supervisor.startup]\nfresh_feedback_s = 0.03\n",
            "supervisor.startup.fresh_feedback_s",
            "enable.fresh_feedback_s",
        ),
    ] {
        let p = problems(load_with(text));
        let message = problem_at(&p, key);
        assert!(message.contains(source) && message.contains("write it once"), "{text}: {message}");
    }
    assert!(
        load_with("[projection]\nruckig_velocity_rad_s = 1.5\nstop_jerk_rad_s3 = 100.0\n[ik]\nv_max_rad_s = 1.5\n")
            .is_ok()
    );

    // [enable] fresh_feedback_s is also the supervisor's start-up freshness.
    let config = load_with("[enable]\nfresh_feedback_s = 0.015\n").unwrap();
    assert_eq!(config.supervisor.startup.fresh_feedback_s, 0.015);
    assert_eq!(config.enable_config().fresh_feedback, std::time::Duration::from_millis(15));
    assert_eq!(config.enable_config().gripper_effort_n_m, config.gripper.close_effort_n_m);

    // [shutdown] is top-level; [supervisor.shutdown] is refused.
    let config = load_with("[shutdown]\npark_speed_rad_s = 0.2\npark_enabled = false\n").unwrap();
    assert_eq!(config.supervisor.shutdown.park_speed_rad_s, 0.2);
    assert!(!config.supervisor.shutdown.park_enabled);
    let p = problems(load_with("[supervisor.shutdown]\npark_enabled = false\n"));
    assert!(problem_at(&p, "supervisor.shutdown").contains("[shutdown]"), "{p:#?}");
}

#[test]
fn the_calibration_must_be_included_once() {
    // The include names a missing file: the path that was tried.
    let dir = scratch();
    std::fs::write(dir.join("hvla.toml"), "include = \"cal/calibration.toml\"\n").unwrap();
    let e = Config::load(&dir.join("hvla.toml")).unwrap_err();
    let ConfigError::Io { path, error } = &e else { panic!("{e}") };
    assert_eq!(path, &dir.join("cal/calibration.toml"));
    assert_eq!(error.kind(), std::io::ErrorKind::NotFound);
    assert!(e.to_string().contains("cal/calibration.toml") && e.to_string().contains("relative to the main"), "{e}");
    // Relative to the main file, wherever the process runs.
    std::fs::create_dir_all(dir.join("cal")).unwrap();
    std::fs::write(dir.join("cal/calibration.toml"), DEFAULT_CALIBRATION_TOML).unwrap();
    assert_eq!(Config::load(&dir.join("hvla.toml")).unwrap().calibration, Config::default_in_process().calibration);

    // No calibration at all, or two.
    let p = problems(load_files("[control]\ntick_hz = 200\n", ""));
    assert!(problem_at(&p, "include").contains("include = \"calibration.toml\""), "{p:#?}");
    let inline = format!("include = \"calibration.toml\"\n{DEFAULT_CALIBRATION_TOML}");
    assert!(problem_at(&problems(load_files(&inline, DEFAULT_CALIBRATION_TOML)), "include").contains("not both"));
    // A calibration with a value missing: toml's message names it.
    let e = load_files("include = \"calibration.toml\"\n", &DEFAULT_CALIBRATION_TOML.replace("fy_px = 500.0\n", ""))
        .unwrap_err();
    assert!(matches!(&e, ConfigError::Parse { message, .. } if message.contains("missing field `fy_px`")), "{e}");
    // The main file missing.
    let e = Config::load(&dir.join("nope.toml")).unwrap_err();
    assert!(matches!(&e, ConfigError::Io { path, .. } if path.ends_with("nope.toml")), "{e}");
}

#[test]
fn the_model_contract_is_checked_against_config_and_calibration() {
    let contract = contract_fixture();
    let line = format!("[policy]\nmodel_contract = \"{}\"\n", contract.display());
    let config = load_with(&line).unwrap();
    assert_eq!(config.policy.model_contract.as_deref(), Some(contract.as_path()));

    let p = problems(load_with(&format!(
        "{line}action_hz = 25.0\n[gripper]\nthreshold = 0.6\n[kinematics]\ntcp_offset_m = 0.1\n"
    )));
    assert_eq!(p.len(), 3, "every mismatch, each at its key: {p:#?}");
    let text = problem_at(&p, "policy.action_hz");
    assert!(text.contains("25 Hz") && text.contains("30 Hz") && text.contains("model_contract.json"), "{text}");
    assert!(problem_at(&p, "gripper.threshold").contains("0.5, what the model contract"), "{p:#?}");
    assert!(problem_at(&p, "kinematics.tcp_offset_m").contains("0.145 m"), "{p:#?}");

    // Relative to the config file; a missing one is named.
    let p = problems(load_with("[policy]\nmodel_contract = \"weights/model_contract.json\"\n"));
    let text = problem_at(&p, "policy.model_contract");
    assert!(text.contains("weights/model_contract.json") && text.contains("cannot read"), "{text}");
    let dir = scratch();
    std::fs::create_dir_all(dir.join("weights")).unwrap();
    std::fs::copy(&contract, dir.join("weights/model_contract.json")).unwrap();
    std::fs::write(dir.join("calibration.toml"), DEFAULT_CALIBRATION_TOML).unwrap();
    std::fs::write(
        dir.join("hvla.toml"),
        "include = \"calibration.toml\"\n[policy]\nmodel_contract = \"weights/model_contract.json\"\n",
    )
    .unwrap();
    let config = Config::load(&dir.join("hvla.toml")).unwrap();
    assert_eq!(config.policy.model_contract, Some(dir.join("weights/model_contract.json")));
}

#[test]
fn every_problem_is_listed_not_just_the_first() {
    let p = problems(load_with(
        "[control]\ntick_hz = 0\nrt_priority = 100\n[gripper]\nthreshold = 1.5\nclose_effort_n_m = 3.0\n[telemetry]\nstatus_interval_s = -1.0\n[executor]\nspeed_scale = 2.0\n[ruckig]\nvelocity_rad_s = 4.0\n",
    ));
    for key in [
        "control.tick_hz",
        "control.rt_priority",
        "gripper.threshold",
        "gripper.close_effort_n_m",
        "telemetry.status_interval_s",
        "executor.speed_scale",
        "ruckig.velocity_rad_s",
    ] {
        let text = problem_at(&p, key);
        assert!(text.contains("is not allowed: expected"), "{text}");
    }
    let e = ConfigError::Invalid(p);
    assert!(e.to_string().starts_with("the config has 7 problem(s):"), "{e}");
}

#[test]
fn buses_policy_and_mock_are_checked_by_key() {
    let real =
        load_with("[buses]\nleft = \"socketcan:can_left\"\nright = \"socketcand://127.0.0.1:29536/can_right\"\n")
            .unwrap();
    assert!(!real.in_process());
    assert_eq!(real.bus_kind(), hvla_policy::backends::demo::BusKind::Real);
    assert_eq!(
        real.buses.right,
        BusUrl::Socketcand { host: "127.0.0.1".into(), port: 29536, channel: "can_right".into() }
    );
    let p = problems(load_with("[buses]\nleft = \"socketcan:can0\"\nright = \"socketcan:can0\"\n"));
    assert!(problem_at(&p, "buses.right").contains("one CAN interface per arm"), "{p:#?}");
    let p = problems(load_with("[buses]\nright = \"socketcan:can_right\"\n"));
    assert!(problem_at(&p, "buses.right").contains("serves every bus or none"), "{p:#?}");
    let p = problems(load_with("[buses]\nleft = \"mem:right\"\nright = \"mem:left\"\n"));
    assert!(problem_at(&p, "buses.left").contains("\"mem:left\""), "{p:#?}");
    let e = load_with("[buses]\nleft = \"can_left\"\n").unwrap_err();
    assert!(
        matches!(&e, ConfigError::Parse { message, .. } if message.contains("bus URL `can_left`: unknown scheme")),
        "{e}"
    );
    let e = load_with("[buses]\nfirmware = \"1.8\"\n").unwrap_err();
    assert!(matches!(&e, ConfigError::Parse { message, .. } if message.contains("1.8")), "{e}");
    let config = load_with("[buses]\nfirmware = \"S-V1.6-2\"\nleft_leader = \"mem:left_leader\"\n").unwrap();
    assert_eq!(config.buses.firmware.map(|f| f.to_string()).as_deref(), Some("S-V1.6-2"));

    let p = problems(load_with("[policy]\nbackend = \"replay\"\n"));
    assert!(problem_at(&p, "policy.replay_path").contains("policy.backend = \"replay\""), "{p:#?}");
    let p = problems(load_with("[policy]\nbackend = \"replay\"\nreplay_path = \"chunks.jsonl\"\n"));
    assert!(problem_at(&p, "policy.replay_path").contains("cannot read"), "{p:#?}");
    let e = load_with("[policy]\nbackend = \"embedded\"\n").unwrap_err();
    assert!(matches!(&e, ConfigError::Parse { message, .. } if message.contains("unknown variant `embedded`")), "{e}");
    let remote = load_with("[policy]\nbackend = \"remote\"\n").unwrap();
    assert_eq!(remote.policy.remote.remote_config(), hvla_policy::backends::remote::RemoteConfig::default());
    let p = problems(load_with(
        "[policy]\nbackend = \"remote\"\nbackend_timeout_s = 2.0\n[policy.remote]\nurl = \"ws://192.0.2.1:8000\"\n",
    ));
    assert!(problem_at(&p, "policy.remote.url").contains("not a loopback address"), "{p:#?}");
    assert!(
        problem_at(&p, "policy.backend_timeout_s").contains("connect_timeout_s + request_timeout_s = 4 s"),
        "{p:#?}"
    );

    let p = problems(load_with(
        "[mock]\nfirmware = \"V1\"\n[mock.right]\ninitial_q_rad = [0.0, -0.5, 0.0, 0.0, 0.0, 0.0]\n",
    ));
    assert!(problem_at(&p, "mock.firmware").contains("S-V1.8-6"), "{p:#?}");
    assert!(problem_at(&p, "mock.right.initial_q_rad[1]").contains("joint 2's firmware limits"), "{p:#?}");

    let p = problems(load_with("[kinematics]\nurdf_path = \"robot.urdf\"\n"));
    assert!(problem_at(&p, "kinematics.urdf_path").contains("robot.urdf"), "{p:#?}");
}

#[test]
fn the_resolved_toml_loads_back_into_the_same_config() {
    let dir = scratch();
    let contract = contract_fixture();
    std::fs::write(dir.join("calibration.toml"), DEFAULT_CALIBRATION_TOML).unwrap();
    std::fs::write(dir.join("chunks.jsonl"), "").unwrap();
    let main = format!(
        "include = \"calibration.toml\"\n\
         [control]\ncpu = 3\nrealtime = false\n\
         [buses]\nleft = \"socketcan:can_left\"\nright = \"socketcan:can_right\"\nfirmware = \"S-V1.8-8\"\n\
         [policy]\nmodel_contract = \"{}\"\nexpected_latency_s = 0.2\nprompt = \"fold the towel\"\n\
         [ruckig]\nstop_accel_rad_s2 = 3.5\n\
         [gripper]\nopen_m = 0.07\n\
         [collision]\n[[collision.obstacles]]\nname = \"post\"\ncenter_m = [0.4, 0.0, 0.3]\nhalf_extents_m = [0.02, 0.02, 0.3]\n\
         [shutdown]\npark_enabled = false\n",
        contract.display()
    );
    std::fs::write(dir.join("hvla.toml"), main).unwrap();
    for config in [Config::default_in_process(), Config::load(&dir.join("hvla.toml")).unwrap()] {
        let text = config.to_resolved_toml("a test").unwrap();
        assert!(text.contains("# [derived.collision.arm_arm]") && text.contains("# d_infl_m = 0.55"), "{text}");
        let path = dir.join("resolved.toml");
        std::fs::write(&path, &text).unwrap();
        let again = Config::load(&path).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(again, config, "{text}");
        // Printing is a fixed point.
        assert_eq!(again.to_resolved_toml("a test").unwrap(), text);
        // The commented table is TOML.
        let derived: String = text
            .lines()
            .skip_while(|l| *l != "# [derived]")
            .map(|l| l.strip_prefix("# ").or_else(|| l.strip_prefix('#')).unwrap_or(l).to_owned() + "\n")
            .collect();
        let table: toml::Table = toml::from_str(&derived).unwrap();
        assert!(table["derived"]["v_hw_rad_s"].as_float().is_some(), "{derived}");
    }
    let loaded = Config::load(&dir.join("hvla.toml")).unwrap();
    assert_eq!(loaded.collision.obstacles.len(), 1);
    assert_eq!(loaded.gripper.open_m, Some(0.07));
    assert_eq!(loaded.control.cpu, Some(3));
}

#[test]
fn bad_teleop_camera_and_leader_values_are_named() {
    let keys = |text: &str| -> Vec<String> { problems(load_with(text)).into_iter().map(|e| e.key).collect() };
    let k = keys(
        "[teleop]\nengage_tol_rad = 2.0\nleader_stale_s = 0.0\nlimit_margin_rad = 0.01\n[teleop.left]\nsign = [1.0, 2.0, 1.0, 1.0, 1.0, 1.0]\n",
    );
    for key in ["teleop.engage_tol_rad", "teleop.leader_stale_s", "teleop.limit_margin_rad", "teleop.left.sign[1]"] {
        assert!(k.iter().any(|x| x == key), "{key} not named in {k:?}");
    }
    let k = keys("[cameras]\nfps = 0\ncam_high = \"usb:3\"\n");
    assert!(k.iter().any(|x| x == "cameras.fps") && k.iter().any(|x| x == "cameras.cam_high"), "{k:?}");
    let k = keys(
        "[mock.left_leader]\nhold_q_rad = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\nsamples = [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]\n",
    );
    assert!(k.iter().any(|x| x == "mock.left_leader"), "{k:?}");
}
