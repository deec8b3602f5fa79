//! The scenario library (`tests/scenarios/*.toml`): every scenario meets its written expectation, in simulated
//! time, and a report is byte-identical across two runs of the same file (but for `tick_compute_p99_s`).

use std::path::{Path, PathBuf};

use hvla_daemon::scenario::{self, ScenarioFile};

fn library() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/scenarios")
}

#[test]
fn every_library_scenario_meets_its_expectation() {
    let results = scenario::run_library(&library()).expect("the library runs");
    assert!(results.len() >= 45, "only {} scenarios", results.len());
    let failed: Vec<String> = results
        .iter()
        .filter(|r| !r.failures.is_empty())
        .map(|r| format!("{}: {}", r.name, r.failures.join("; ")))
        .collect();
    assert!(failed.is_empty(), "unmet expectations:\n{}", failed.join("\n"));
    // Only a refused start-up may end before the first tick.
    let without: Vec<&str> = results
        .iter()
        .filter(|r| r.report.ticks == 0 && !r.report.events.iter().any(|e| e.action == "refuse_enable"))
        .map(|r| r.name.as_str())
        .collect();
    assert!(without.is_empty(), "scenarios that never ticked: {without:?}");
    // The leader fault kinds, in teleop scenarios.
    for (kind, name) in [("leader_jump_rad", "teleop_leader_jump"), ("leader_emit_hz", "teleop_leader_silent")] {
        let r = results.iter().find(|r| r.name == name).unwrap_or_else(|| panic!("no scenario {name} for {kind}"));
        assert!(r.report.teleop.is_some(), "{name} is not a teleop run");
    }
    // The teleop scenarios the issue names: projected like the policy's, a jump and a silent leader stop and
    // disengage, a large offset waits and `align` closes it at ≤ 0.3 rad/s.
    for name in [
        "teleop_follow",
        "teleop_leaders_toward_each_other",
        "teleop_leader_past_limits",
        "teleop_align",
        "teleop_home_leaders",
    ] {
        assert!(results.iter().any(|r| r.name == name), "no scenario {name}");
    }
    let home = results.iter().find(|r| r.name == "teleop_home_leaders").expect("teleop_home_leaders");
    assert_eq!(home.report.teleop.as_ref().map(|t| t.leader_home_requests), Some(1), "0x191 sent once");
    // One scenario per fault kind of SPEC section 7 that a policy run can meet (the leader kinds are above).
    for kind in [
        "frame_drop_rate",
        "delay_s",
        "jitter_s",
        "feedback_stop",
        "feedback_frozen_values",
        "bus_off",
        "bus_error_passive",
        "tx_queue_full",
        "corrupt_frames",
        "wrong_length",
        "motor_disable",
        "temperature_bit",
        "comm_error_bit",
        "arm_status",
        "gripper_status_bit",
        "corrupt_limits",
        "silent_drift",
        "stale_firmware_target",
        "estop_button",
        "camera_stop",
        "tick_overrun_s",
        "solver_fail",
        "thread_panic",
    ] {
        assert!(results.iter().any(|r| r.name == format!("fault_{kind}")), "no scenario fault_{kind}");
    }
}

#[test]
fn every_report_is_byte_identical_across_two_runs_but_for_the_compute_time() {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(library())
        .expect("the library")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    for path in paths {
        let file = ScenarioFile::load(&path).expect("loads");
        let text = || {
            let mut r = scenario::run(&file, &library()).expect("runs");
            r.tick_compute_p99_s = 0.0;
            serde_json::to_string(&r).expect("json")
        };
        assert_eq!(text(), text(), "{}", path.display());
    }
}

#[test]
fn the_cli_writes_the_report_and_checks_the_expectation() {
    let out = std::env::temp_dir().join(format!("hvla-scenario-{}.json", std::process::id()));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["scenario", "--check", "--report"])
        .arg(&out)
        .arg(library().join("fault_feedback_stop.toml"))
        .output()
        .expect("hvla runs");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("every expectation met"), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).expect("report")).expect("JSON");
    for key in
        ["ticks", "final_state", "events", "min_arm_arm_distance_m", "max_joint_jerk_rad_s3", "tick_compute_p99_s"]
    {
        assert!(report.get(key).is_some(), "{key} missing");
    }
    assert_eq!(report["events"][0]["reason"], "feedback_stale");
    assert_eq!(report["events"][0]["t_s"], 2.0);
    let _ = std::fs::remove_file(&out);

    // A bad key is named, and nothing runs.
    let bad = std::env::temp_dir().join(format!("hvla-scenario-bad-{}.toml", std::process::id()));
    std::fs::write(
        &bad,
        "seed = 1\nduration_s = 2.0\n[[fault]]\nt_s = 1.0\nkind = \"feedback_stop\"\narm = \"middle\"\n",
    )
    .expect("write");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_hvla")).arg("scenario").arg(&bad).output().expect("runs");
    assert_eq!(run.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&run.stderr).contains("middle"), "{}", String::from_utf8_lossy(&run.stderr));
    let _ = std::fs::remove_file(&bad);
}
