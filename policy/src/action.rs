//! The camera-centric action space (SPEC section 3): poses in the third-person camera frame, the 7-D `u` per arm, the 14-D vector, deltas and their integration.
//!
//! # Conventions, stated once
//! - **Frames.** `a_T_b` maps coordinates in frame `b` to frame `a`. The TCP pose used by the model is
//!   `cam_T_ee = cam_T_world · world_T_base · base_T_ee(q)`, where `ee` is the TCP (the gripper's
//!   tool point, 0.145 m along the flange z on the PiPER; the contract's `tcp_offset_m`).
//! - **Camera axes.** OpenCV: x right, y down, z forward (out of the lens). The calibration hands in
//!   `cam_T_world` in those axes; the contract's `camera.convention` says the model was trained so.
//! - **Euler angles.** `R = Rz(yaw) · Ry(pitch) · Rx(roll)`, roll and yaw in (−π, π], pitch in
//!   [−π/2, π/2]. This is nalgebra's [`Rotation3::from_euler_angles`] / [`Rotation3::euler_angles`]
//!   (and the PiPER's and the URDF's rpy convention); [`euler_from_rotation_rad`] only folds the
//!   atan2 result −π onto +π so the ranges above are exact.
//! - **u.** `[x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad, g]`, g the *commanded* binary gripper
//!   state, 1 open, 0 closed. Two arms: `[u_left, u_right]`; single-arm data is replicated into both
//!   halves (the paper's V2, [`replicate`]).
//! - **Delta.** `Δa_{k+1} = [p_{k+1} − p_k, r_{k+1} − r_k, g_{k+1}]`; the rotation difference is
//!   wrapped to (−π, π] when the contract's wrap flag is set ([`DeltaWrap`]). The gripper entry is
//!   absolute, never a difference, and is never summed on integration.

use core::f64::consts::{PI, TAU};
use core::fmt;

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{ARM_DIM, Arm, ArmVector, CHUNK_STEPS, DualVector};

/// Whether rotation differences are wrapped to (−π, π] (the contract's `euler.wrap_rotation_deltas`).
///
/// Wrapping keeps a yaw that crosses ±π a small step instead of a 2π jump. Integration is exact
/// either way because adding 2π to an Euler angle does not change the rotation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeltaWrap {
    /// `r_{k+1} − r_k` wrapped to (−π, π] per component.
    Wrapped,
    /// The raw difference (for data trained without wrapping).
    Raw,
}

impl DeltaWrap {
    /// From the contract's boolean flag.
    pub const fn from_flag(wrap: bool) -> Self {
        if wrap { DeltaWrap::Wrapped } else { DeltaWrap::Raw }
    }
}

/// Bad input to the action-space functions.
#[derive(Clone, Debug, PartialEq)]
pub enum ActionError {
    /// A gripper signal was NaN or infinite: the commanded state is unknown.
    NonFiniteGripper { value: f64 },
    /// The open stroke used to turn a commanded stroke into a fraction is not positive.
    BadOpenStroke { open_stroke_m: f64 },
}

impl fmt::Display for ActionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ActionError::NonFiniteGripper { value } => write!(
                f,
                "gripper command {value} is not a number: the commanded gripper state is unknown; \
                 check the leader's 0x159 stream or the executor's gripper output"
            ),
            ActionError::BadOpenStroke { open_stroke_m } => write!(
                f,
                "gripper open stroke {open_stroke_m} m is not positive; configure the gripper (0x47D) \
                 or set gripper_open_m"
            ),
        }
    }
}

impl std::error::Error for ActionError {}

/// Wraps an angle to (−π, π]. NaN stays NaN (validation rejects it later, with a reason).
pub fn wrap_angle_rad(angle_rad: f64) -> f64 {
    // In range: returned bit-exact (the shift below would round tiny angles).
    if angle_rad > -PI && angle_rad <= PI {
        return angle_rad;
    }
    // rem_euclid can round up to exactly TAU for tiny negative inputs; the two folds below make the
    // half-open range exact either way.
    let mut r = (angle_rad + PI).rem_euclid(TAU) - PI;
    if r <= -PI {
        r += TAU;
    }
    if r > PI {
        r -= TAU;
    }
    r
}

/// `R = Rz(yaw) · Ry(pitch) · Rx(roll)` from `[roll, pitch, yaw]`.
pub fn rotation_from_euler_rad(rpy_rad: [f64; 3]) -> Rotation3<f64> {
    Rotation3::from_euler_angles(rpy_rad[0], rpy_rad[1], rpy_rad[2])
}

/// `[roll, pitch, yaw]` of `R = Rz(yaw) · Ry(pitch) · Rx(roll)`; roll and yaw in (−π, π], pitch in
/// [−π/2, π/2]. At pitch = ±π/2 (gimbal lock) roll and yaw are not unique; nalgebra's choice is kept.
pub fn euler_from_rotation_rad(rotation: &Rotation3<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = rotation.euler_angles();
    [wrap_angle_rad(roll), pitch, wrap_angle_rad(yaw)]
}

/// One arm's `u` from its TCP pose in the camera frame and its commanded gripper state.
pub fn arm_u_from_pose(cam_T_ee: &Isometry3<f64>, gripper: f64) -> ArmVector {
    let p = cam_T_ee.translation.vector;
    let rpy = euler_from_rotation_rad(&cam_T_ee.rotation.to_rotation_matrix());
    [p.x, p.y, p.z, rpy[0], rpy[1], rpy[2], gripper]
}

/// The TCP pose in the camera frame described by `u` (the gripper entry is ignored). Any Euler
/// values are accepted: integrated targets may leave the canonical ranges and still name a rotation.
pub fn pose_from_arm_u(u: &ArmVector) -> Isometry3<f64> {
    let rotation = UnitQuaternion::from_rotation_matrix(&rotation_from_euler_rad([u[3], u[4], u[5]]));
    Isometry3::from_parts(Translation3::new(u[0], u[1], u[2]), rotation)
}

/// `cam_T_ee = cam_T_world · world_T_base · base_T_ee`.
pub fn cam_T_ee(
    cam_T_world: &Isometry3<f64>,
    world_T_base: &Isometry3<f64>,
    base_T_ee: &Isometry3<f64>,
) -> Isometry3<f64> {
    cam_T_world * world_T_base * base_T_ee
}

/// The third-person camera's extrinsics and where each arm's base stands in the world: what the
/// calibration hands in. Everything the policy side needs is `cam_T_base` per arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraExtrinsics {
    /// World coordinates → camera coordinates (OpenCV axes).
    pub cam_T_world: Isometry3<f64>,
    /// Each arm's base in the world, `[left, right]`.
    pub world_T_base: [Isometry3<f64>; 2],
}

impl CameraExtrinsics {
    /// `cam_T_base = cam_T_world · world_T_base` for one arm.
    pub fn cam_T_base(&self, arm: Arm) -> Isometry3<f64> {
        self.cam_T_world * self.world_T_base[arm.index()]
    }

    /// `cam_T_base` for both arms, `[left, right]`.
    pub fn cam_T_base_both(&self) -> [Isometry3<f64>; 2] {
        [self.cam_T_base(Arm::Left), self.cam_T_base(Arm::Right)]
    }
}

/// One arm's `u` from its base-frame TCP pose: `cam_T_base · base_T_ee`, then Euler.
pub fn arm_u_from_base(cam_T_base: &Isometry3<f64>, base_T_ee: &Isometry3<f64>, gripper: f64) -> ArmVector {
    arm_u_from_pose(&(cam_T_base * base_T_ee), gripper)
}

/// `[u_left, u_right]`.
pub fn dual(left: &ArmVector, right: &ArmVector) -> DualVector {
    let mut out = [0.0; 14];
    out[..ARM_DIM].copy_from_slice(left);
    out[ARM_DIM..].copy_from_slice(right);
    out
}

/// One arm's half of a 14-D vector.
pub fn arm_part(v: &DualVector, arm: Arm) -> ArmVector {
    let mut out = [0.0; ARM_DIM];
    let start = arm.index() * ARM_DIM;
    out.copy_from_slice(&v[start..start + ARM_DIM]);
    out
}

/// `(u_left, u_right)`.
pub fn split(v: &DualVector) -> (ArmVector, ArmVector) {
    (arm_part(v, Arm::Left), arm_part(v, Arm::Right))
}

/// Single-arm data into the 14-D interface by replication, `u → [u, u]` (the paper's V2, the
/// final H-VLA models). The same applies to states, key-actions and deltas.
pub fn replicate(single: &ArmVector) -> DualVector {
    dual(single, single)
}

/// One arm's action step from `u_k` to `u_{k+1}`: position and rotation differences, the
/// gripper absolute (`g_{k+1}`).
pub fn arm_delta(u_k: &ArmVector, u_k1: &ArmVector, wrap: DeltaWrap) -> ArmVector {
    let mut d = [0.0; ARM_DIM];
    for i in 0..3 {
        d[i] = u_k1[i] - u_k[i];
    }
    for i in 3..6 {
        let raw = u_k1[i] - u_k[i];
        d[i] = match wrap {
            DeltaWrap::Wrapped => wrap_angle_rad(raw),
            DeltaWrap::Raw => raw,
        };
    }
    d[6] = u_k1[6];
    d
}

/// The two-arm action step, each arm independently.
pub fn dual_delta(u_k: &DualVector, u_k1: &DualVector, wrap: DeltaWrap) -> DualVector {
    let (l0, r0) = split(u_k);
    let (l1, r1) = split(u_k1);
    dual(&arm_delta(&l0, &l1, wrap), &arm_delta(&r0, &r1, wrap))
}

/// The action steps of a trajectory: element k is `Δa_{k+1}` (from `u_k` to `u_{k+1}`), so the
/// result is one shorter than the input (empty for fewer than two states).
pub fn deltas_from_trajectory(states: &[DualVector], wrap: DeltaWrap) -> Vec<DualVector> {
    states.windows(2).map(|w| dual_delta(&w[0], &w[1], wrap)).collect()
}

/// Integrates a chunk back into targets: pose target j = anchor + Σ_{i≤j} Δpose_i; the gripper of
/// step j is `g_j` itself (absolute, never summed). Angles are summed as they are and may leave
/// (−π, π]; they still name the intended rotation ([`pose_from_arm_u`] accepts them).
pub fn integrate_deltas(anchor: &DualVector, deltas: &[DualVector; CHUNK_STEPS]) -> [DualVector; CHUNK_STEPS] {
    let mut out = [[0.0; 14]; CHUNK_STEPS];
    let mut current = *anchor;
    for (j, delta) in deltas.iter().enumerate() {
        for arm in 0..2 {
            let base = arm * ARM_DIM;
            for i in 0..6 {
                current[base + i] += delta[base + i];
            }
            current[base + 6] = delta[base + 6];
        }
        out[j] = current;
    }
    out
}

/// Like [`integrate_deltas`] for a slice of any length (labels, recorded data).
pub fn integrate_delta_slice(anchor: &DualVector, deltas: &[DualVector]) -> Vec<DualVector> {
    let mut current = *anchor;
    deltas
        .iter()
        .map(|delta| {
            for arm in 0..2 {
                let base = arm * ARM_DIM;
                for i in 0..6 {
                    current[base + i] += delta[base + i];
                }
                current[base + 6] = delta[base + 6];
            }
            current
        })
        .collect()
}

/// Binarizes a commanded gripper signal: `open_fraction ≥ threshold` → 1 (open), else 0 (closed).
///
/// The signal is the *commanded* one (the leader's 0x159 stroke as a fraction of the open stroke
/// in teleop, the executed g when the policy runs). The follower's measured stroke is never
/// binarized: a gripper closed on a 40 mm pot handle is closed.
pub fn binarize_gripper(open_fraction: f64, threshold: f64) -> Result<f64, ActionError> {
    if !open_fraction.is_finite() {
        return Err(ActionError::NonFiniteGripper { value: open_fraction });
    }
    Ok(if open_fraction >= threshold { 1.0 } else { 0.0 })
}

/// A commanded stroke (m) as a fraction of the open stroke (m), for [`binarize_gripper`].
pub fn gripper_open_fraction(commanded_stroke_m: f64, open_stroke_m: f64) -> Result<f64, ActionError> {
    if !(open_stroke_m.is_finite() && open_stroke_m > 0.0) {
        return Err(ActionError::BadOpenStroke { open_stroke_m });
    }
    if !commanded_stroke_m.is_finite() {
        return Err(ActionError::NonFiniteGripper { value: commanded_stroke_m });
    }
    Ok(commanded_stroke_m / open_stroke_m)
}

/// The geodesic angle (rad) between two rotations, `‖log(R_aᵀ R_b)‖`.
pub fn geodesic_angle_rad(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

/// Distance between two positions (m).
pub fn distance_m(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a - b).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::FRAC_PI_2;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn wrap_is_half_open_at_minus_pi() {
        assert_eq!(wrap_angle_rad(PI), PI);
        assert_eq!(wrap_angle_rad(-PI), PI);
        assert!(close(wrap_angle_rad(3.0 * PI), PI, 1e-12));
        assert!(close(wrap_angle_rad(-3.0 * PI + 1e-9), -PI + 1e-9, 1e-9));
        assert!(close(wrap_angle_rad(0.1 + TAU), 0.1, 1e-12));
        assert_eq!(wrap_angle_rad(-1e-300), -1e-300);
        assert!(wrap_angle_rad(f64::NAN).is_nan());
    }

    #[test]
    fn euler_convention_is_rz_ry_rx() {
        let (roll, pitch, yaw) = (0.3, -0.2, 1.1);
        let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        let r = rotation_from_euler_rad([roll, pitch, yaw]);
        assert!((r.matrix() - expected.matrix()).norm() < 1e-12);
        let back = euler_from_rotation_rad(&r);
        assert!(close(back[0], roll, 1e-12) && close(back[1], pitch, 1e-12) && close(back[2], yaw, 1e-12));
    }

    #[test]
    fn euler_ranges_fold_minus_pi() {
        // A rotation of π about x: atan2 may answer −π; the convention says +π.
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), PI);
        let rpy = euler_from_rotation_rad(&r);
        assert!(rpy[0] > 0.0 && close(rpy[0], PI, 1e-12), "{rpy:?}");
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), -PI);
        let rpy = euler_from_rotation_rad(&r);
        assert!(rpy[2] > 0.0 && close(rpy[2], PI, 1e-12), "{rpy:?}");
        // Pitch stays in [−π/2, π/2] even at the gimbal.
        let r = rotation_from_euler_rad([0.4, FRAC_PI_2, -0.3]);
        let rpy = euler_from_rotation_rad(&r);
        assert!(rpy[1] <= FRAC_PI_2 + 1e-12);
        assert!((rotation_from_euler_rad(rpy).matrix() - r.matrix()).norm() < 1e-9);
    }

    /// A camera 1 m above the table looking straight down: image x = world x, image y = world −y,
    /// optical axis = world −z. A TCP 0.1 m above the table at world (0.2, 0.3) sits at
    /// (0.2, −0.3, 0.9) in the camera; its identity orientation reads roll = π.
    #[test]
    fn known_pose_through_the_frames() {
        let world_T_cam = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
        );
        let extrinsics = CameraExtrinsics {
            cam_T_world: world_T_cam.inverse(),
            world_T_base: [Isometry3::translation(0.0, 0.3, 0.0), Isometry3::translation(0.0, -0.3, 0.0)],
        };
        let base_T_ee = Isometry3::translation(0.2, 0.0, 0.1);
        let u = arm_u_from_base(&extrinsics.cam_T_base(Arm::Left), &base_T_ee, 1.0);
        let expected = [0.2, -0.3, 0.9, PI, 0.0, 0.0, 1.0];
        for (a, b) in u.iter().zip(expected) {
            assert!(close(*a, b, 1e-12), "{u:?}");
        }
        let u_right = arm_u_from_base(&extrinsics.cam_T_base(Arm::Right), &base_T_ee, 0.0);
        assert!(close(u_right[1], 0.3, 1e-12) && u_right[6] == 0.0);
        // And back: the pose from u is the composed pose.
        let composed = cam_T_ee(&extrinsics.cam_T_world, &extrinsics.world_T_base[0], &base_T_ee);
        let from_u = pose_from_arm_u(&u);
        assert!((composed.to_homogeneous() - from_u.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn yaw_across_pi_gives_a_small_wrapped_delta() {
        let a: ArmVector = [0.0, 0.0, 0.5, 0.0, 0.0, PI - 0.02, 1.0];
        let b: ArmVector = [0.01, 0.0, 0.5, 0.0, 0.0, -PI + 0.03, 0.0];
        let d = arm_delta(&a, &b, DeltaWrap::Wrapped);
        assert!(close(d[5], 0.05, 1e-12), "{d:?}");
        assert_eq!(d[6], 0.0, "gripper is absolute");
        let raw = arm_delta(&a, &b, DeltaWrap::Raw);
        assert!(close(raw[5], -TAU + 0.05, 1e-12));
        // Both integrate to the same rotation.
        for delta in [d, raw] {
            let mut u = a;
            for i in 0..6 {
                u[i] += delta[i];
            }
            let ra = pose_from_arm_u(&u).rotation;
            let rb = pose_from_arm_u(&b).rotation;
            assert!(ra.angle_to(&rb) < 1e-9);
        }
    }

    #[test]
    fn replication_copies_into_both_halves() {
        let u: ArmVector = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0];
        let v = replicate(&u);
        assert_eq!(split(&v), (u, u));
        assert_eq!(v[6], 1.0);
        assert_eq!(v[13], 1.0);
    }

    #[test]
    fn integration_never_sums_the_gripper() {
        let anchor = replicate(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let mut deltas = [[0.0; 14]; CHUNK_STEPS];
        for (j, d) in deltas.iter_mut().enumerate() {
            d[0] = 0.01;
            d[6] = if j < 8 { 1.0 } else { 0.0 };
            d[13] = 1.0;
        }
        let targets = integrate_deltas(&anchor, &deltas);
        assert!(close(targets[15][0], 0.16, 1e-12));
        assert_eq!(targets[7][6], 1.0);
        assert_eq!(targets[8][6], 0.0);
        assert_eq!(targets[15][13], 1.0);
    }

    #[test]
    fn gripper_binarization() {
        assert_eq!(binarize_gripper(0.5, 0.5), Ok(1.0));
        assert_eq!(binarize_gripper(0.49, 0.5), Ok(0.0));
        assert!(binarize_gripper(f64::NAN, 0.5).is_err());
        let f = gripper_open_fraction(0.035, 0.07).expect("valid stroke");
        assert_eq!(binarize_gripper(f, 0.5), Ok(1.0));
        assert!(gripper_open_fraction(0.01, 0.0).is_err());
    }
}
