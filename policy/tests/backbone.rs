//! The backbone interface: the test backbone's features have the model's sizes, are deterministic and move with the images and the prompt; it refuses real buses; feature checks name what is wrong.

mod common;

use std::sync::Arc;

use hvla_policy::backbone::{Backbone, BackboneDims, BackboneError, BackboneFeatures, TestBackbone};
use hvla_policy::backends::BusKind;
use hvla_policy::contract::ModelContract;
use hvla_policy::observation::{CameraFrame, CameraId, Observation};

/// A 64 × 48 frame with a horizontal gradient offset by `shift`.
fn frame(camera: CameraId, shift: u8) -> CameraFrame {
    let (w, h) = (64usize, 48usize);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            rgb[i] = (x * 4) as u8 ^ shift;
            rgb[i + 1] = (y * 5) as u8;
            rgb[i + 2] = shift;
        }
    }
    CameraFrame::new(camera, 0, w as u32, h as u32, Arc::from(rgb)).expect("sized")
}

fn observation(shift: u8, prompt: &str) -> Observation {
    let mut obs = common::observation(1, 0, common::state_cam());
    obs.cam_high = frame(CameraId::High, shift);
    obs.wrist = [Some(frame(CameraId::LeftWrist, shift)), None];
    obs.wrist_mask = [true, false];
    obs.prompt = Arc::from(prompt);
    obs
}

#[test]
fn test_backbone_has_the_model_dims_and_is_deterministic() {
    let dims = BackboneDims::PRISMATIC_DINOSIGLIP_224;
    assert_eq!((dims.cognition, dims.dino_cls, dims.wrist_patches, dims.wrist_feature_width), (4096, 1024, 256, 2176));
    let mut backbone = TestBackbone::new(dims, BusKind::Simulated).expect("simulated buses are fine");
    assert_eq!((backbone.name(), backbone.dims()), ("test", dims));
    let a = backbone.features(&observation(0, "pick up the bottles")).expect("features");
    a.check(&dims).expect("what it returns passes its own check");
    assert_eq!((a.f_cog.len(), a.f_cls.len()), (4096, 1024));
    assert_eq!(a.wrist_views()[0].map(<[f32]>::len), Some(256 * 2176));
    assert!(a.wrist[1].is_none());
    assert_eq!(a.wrist_mask, [true, false]);
    let all = a.f_cog.iter().chain(&a.f_cls).chain(a.wrist[0].iter().flatten());
    assert!(all.into_iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)));
    // Deterministic: a new backbone, the same observation, the same bits.
    let b =
        TestBackbone::new(dims, BusKind::Simulated).unwrap().features(&observation(0, "pick up the bottles")).unwrap();
    assert!(a == b);
    // The images move every feature; the prompt moves f_cog only.
    let other_image = backbone.features(&observation(40, "pick up the bottles")).unwrap();
    assert!(other_image.f_cog != a.f_cog && other_image.f_cls != a.f_cls && other_image.wrist[0] != a.wrist[0]);
    let other_prompt = backbone.features(&observation(0, "put them back")).unwrap();
    assert!(other_prompt.f_cog != a.f_cog);
    assert!(other_prompt.f_cls == a.f_cls && other_prompt.wrist == a.wrist);
    // A wrist frame whose mask bit is 0 is not used.
    let mut masked = observation(0, "x");
    masked.wrist_mask = [false, false];
    assert_eq!(backbone.features(&masked).unwrap().wrist_mask, [false, false]);
}

#[test]
fn test_backbone_refuses_real_buses() {
    let e = TestBackbone::new(BackboneDims::PRISMATIC_DINOSIGLIP_224, BusKind::Real).unwrap_err();
    assert_eq!(e, BackboneError::TestBackboneOnRealBuses);
    assert_eq!(e.reason(), "test_backbone_refused");
    assert!(e.to_string().contains("never drives real arms"));
}

#[test]
fn dims_come_from_the_contract() {
    let mut contract =
        ModelContract::from_json_str(include_str!("fixtures/model_contract.json")).expect("the example contract");
    assert_eq!(BackboneDims::from_contract(&contract).unwrap(), BackboneDims::PRISMATIC_DINOSIGLIP_224);
    for block in &mut contract.heads.motion_planning_model.condition {
        if block.name == "cognition" {
            block.width = 2048;
        }
    }
    let e = BackboneDims::from_contract(&contract).unwrap_err();
    assert!(e.to_string().contains("`cognition` blocks disagree") && e.to_string().contains("[4096, 2048]"), "{e}");
}

#[test]
fn feature_checks_name_the_problem() {
    let dims = BackboneDims { cognition: 4, dino_cls: 2, wrist_patches: 2, wrist_feature_width: 3 };
    let good = BackboneFeatures {
        f_cog: vec![0.0; 4],
        f_cls: vec![0.0; 2],
        wrist: [Some(vec![0.0; 6]), None],
        wrist_mask: [true, false],
    };
    good.check(&dims).expect("good");
    let mut f = good.clone();
    f.f_cog.pop();
    assert_eq!(f.check(&dims).unwrap_err(), BackboneError::Shape { what: "f_cog", expected: 4, got: 3 });
    let mut f = good.clone();
    f.f_cls[1] = f32::NAN;
    assert_eq!(f.check(&dims).unwrap_err(), BackboneError::NonFinite { what: "f_cls", index: 1 });
    let mut f = good.clone();
    f.wrist_mask = [true, true];
    assert_eq!(f.check(&dims).unwrap_err(), BackboneError::MaskMismatch { view: "wrist_right", mask: true });
    let mut f = good;
    f.wrist[0] = Some(vec![0.0; 5]);
    assert_eq!(f.check(&dims).unwrap_err().reason(), "backbone_output_invalid");
}
