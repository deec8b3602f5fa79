//! The model contract: the example parses strictly, internal problems and deployment disagreements are all listed, each by its key.

use hvla_policy::contract::{CameraConvention, ContractError, DatasetFacts, FactSource, LeftRight, ModelContract};

const FIXTURE: &str = include_str!("fixtures/model_contract.json");

fn contract() -> ModelContract {
    ModelContract::from_json_str(FIXTURE).expect("the example contract parses")
}

fn edit(f: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut v: serde_json::Value = serde_json::from_str(FIXTURE).expect("fixture is JSON");
    f(&mut v);
    v.to_string()
}

#[test]
fn example_contract_parses_and_agrees_with_itself() {
    let c = contract();
    assert_eq!(c.action_hz, 30.0);
    assert_eq!(c.gripper.indices, [6, 13]);
    assert!(c.is_assumption("euler.order"));
    assert!(c.is_assumption("normalization.action"), "the group covers its members");
    assert!(!c.is_assumption("action_hz"));
    assert_eq!(c.heads.motion_planning_model.condition_width(), 7296);
    c.check(&c.matching_facts()).expect("a contract agrees with its own facts");
    // Serialize → parse is the identity (the daemon records the contract with each episode).
    let again = ModelContract::from_json_str(&serde_json::to_string(&c).expect("serializes")).expect("re-parses");
    assert_eq!(again, c);
}

#[test]
fn camera_convention_action_hz_and_left_right_are_all_named() {
    let c = contract();
    let mut facts = c.matching_facts();
    facts.config.action_hz = 25.0;
    facts.config.left_right = LeftRight::SeenFromFrontOfRobot;
    facts.calibration.camera_convention = CameraConvention::Opengl;
    let Err(ContractError::Mismatch { mismatches }) = c.check(&facts) else { panic!("must refuse") };
    let keys: Vec<(&str, FactSource)> = mismatches.iter().map(|m| (m.key, m.source)).collect();
    assert_eq!(
        keys,
        vec![
            ("action_hz", FactSource::Config),
            ("left_right", FactSource::Config),
            ("camera.convention", FactSource::Calibration),
        ]
    );
    let message = ContractError::Mismatch { mismatches }.to_string();
    assert!(message.contains("3 place(s)"), "{message}");
    assert!(message.contains("action_hz: the model contract says 30 Hz, the config says 25 Hz"), "{message}");
    assert!(message.contains("camera.convention: the model contract says \"opencv\", the calibration says \"opengl\""));
    assert!(message.contains("left_right"));
}

#[test]
fn dataset_and_calibration_disagreements() {
    let c = contract();
    let mut facts = c.matching_facts();
    facts.calibration.tcp_offset_m = 0.13;
    facts.dataset = Some(DatasetFacts { fps_hz: Some(15.0), wrap_rotation_deltas: Some(false), ..Default::default() });
    let Err(ContractError::Mismatch { mismatches }) = c.check(&facts) else { panic!("must refuse") };
    let keys: Vec<&str> = mismatches.iter().map(|m| m.key).collect();
    assert_eq!(keys, vec!["tcp_offset_m", "action_hz", "euler.wrap_rotation_deltas"]);
    assert_eq!(mismatches[1].source, FactSource::Dataset);
    // A TCP offset within 0.1 mm and no dataset at all pass.
    facts.calibration.tcp_offset_m = 0.14505;
    facts.dataset = None;
    c.check(&facts).expect("within tolerance");
}

#[test]
fn unknown_keys_are_refused() {
    let text = edit(|v| v["euler"]["handedness"] = serde_json::json!("right"));
    let err = ModelContract::from_json_str(&text).unwrap_err();
    assert!(matches!(err, ContractError::Parse { .. }));
    assert!(err.to_string().contains("handedness"), "{err}");
    let text = edit(|v| v["extra"] = serde_json::json!(1));
    assert!(ModelContract::from_json_str(&text).unwrap_err().to_string().contains("extra"));
    let text = edit(|v| {
        v.as_object_mut().map(|o| o.remove("tcp_offset_m"));
    });
    assert!(ModelContract::from_json_str(&text).unwrap_err().to_string().contains("tcp_offset_m"));
}

#[test]
fn internal_problems_are_all_listed() {
    let text = edit(|v| {
        v["horizon"] = serde_json::json!(8);
        v["normalization"]["action"]["mask"][6] = serde_json::json!(true);
        v["heads"]["key_action_model"]["uncondition_shape"] = serde_json::json!([1, 999]);
        v["assumptions"] = serde_json::json!(["euler.order", "euler.order", "camera.focal_length"]);
        v["euler"]["order"] = serde_json::json!("rx_ry_rz");
    });
    let Err(ContractError::Invalid { problems }) = ModelContract::from_json_str(&text) else { panic!("invalid") };
    let all = problems.join("\n");
    assert_eq!(problems.len(), 6, "{all}");
    for needle in [
        "horizon = 8",
        "euler.order",
        "normalization.action: mask[6]",
        "heads.key_action_model.uncondition_shape = [1, 999]",
        "\"euler.order\" twice",
        "\"camera.focal_length\"",
    ] {
        assert!(all.contains(needle), "missing {needle:?} in\n{all}");
    }
}
