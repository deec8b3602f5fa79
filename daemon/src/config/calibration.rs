//! `[calibration]` (the included `calibration.toml`): where the arms and the third-person camera sit, the camera's
//! intrinsics and each camera's latency. No defaults: every value is a measurement of one workcell.
//!
//! Poses are written as a rotation (3×3, rows) and a translation in metres, `a_T_b` meaning the pose of b in a
//! (SPEC §3). A rotation must be orthonormal with determinant +1 within [`ROTATION_TOLERANCE`]; the error prints
//! RᵀR and the determinant, so a transposed or hand-rounded matrix is easy to spot.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::ConfigKeyError;
use super::sections::{Problems, need};

/// |RᵀR − I| and |det R − 1| must stay within this, per entry.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// A rigid transform `a_T_b`: `p_a = rotation · p_b + translation_m`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// The rotation matrix, row by row.
    pub rotation: [[f64; 3]; 3],
    /// The translation, m.
    pub translation_m: [f64; 3],
}

impl PoseConfig {
    /// The identity.
    pub const IDENTITY: PoseConfig =
        PoseConfig { rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], translation_m: [0.0; 3] };

    fn matrix(&self) -> Matrix3<f64> {
        let r = &self.rotation;
        Matrix3::new(r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2])
    }

    /// The transform (call on a validated pose: the rotation is taken as given).
    pub fn isometry(&self) -> Isometry3<f64> {
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.matrix()));
        Isometry3::from_parts(Translation3::from(Vector3::from(self.translation_m)), rotation)
    }

    /// The pose of a transform, as the file writes it.
    pub fn from_isometry(pose: &Isometry3<f64>) -> PoseConfig {
        let m = pose.rotation.to_rotation_matrix().into_inner();
        let t = pose.translation.vector;
        PoseConfig { rotation: [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]), translation_m: [t.x, t.y, t.z] }
    }

    /// Pushes an error for a rotation that is not orthonormal with det +1, or a non-finite entry.
    pub(crate) fn validate(&self, key: &str, problems: &mut Problems) {
        let rows = format!("{:?}", self.rotation);
        if self.rotation.iter().flatten().any(|v| !v.is_finite()) {
            problems.push(ConfigKeyError::new(format!("{key}.rotation"), rows, "nine finite numbers (3 rows of 3)"));
        } else {
            let r = self.matrix();
            let product = r.transpose() * r;
            let det = r.determinant();
            let off = (product - Matrix3::identity()).abs().max();
            if off > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
                let p = [0, 1, 2].map(|i| [0, 1, 2].map(|j| format!("{:.9}", product[(i, j)])).join(", "));
                problems.push(ConfigKeyError::new(
                    format!("{key}.rotation"),
                    rows,
                    format!(
                        "an orthonormal matrix with determinant +1 (tolerance {ROTATION_TOLERANCE:e}); here RᵀR = \
                         [[{}], [{}], [{}]] and det = {det:.9} (rows are rows: is it transposed, mirrored or rounded?)",
                        p[0], p[1], p[2]
                    ),
                ));
            }
        }
        for (i, v) in self.translation_m.iter().enumerate() {
            need(
                problems,
                &format!("{key}.translation_m[{i}]"),
                *v,
                v.abs() < 100.0,
                "a finite offset in m (|x| < 100)",
            );
        }
    }
}

/// One arm's calibration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmCalibration {
    /// The arm's base in the world.
    #[allow(non_snake_case)]
    pub world_T_base: PoseConfig,
}

/// The third-person camera (`cam_high`): pinhole intrinsics (of the undistorted image) and latency.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThirdPersonCamera {
    /// Focal lengths, px.
    pub fx_px: f64,
    pub fy_px: f64,
    /// Principal point, px (pixel (u, v) has its centre at (u, v)).
    pub cx_px: f64,
    pub cy_px: f64,
    /// Image size, px.
    pub width_px: u32,
    pub height_px: u32,
    /// Capture-to-stamp delay subtracted from the frame stamp [camera_latency_s], s.
    pub camera_latency_s: f64,
}

/// A wrist camera: only its latency (the model takes wrist images as they are).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WristCamera {
    /// Capture-to-stamp delay [camera_latency_s], s.
    pub camera_latency_s: f64,
}

/// `[calibration]`: the workcell as measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct CalibrationConfig {
    /// The world in the third-person camera's frame (OpenCV axes: x right, y down, z forward).
    pub cam_T_world: PoseConfig,
    /// The left arm (as seen from behind the robot).
    pub left: ArmCalibration,
    /// The right arm.
    pub right: ArmCalibration,
    /// The third-person camera.
    pub cam_high: ThirdPersonCamera,
    /// The left wrist camera.
    pub cam_left_wrist: WristCamera,
    /// The right wrist camera.
    pub cam_right_wrist: WristCamera,
}

/// Largest accepted camera latency: a frame older than this is useless to a 30 Hz policy anyway.
const MAX_CAMERA_LATENCY_S: f64 = 1.0;
/// Largest image side a camera driver is expected to deliver.
const MAX_IMAGE_SIDE_PX: u32 = 8192;

impl CalibrationConfig {
    pub(crate) fn validate(&self, problems: &mut Problems) {
        self.cam_T_world.validate("calibration.cam_T_world", problems);
        self.left.world_T_base.validate("calibration.left.world_T_base", problems);
        self.right.world_T_base.validate("calibration.right.world_T_base", problems);
        let c = &self.cam_high;
        for (key, v) in [("calibration.cam_high.fx_px", c.fx_px), ("calibration.cam_high.fy_px", c.fy_px)] {
            need(problems, key, v, v > 0.0, "a positive focal length in px");
        }
        for (key, v) in [("calibration.cam_high.width_px", c.width_px), ("calibration.cam_high.height_px", c.height_px)]
        {
            if !(1..=MAX_IMAGE_SIDE_PX).contains(&v) {
                problems.push(ConfigKeyError::new(key, v, format!("an image side of 1 to {MAX_IMAGE_SIDE_PX} px")));
            }
        }
        need(
            problems,
            "calibration.cam_high.cx_px",
            c.cx_px,
            (0.0..=f64::from(c.width_px)).contains(&c.cx_px),
            "a principal point inside the image (0 to width_px)",
        );
        need(
            problems,
            "calibration.cam_high.cy_px",
            c.cy_px,
            (0.0..=f64::from(c.height_px)).contains(&c.cy_px),
            "a principal point inside the image (0 to height_px)",
        );
        for (key, v) in [
            ("calibration.cam_high.camera_latency_s", c.camera_latency_s),
            ("calibration.cam_left_wrist.camera_latency_s", self.cam_left_wrist.camera_latency_s),
            ("calibration.cam_right_wrist.camera_latency_s", self.cam_right_wrist.camera_latency_s),
        ] {
            need(problems, key, v, (0.0..MAX_CAMERA_LATENCY_S).contains(&v), "a number of seconds from 0 to below 1");
        }
    }
}
