//! `hvla check` end to end: the default prints a resolved config that loads back into the same `Config`; a
//! broken file exits 1 naming the key (or the path, or toml's line) on stderr with nothing on stdout.

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

use hvla_daemon::config::{Config, DEFAULT_CALIBRATION_TOML};

fn scratch() -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "hvla-check-cli-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("create a scratch folder");
    dir
}

fn hvla_check(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hvla")).arg("check").args(args).output().expect("run hvla check")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8(bytes.to_vec()).expect("UTF-8 output")
}

#[test]
fn the_default_prints_a_config_that_loads_back_unchanged() {
    let out = hvla_check(&[]);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "exit {}; stderr:\n{stderr}", out.status);
    assert!(stderr.is_empty(), "{stderr}");
    // The derived values are shown: per-class d_infl, v_hw, the latency rule.
    for needle in [
        "# [derived]",
        "# v_hw_rad_s = 1.7999999999999998",
        "# [derived.collision.link_table]",
        "# d_infl_m = 0.155",
        "# max_latency_s = 0.35",
    ] {
        assert!(stdout.contains(needle), "{needle} missing:\n{stdout}");
    }
    // Every default filled in: keys no asset writes appear.
    for needle in [
        "[projection.solver]",
        "[supervisor.startup]",
        "[shutdown]",
        "[enable]",
        "fresh_feedback_s = 0.02",
        "metrics_port = 9464",
    ] {
        assert!(stdout.contains(needle), "{needle} missing:\n{stdout}");
    }
    let dir = scratch();
    let path = dir.join("resolved.toml");
    std::fs::write(&path, &stdout).unwrap();
    let again = Config::load(&path).unwrap_or_else(|e| panic!("{e}\n{stdout}"));
    assert_eq!(again, Config::default_in_process());
    // And `hvla check` of it prints the same config.
    let out = hvla_check(&[path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let body = |s: &str| s.lines().skip_while(|l| l.starts_with('#')).collect::<Vec<_>>().join("\n");
    assert_eq!(body(&text(&out.stdout)), body(&stdout));
}

#[test]
fn a_broken_file_exits_1_naming_the_key() {
    let dir = scratch();
    std::fs::write(dir.join("calibration.toml"), DEFAULT_CALIBRATION_TOML).unwrap();
    let main = dir.join("hvla.toml");
    std::fs::write(
        &main,
        "include = \"calibration.toml\"\n[gripper]\nthreshold = 1.5\n[policy]\nexpected_latency_s = 0.4\n",
    )
    .unwrap();
    let out = hvla_check(&[main.to_str().unwrap()]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(out.stdout.is_empty(), "nothing on stdout: {}", text(&out.stdout));
    let lines: Vec<&str> = stderr.lines().collect();
    assert!(
        lines.contains(
            &"hvla check: gripper.threshold = 1.5 is not allowed: expected a number strictly between 0 and 1 (SPEC 0.5)"
        ),
        "{stderr}"
    );
    assert!(
        lines.iter().any(|l| l.starts_with(
            "hvla check: policy.expected_latency_s = 0.4 is not allowed: expected a latency below 0.3500 s"
        )),
        "{stderr}"
    );
    assert!(stderr.contains("2 problem(s)"), "{stderr}");

    // An unknown key: toml's message with the line and the key.
    std::fs::write(&main, "include = \"calibration.toml\"\n[control]\ntick_hz = 200\ntick_rate_hz = 100\n").unwrap();
    let out = hvla_check(&[main.to_str().unwrap()]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("hvla.toml") && stderr.contains("line 4") && stderr.contains("unknown field `tick_rate_hz`"),
        "{stderr}"
    );

    // Not TOML at all.
    std::fs::write(&main, "include = \"calibration.toml\"\n[control\n").unwrap();
    let out = hvla_check(&[main.to_str().unwrap()]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("hvla.toml is not a valid hvla config") && stderr.contains("line 2"), "{stderr}");

    // Unreadable: the path.
    let missing = dir.join("missing.toml");
    let out = hvla_check(&[missing.to_str().unwrap()]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(&format!("cannot read {}", missing.display())), "{stderr}");
    assert!(out.stdout.is_empty());
}
