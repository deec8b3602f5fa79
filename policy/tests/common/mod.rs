//! Shared test helpers: a known camera set-up, observations, frames and simple preparers.
#![allow(dead_code)] // each test file uses a different subset
#![allow(non_snake_case)] // frame names: world_T_cam, base_T_ee

use std::f64::consts::PI;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use hvla_policy::action::{CameraExtrinsics, arm_u_from_base, dual};
use hvla_policy::frames::{ObservationError, ObservationSource};
use hvla_policy::observation::{CameraFrame, CameraId, JointState, Observation};
use hvla_policy::prepare::{ChunkPreparer, ChunkTargets, JointWaypoints, PrepareRejection, PrepareRequest};
use hvla_policy::{CHUNK_STEPS, DualVector};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A camera 1 m above the table looking straight down (image x = world x, image y = world −y);
/// the arm bases 0.3 m either side of the world origin.
pub fn extrinsics() -> CameraExtrinsics {
    let world_T_cam = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 1.0),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
    );
    CameraExtrinsics {
        cam_T_world: world_T_cam.inverse(),
        world_T_base: [Isometry3::translation(0.0, 0.3, 0.0), Isometry3::translation(0.0, -0.3, 0.0)],
    }
}

/// A TCP pose in the base frame at `(x, y, z)`, pointing down (tool z = world −z) and turned 0.3 rad
/// about its axis: in the camera that reads roll 0, pitch 0, yaw −π + 0.3 (near the wrap, far from
/// gimbal lock).
pub fn base_T_ee(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    let down = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), PI)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3);
    Isometry3::from_parts(Translation3::new(x, y, z), down)
}

/// A tiny RGB frame (4×3 px).
pub fn frame(camera: CameraId, t_ns: u64) -> CameraFrame {
    CameraFrame::new(camera, t_ns, 4, 3, Arc::from(vec![128u8; 4 * 3 * 3])).expect("4×3×3 bytes")
}

/// The camera-frame state of both arms at the `base_T_ee` poses below, grippers open.
pub fn state_cam() -> DualVector {
    let e = extrinsics();
    let (l, r) = base_poses();
    dual(&arm_u_from_base(&e.cam_T_base_both()[0], &l, 1.0), &arm_u_from_base(&e.cam_T_base_both()[1], &r, 1.0))
}

pub fn base_poses() -> (Isometry3<f64>, Isometry3<f64>) {
    (base_T_ee(0.25, -0.05, 0.2), base_T_ee(0.25, 0.05, 0.2))
}

pub fn joints() -> JointState {
    JointState { q_rad: [[0.1, 0.5, -0.5, 0.0, 0.3, 0.0]; 2], qd_rad_s: [[0.0; 6]; 2], gripper_stroke_m: [0.07; 2] }
}

/// A full observation with all cameras present.
pub fn observation(obs_id: u64, t_obs_ns: u64, state_cam: DualVector) -> Observation {
    let (l, r) = base_poses();
    Observation {
        obs_id,
        t_obs_ns,
        cam_high: frame(CameraId::High, t_obs_ns),
        wrist: [Some(frame(CameraId::LeftWrist, t_obs_ns)), Some(frame(CameraId::RightWrist, t_obs_ns))],
        wrist_mask: [true, true],
        state_cam,
        joints: joints(),
        base_T_ee: [l, r],
        prompt: Arc::from("pick up the bottles"),
    }
}

/// An observation source that counts obs ids and can be told the camera is gone.
#[derive(Clone, Default)]
pub struct TestSource {
    pub camera_lost: Arc<AtomicBool>,
    next_id: u64,
}

impl ObservationSource for TestSource {
    fn observe(&mut self, now_ns: u64) -> Result<Observation, ObservationError> {
        if self.camera_lost.load(Ordering::Relaxed) {
            return Err(ObservationError::CameraLost {
                camera: CameraId::High,
                last_frame_age_ns: Some(1_000_000_000),
                timeout_ns: 200_000_000,
            });
        }
        self.next_id += 1;
        Ok(observation(self.next_id, now_ns.saturating_sub(1_000_000), state_cam()))
    }
}

/// A preparer that answers every step with the seed joints and remembers the last targets.
#[derive(Clone, Default)]
pub struct SeedPreparer {
    pub last_targets: Arc<Mutex<Option<ChunkTargets>>>,
}

impl ChunkPreparer for SeedPreparer {
    fn prepare(&mut self, request: &PrepareRequest<'_>) -> Result<JointWaypoints, PrepareRejection> {
        if let Ok(mut slot) = self.last_targets.lock() {
            *slot = Some(*request.targets);
        }
        let q = request.observation.joints.q_rad;
        Ok(JointWaypoints { q_rad: [[q[0]; CHUNK_STEPS], [q[1]; CHUNK_STEPS]], near_singular: [false; 2] })
    }
}

/// A zero-motion `cam_delta` chunk (grippers open), as rows.
pub fn still_rows() -> Vec<Vec<f64>> {
    let mut row = vec![0.0; 14];
    row[6] = 1.0;
    row[13] = 1.0;
    vec![row; CHUNK_STEPS]
}
