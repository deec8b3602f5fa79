//! What a backend sees: camera frames with their stamps, the joint state and the camera-frame state at t_obs, the wrist mask and the prompt.

use core::fmt;
use std::sync::Arc;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::{ArmJoints, DualVector};

/// The three cameras of the Cobot Magic (SPEC section 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum CameraId {
    /// The third-person camera: it defines the action frame and t_obs.
    #[serde(rename = "cam_high")]
    High,
    #[serde(rename = "cam_left_wrist")]
    LeftWrist,
    #[serde(rename = "cam_right_wrist")]
    RightWrist,
}

impl CameraId {
    pub const ALL: [CameraId; 3] = [CameraId::High, CameraId::LeftWrist, CameraId::RightWrist];
    /// The wrist cameras in mask order `[left, right]`.
    pub const WRISTS: [CameraId; 2] = [CameraId::LeftWrist, CameraId::RightWrist];

    /// The name used in configs, recordings and the remote schema.
    pub const fn name(self) -> &'static str {
        match self {
            CameraId::High => "cam_high",
            CameraId::LeftWrist => "cam_left_wrist",
            CameraId::RightWrist => "cam_right_wrist",
        }
    }

    /// Index into `[_; 3]` arrays, in [`CameraId::ALL`] order.
    pub const fn index(self) -> usize {
        match self {
            CameraId::High => 0,
            CameraId::LeftWrist => 1,
            CameraId::RightWrist => 2,
        }
    }
}

impl fmt::Display for CameraId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A frame whose pixel buffer does not match its size.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameSizeError {
    pub camera: CameraId,
    pub width_px: u32,
    pub height_px: u32,
    pub bytes: usize,
}

impl fmt::Display for FrameSizeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} frame of {}×{} px needs {} RGB bytes, got {}; the camera backend mis-sized its buffer",
            self.camera,
            self.width_px,
            self.height_px,
            u64::from(self.width_px) * u64::from(self.height_px) * 3,
            self.bytes
        )
    }
}

impl std::error::Error for FrameSizeError {}

/// One RGB frame (8 bit, row-major, `height × width × 3`) and its capture time on the daemon clock
/// (already corrected by `camera_latency_s`). The pixels are shared, so copies are cheap.
#[derive(Clone, PartialEq)]
pub struct CameraFrame {
    camera: CameraId,
    t_capture_ns: u64,
    width_px: u32,
    height_px: u32,
    rgb: Arc<[u8]>,
}

impl fmt::Debug for CameraFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CameraFrame")
            .field("camera", &self.camera)
            .field("t_capture_ns", &self.t_capture_ns)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .finish_non_exhaustive()
    }
}

impl CameraFrame {
    /// A frame; refuses a buffer that does not hold exactly `width × height × 3` bytes.
    pub fn new(
        camera: CameraId,
        t_capture_ns: u64,
        width_px: u32,
        height_px: u32,
        rgb: Arc<[u8]>,
    ) -> Result<Self, FrameSizeError> {
        let expected = u64::from(width_px) * u64::from(height_px) * 3;
        if rgb.len() as u64 != expected {
            return Err(FrameSizeError { camera, width_px, height_px, bytes: rgb.len() });
        }
        Ok(CameraFrame { camera, t_capture_ns, width_px, height_px, rgb })
    }

    pub fn camera(&self) -> CameraId {
        self.camera
    }
    pub fn t_capture_ns(&self) -> u64 {
        self.t_capture_ns
    }
    pub fn width_px(&self) -> u32 {
        self.width_px
    }
    pub fn height_px(&self) -> u32 {
        self.height_px
    }
    /// The pixels, `height × width × 3`, row-major.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }
    /// The shared pixel buffer (to hand on without copying).
    pub fn rgb_shared(&self) -> &Arc<[u8]> {
        &self.rgb
    }
}

/// Both arms' joint state at one instant (firmware coordinates), `[left, right]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Joint positions (rad).
    pub q_rad: [ArmJoints; 2],
    /// Joint velocities (rad/s): the executor's step-0 tangent.
    pub qd_rad_s: [ArmJoints; 2],
    /// Measured gripper stroke (m); recorded, never binarized.
    pub gripper_stroke_m: [f64; 2],
}

impl JointState {
    /// The remote schema's `joints: f32[14]`: `[q_left(6), stroke_left, q_right(6), stroke_right]`.
    pub fn to_remote_14(&self) -> [f32; 14] {
        let mut out = [0.0f32; 14];
        for arm in 0..2 {
            for j in 0..6 {
                out[arm * 7 + j] = self.q_rad[arm][j] as f32;
            }
            out[arm * 7 + 6] = self.gripper_stroke_m[arm] as f32;
        }
        out
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.q_rad.iter().chain(self.qd_rad_s.iter()).flatten().all(|v| v.is_finite())
            && self.gripper_stroke_m.iter().all(|v| v.is_finite())
    }
}

/// One observation: what the policy is asked about.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Opaque id; the chunk that answers it carries it back.
    pub obs_id: u64,
    /// Capture time of the third-person frame (daemon clock, ns).
    pub t_obs_ns: u64,
    /// The third-person frame (`cam_high`).
    pub cam_high: CameraFrame,
    /// The wrist frames `[left, right]`; `None` where the camera is masked out.
    pub wrist: [Option<CameraFrame>; 2],
    /// Wrist-camera availability `[left, right]` (the model's `m_wrist`).
    pub wrist_mask: [bool; 2],
    /// The state `u` of both arms in the camera frame at t_obs (exactly what the policy is given,
    /// and the chunk's anchor).
    pub state_cam: DualVector,
    /// The joint state interpolated at t_obs.
    pub joints: JointState,
    /// The TCP poses in each arm's base frame at t_obs, `[left, right]`.
    pub base_T_ee: [Isometry3<f64>; 2],
    /// The task instruction.
    pub prompt: Arc<str>,
}

impl Observation {
    /// The remote schema's `wrist_mask: u8[2]`.
    pub fn wrist_mask_u8(&self) -> [u8; 2] {
        [u8::from(self.wrist_mask[0]), u8::from(self.wrist_mask[1])]
    }
}
