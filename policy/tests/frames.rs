//! The frame store and the observation builder: t_obs from cam_high, state interpolated at t_obs, wrist masks from freshness, camera_lost for the third-person camera.

#![allow(non_snake_case)] // frame names: base_T_ee

mod common;

use std::sync::Arc;

use hvla_policy::action::arm_u_from_base;
use hvla_policy::frames::{
    FrameStore, ObservationBuilder, ObservationConfig, ObservationError, StateSample, state_sample_channel,
};
use hvla_policy::observation::{CameraId, JointState};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

const MS: u64 = 1_000_000;

fn sample(t_ns: u64, q0: f64, x_m: f64, yaw_rad: f64, g: f64) -> StateSample {
    let pose =
        Isometry3::from_parts(Translation3::new(x_m, 0.0, 0.2), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad));
    StateSample {
        t_ns,
        joints: JointState { q_rad: [[q0; 6], [-q0; 6]], qd_rad_s: [[1.0; 6]; 2], gripper_stroke_m: [0.07, 0.01] },
        base_T_ee: [pose, pose],
        gripper_commanded: [g, 1.0],
    }
}

fn config() -> ObservationConfig {
    ObservationConfig { wrist_timeout_ns: 50 * MS, high_timeout_ns: 100 * MS, ..ObservationConfig::default() }
}

fn builder(store: &Arc<FrameStore>) -> ObservationBuilder {
    ObservationBuilder::new(Arc::clone(store), None, common::extrinsics().cam_T_base_both(), config())
}

#[test]
fn state_is_interpolated_at_the_third_person_frame_time() {
    let store = Arc::new(FrameStore::new());
    store.publish(common::frame(CameraId::High, 100 * MS));
    store.publish(common::frame(CameraId::LeftWrist, 110 * MS));
    store.publish(common::frame(CameraId::RightWrist, 60 * MS)); // 70 ms old at now: masked
    let mut b = builder(&store);
    b.set_prompt("hand over the cup");
    b.push_sample(sample(95 * MS, 0.0, 0.20, 0.0, 0.0));
    b.push_sample(sample(105 * MS, 0.2, 0.30, 0.1, 1.0));
    let obs = b.build(130 * MS).expect("everything is there");

    assert_eq!(obs.t_obs_ns, 100 * MS);
    assert_eq!(obs.obs_id, 1);
    assert_eq!(obs.wrist_mask, [true, false]);
    assert_eq!(obs.wrist_mask_u8(), [1, 0]);
    assert!(obs.wrist[1].is_none());
    assert_eq!(&*obs.prompt, "hand over the cup");
    // Halfway: joints, positions and yaw are the means; the gripper is the one at or before t_obs.
    assert!((obs.joints.q_rad[0][0] - 0.1).abs() < 1e-12 && (obs.joints.q_rad[1][5] + 0.1).abs() < 1e-12);
    let pose = obs.base_T_ee[0];
    assert!((pose.translation.x - 0.25).abs() < 1e-12);
    assert!((pose.rotation.euler_angles().2 - 0.05).abs() < 1e-12);
    let cam_T_base = common::extrinsics().cam_T_base_both();
    let expected_left = arm_u_from_base(&cam_T_base[0], &pose, 0.0);
    assert_eq!(&obs.state_cam[..7], &expected_left[..]);
    assert_eq!(obs.state_cam[13], 1.0);
    // The next observation gets the next id.
    assert_eq!(b.build(130 * MS).expect("again").obs_id, 2);
}

#[test]
fn samples_arrive_through_the_ring() {
    let store = Arc::new(FrameStore::new());
    store.publish(common::frame(CameraId::High, 100 * MS));
    let (mut tx, rx) = state_sample_channel(4);
    let mut b = ObservationBuilder::new(Arc::clone(&store), Some(rx), common::extrinsics().cam_T_base_both(), config());
    for t in [90, 95, 100, 105] {
        assert!(tx.push(sample(t * MS, t as f64, 0.2, 0.0, 1.0)));
    }
    assert!(!tx.push(sample(110 * MS, 0.0, 0.2, 0.0, 1.0)), "a full ring drops");
    assert_eq!(tx.dropped(), 1);
    let obs = b.build(101 * MS).expect("covered");
    assert_eq!(obs.joints.q_rad[0][0], 100.0, "an exact sample is used as it is");
    assert_eq!(obs.wrist_mask, [false, false], "no wrist frames at all");
}

#[test]
fn third_person_camera_loss_is_named() {
    let store = Arc::new(FrameStore::new());
    let mut b = builder(&store);
    b.push_sample(sample(0, 0.0, 0.2, 0.0, 1.0));
    let err = b.build(10 * MS).unwrap_err();
    assert_eq!(
        err,
        ObservationError::CameraLost { camera: CameraId::High, last_frame_age_ns: None, timeout_ns: 100 * MS }
    );
    assert_eq!(err.reason(), "camera_lost");
    store.publish(common::frame(CameraId::High, 10 * MS));
    store.publish(common::frame(CameraId::LeftWrist, 10 * MS));
    store.publish(common::frame(CameraId::RightWrist, 10 * MS));
    let err = b.build(111 * MS).unwrap_err();
    assert!(matches!(err, ObservationError::CameraLost { last_frame_age_ns: Some(a), .. } if a == 101 * MS), "{err:?}");
    assert!(err.to_string().contains("cam_high delivered no frame for 101 ms"), "{err}");
    // The wrist cameras alone stopping never stops the policy.
    store.publish(common::frame(CameraId::High, 110 * MS));
    b.push_sample(sample(110 * MS, 0.0, 0.2, 0.0, 1.0));
    assert_eq!(b.build(111 * MS).expect("cam_high is fresh").wrist_mask, [false, false]);
}

#[test]
fn state_coverage_errors() {
    let store = Arc::new(FrameStore::new());
    let mut b = builder(&store);
    b.push_sample(sample(100 * MS, 0.0, 0.2, 0.0, 1.0));
    b.push_sample(sample(200 * MS, 0.0, 0.2, 0.0, 1.0)); // a 100 ms hole
    b.push_sample(sample(150 * MS, 0.0, 0.2, 0.0, 1.0)); // out of order: dropped
    assert_eq!(b.out_of_order_samples(), 1);

    store.publish(common::frame(CameraId::High, 50 * MS));
    assert_eq!(b.build(60 * MS).unwrap_err().reason(), "state_unavailable");
    store.publish(common::frame(CameraId::High, 150 * MS));
    let err = b.build(160 * MS).unwrap_err();
    assert!(matches!(err, ObservationError::StateGap { .. }), "{err:?}");
    // Slightly newer than the newest sample: held; much newer: refused.
    store.publish(common::frame(CameraId::High, 205 * MS));
    assert!(b.build(210 * MS).is_ok());
    store.publish(common::frame(CameraId::High, 230 * MS));
    assert_eq!(b.build(240 * MS).unwrap_err().reason(), "state_unavailable");
}

#[test]
fn frame_store_keeps_the_newest() {
    let store = FrameStore::new();
    store.publish(common::frame(CameraId::LeftWrist, 20));
    store.publish(common::frame(CameraId::LeftWrist, 10)); // late delivery of an older frame
    assert_eq!(store.latest(CameraId::LeftWrist).map(|f| f.t_capture_ns()), Some(20));
    assert_eq!(store.ages_ns(25), [None, Some(5), None]);
    assert!(hvla_policy::observation::CameraFrame::new(CameraId::High, 0, 640, 480, Arc::from(vec![0u8; 10])).is_err());
}
