//! The model-free backends: `demo` (refuses real buses unless allowed; a closed-loop run through its whole script with valid chunks and real key-actions) and `replay` (JSON lines, errors by line, exhaustion).

mod common;

use hvla_policy::action::{arm_part, integrate_deltas};
use hvla_policy::backends::{BusKind, DemoBackend, DemoConfig, DemoError, DemoPhase, ReplayBackend, ReplayError};
use hvla_policy::chunk::{ActionSpace, BackendError, PolicyBackend};
use hvla_policy::prepare::{ValidationLimits, validate_chunk};
use hvla_policy::{Arm, CHUNK_STEPS};

#[test]
fn demo_refuses_real_buses_unless_allowed() {
    let err = DemoBackend::new(DemoConfig::default(), BusKind::Real, false).unwrap_err();
    assert_eq!(err, DemoError::RealBusesRefused);
    assert!(err.to_string().contains("--allow-demo-on-hardware"));
    assert!(DemoBackend::new(DemoConfig::default(), BusKind::Real, true).is_ok());
    assert!(DemoBackend::new(DemoConfig::default(), BusKind::Simulated, false).is_ok());
    let too_fast = DemoConfig { speed_m_per_step: 0.05, ..DemoConfig::default() };
    assert!(matches!(
        DemoBackend::new(too_fast, BusKind::Simulated, false),
        Err(DemoError::BadConfig { what: "speed_m_per_step", .. })
    ));
}

/// Executes the demo's chunks perfectly (the first `steps` steps of each, then a new query)
/// until both arms are done; every chunk must pass validation.
#[test]
fn demo_runs_its_script_closed_loop() {
    let mut demo = DemoBackend::new(DemoConfig::default(), BusKind::Simulated, false).expect("simulated");
    let limits = ValidationLimits::new(30.0);
    let start = common::state_cam();
    let mut state = start;
    let mut phases_seen: [Vec<DemoPhase>; 2] = [Vec::new(), Vec::new()];
    let mut key_changes: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
    let mut last_key: Option<[f64; 14]> = None;
    let mut closed_at = [None, None];
    for query in 0..400 {
        let obs = common::observation(query as u64 + 1, 0, state);
        let raw = demo.infer(&obs).expect("demo always answers");
        assert_eq!(raw.actions.len(), CHUNK_STEPS);
        assert!(raw.actions.iter().all(|r| r.len() == 14));
        let chunk = validate_chunk(&raw, &obs, &limits).expect("demo chunks are within the step limits").chunk;
        let key = chunk.key_action.expect("demo emits a key-action");
        let phases = demo.phases().expect("started");
        for arm in 0..2 {
            if phases_seen[arm].last() != Some(&phases[arm]) {
                phases_seen[arm].push(phases[arm]);
            }
            if let Some(prev) = last_key
                && arm_part(&prev, Arm::BOTH[arm]) != arm_part(&key, Arm::BOTH[arm])
            {
                key_changes[arm].push(query);
            }
            if phases[arm] == DemoPhase::Reach {
                // While reaching, the key-action is the grasp: the object pose with the gripper closed.
                let k = arm_part(&key, Arm::BOTH[arm]);
                assert_eq!(k[6], 0.0);
            }
        }
        last_key = Some(key);
        if phases == [DemoPhase::Done, DemoPhase::Done] {
            break;
        }
        // Execute 4 of the 16 steps: new state = target 4, with its commanded gripper.
        let targets = integrate_deltas(&chunk.anchor_u, &chunk.actions);
        state = targets[3];
        for arm in 0..2 {
            if state[arm * 7 + 6] == 0.0 && closed_at[arm].is_none() {
                closed_at[arm] = Some(query);
            }
        }
    }
    let script = vec![
        DemoPhase::Reach,
        DemoPhase::Close,
        DemoPhase::Lift,
        DemoPhase::Return,
        DemoPhase::Release,
        DemoPhase::Done,
    ];
    assert_eq!(phases_seen[0], script, "left arm");
    assert_eq!(phases_seen[1], script, "right arm");
    assert!(closed_at[0].is_some() && closed_at[1].is_some(), "both grippers closed");
    assert_ne!(closed_at[0], closed_at[1], "the arms grasp at different queries");
    assert_ne!(key_changes[0], key_changes[1], "left and right key-actions change at different queries");
    // Back where it started, gripper open.
    let (l, l0) = (arm_part(&state, Arm::Left), arm_part(&start, Arm::Left));
    assert!((0..3).all(|i| (l[i] - l0[i]).abs() < 0.005) && l[6] == 1.0);
}

const LINE: &str = r#"{"action_space":"cam_delta","action_hz":30.0,"actions":ROWS,"key_action":KEY,"obs_id":41,"server_timing":{"infer_ms":17}}"#;

fn line(rows: usize, dx: f64) -> String {
    let mut row = vec![0.0; 14];
    row[0] = dx;
    row[6] = 1.0;
    row[13] = 1.0;
    let rows = serde_json::to_string(&vec![row; rows]).expect("json");
    LINE.replace("ROWS", &rows).replace("KEY", &serde_json::to_string(&vec![0.5; 14]).expect("json"))
}

#[test]
fn replay_plays_lines_in_order_then_stops() {
    let text = format!("{}\n\n{}\n", line(16, 0.01), line(16, 0.02));
    let mut replay = ReplayBackend::from_jsonl_str(&text, false).expect("two good lines");
    assert_eq!(replay.len(), 2);
    let obs = common::observation(7, 0, common::state_cam());
    let first = replay.infer(&obs).expect("line 1");
    assert_eq!(first.obs_id, 7, "answers the current observation");
    assert_eq!(first.action_space, ActionSpace::CamDelta);
    assert_eq!(first.actions[0][0], 0.01);
    assert_eq!(replay.infer(&obs).expect("line 2").actions[5][0], 0.02);
    let err = replay.infer(&obs).unwrap_err();
    assert!(matches!(err, BackendError::Exhausted { chunks: 2, .. }));
    assert_eq!(err.reason(), "backend_exhausted");
    let mut looping = ReplayBackend::from_jsonl_str(&text, true).expect("good");
    for _ in 0..2 {
        looping.infer(&obs).expect("played");
    }
    assert_eq!(looping.infer(&obs).expect("starts over").actions[0][0], 0.01);
}

#[test]
fn replay_errors_name_the_line() {
    let bad_rows = format!("{}\n{}\n", line(16, 0.0), line(15, 0.0));
    let err = ReplayBackend::from_jsonl_str(&bad_rows, false).unwrap_err();
    assert!(matches!(&err, ReplayError::Line { line: 2, message } if message.contains("15 action rows")), "{err}");
    let unknown = line(16, 0.0).replace("\"obs_id\"", "\"observation\"");
    let err = ReplayBackend::from_jsonl_str(&unknown, false).unwrap_err();
    assert!(err.to_string().contains("line 1") && err.to_string().contains("observation"), "{err}");
    assert!(matches!(ReplayBackend::from_jsonl_str("\n  \n", false), Err(ReplayError::Empty)));
    let nan = line(16, 0.0).replacen("0.0", "1e999", 1);
    assert!(ReplayBackend::from_jsonl_str(&nan, false).is_err(), "non-finite numbers are refused");
}
