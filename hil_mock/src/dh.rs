//! The arm's own forward kinematics: the modified-DH table of the protocol document (section 5.4), not hvla's URDF chain.
//!
//! hil_mock reports its end pose (0x2A2–0x2A4) from this table so that hvla's start-up check of FK
//! against the reported pose compares two independent chains, as on a real arm.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Which θ offsets of the table apply (firmware ≥ S-V1.6-3 uses the "new" ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DhOffsets {
    /// Firmware before S-V1.6-3 (`dh_is_offset = 0`).
    Old,
    /// Firmware from S-V1.6-3 on (`dh_is_offset = 1`, the SDK default).
    New,
}

/// (α_{i−1} rad, a_{i−1} m, d_i m, θ offset old deg, θ offset new deg), protocol section 5.4.
const TABLE: [(f64, f64, f64, f64, f64); 6] = [
    (0.0, 0.0, 0.123, 0.0, 0.0),
    (-core::f64::consts::FRAC_PI_2, 0.0, 0.0, -174.22, -172.22),
    (0.0, 0.28503, 0.0, -100.78, -102.78),
    (core::f64::consts::FRAC_PI_2, -0.02198, 0.25075, 0.0, 0.0),
    (-core::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0),
    (core::f64::consts::FRAC_PI_2, 0.0, 0.091, 0.0, 0.0),
];

/// Pose of the flange (link 6) in the base frame for firmware joint angles `q_rad`.
pub fn base_T_flange(q_rad: &[f64; 6], offsets: DhOffsets) -> Isometry3<f64> {
    let mut t = Isometry3::identity();
    for (i, &(alpha, a, d, off_old, off_new)) in TABLE.iter().enumerate() {
        let offset = match offsets {
            DhOffsets::Old => off_old,
            DhOffsets::New => off_new,
        }
        .to_radians();
        // Modified (Craig) DH: RotX(α) · TransX(a) · RotZ(θ + offset) · TransZ(d).
        let rot_x =
            Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha));
        let trans_x = Isometry3::translation(a, 0.0, 0.0);
        let rot_z = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q_rad[i] + offset),
        );
        let trans_z = Isometry3::translation(0.0, 0.0, d);
        t = t * rot_x * trans_x * rot_z * trans_z;
    }
    t
}

/// The flange pose as the arm reports it: position (m) and roll, pitch, yaw (rad), R = Rz·Ry·Rx.
pub fn reported_end_pose(q_rad: &[f64; 6], offsets: DhOffsets) -> ([f64; 3], [f64; 3]) {
    let t = base_T_flange(q_rad, offsets);
    let (roll, pitch, yaw) = t.rotation.euler_angles();
    ([t.translation.x, t.translation.y, t.translation.z], [roll, pitch, yaw])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_pose_matches_the_sdk() {
        // SDK init_pos: new (56.128, 0, 213.266) mm, RPY (0, 85°, 0); the document's recomputation of old: (54.95, 0, 203.39).
        let (p, rpy) = reported_end_pose(&[0.0; 6], DhOffsets::New);
        assert!((p[0] - 0.056128).abs() < 2e-5 && p[1].abs() < 1e-9 && (p[2] - 0.213266).abs() < 2e-5, "{p:?}");
        assert!(rpy[0].abs() < 1e-6 && (rpy[1] - 85f64.to_radians()).abs() < 1e-4 && rpy[2].abs() < 1e-6, "{rpy:?}");
        let (p, _) = reported_end_pose(&[0.0; 6], DhOffsets::Old);
        assert!((p[0] - 0.05495).abs() < 2e-5 && (p[2] - 0.20339).abs() < 2e-5, "{p:?}");
    }
}
