//! Jacobians against central finite differences of the forward kinematics, in a non-trivial world frame, and
//! the two-arm / camera frame plumbing of `Workcell`.
#![allow(non_snake_case)] // frame names: world_T_base, base_T_ee

mod common;

use common::{Rng, model};
use hvla_safety::kinematics::{ArmSide, JOINT_COUNT, LinkId, Workcell, ZeroVariant, two_arm_point_jacobian};
use nalgebra::{Isometry3, Matrix3x6, Matrix6, Point3, Vector3};

const STEP_RAD: f64 = 1e-6;
/// Central differences at h = 1e-6 on a ~1 m lever: truncation ~h², rounding ~1e-16/h; 1e-8 leaves margin.
const FD_TOL: f64 = 1e-8;

fn perturbed(q: &[f64; JOINT_COUNT], i: usize, h: f64) -> [f64; JOINT_COUNT] {
    let mut out = *q;
    out[i] += h;
    out
}

#[test]
fn tcp_jacobian_matches_finite_differences() {
    let mut rng = Rng::new(0x6a61_636f_6269_616e);
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        let m = model(variant);
        for _ in 0..1000 {
            let world_T_base = rng.isometry(1.0);
            let q = rng.joints(&m, 0.1);
            let j = m.frames(&q, &world_T_base).tcp_jacobian();
            let mut fd = Matrix6::zeros();
            for i in 0..JOINT_COUNT {
                let plus = m.frames(&perturbed(&q, i, STEP_RAD), &world_T_base).world_T_tcp;
                let minus = m.frames(&perturbed(&q, i, -STEP_RAD), &world_T_base).world_T_tcp;
                let v = (plus.translation.vector - minus.translation.vector) / (2.0 * STEP_RAD);
                // ω from the rotation between the two samples, expressed in the world frame.
                let w = (plus.rotation * minus.rotation.inverse()).scaled_axis() / (2.0 * STEP_RAD);
                fd.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
                fd.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
            }
            let err = (j - fd).amax();
            assert!(err < FD_TOL, "{variant:?} q={q:?}: {err}\n{j}\n{fd}");
        }
    }
}

#[test]
fn point_jacobians_match_finite_differences_on_every_link() {
    let m = model(ZeroVariant::Shifted2Deg);
    let mut rng = Rng::new(0x0070_6f69_6e74_5f6a);
    for _ in 0..1000 {
        let world_T_base = rng.isometry(1.0);
        let q = rng.joints(&m, 0.1);
        let link = LinkId::ALL[rng.below(LinkId::ALL.len())];
        let p_link = rng.point(0.2);
        let f = m.frames(&q, &world_T_base);
        let p_world = f.world_T(link) * p_link;
        let j = f.point_jacobian(link, &p_world);
        let mut fd = Matrix3x6::zeros();
        for i in 0..JOINT_COUNT {
            let plus = m.frames(&perturbed(&q, i, STEP_RAD), &world_T_base).world_T_link[link.index()] * p_link;
            let minus = m.frames(&perturbed(&q, i, -STEP_RAD), &world_T_base).world_T_link[link.index()] * p_link;
            fd.fixed_view_mut::<3, 1>(0, i).copy_from(&((plus - minus) / (2.0 * STEP_RAD)));
        }
        let err = (j - fd).amax();
        assert!(err < FD_TOL, "{link:?}: {err}");
        // Joints beyond the link do not move it.
        for i in link.index()..JOINT_COUNT {
            assert_eq!(j.column(i).norm(), 0.0);
        }
    }
}

#[test]
fn point_jacobian_at_the_tcp_is_the_linear_part_of_the_tcp_jacobian() {
    let m = model(ZeroVariant::UrdfOriginal);
    let mut rng = Rng::new(3);
    for _ in 0..200 {
        let f = m.frames(&rng.joints(&m, 0.0), &rng.isometry(0.5));
        let p = Point3::from(f.world_T_tcp.translation.vector);
        let j = f.point_jacobian(LinkId::Link6, &p);
        let j6 = f.tcp_jacobian();
        assert!((j - j6.fixed_view::<3, 6>(0, 0)).amax() < 1e-15);
    }
}

#[test]
fn world_frame_jacobian_is_the_base_frame_one_rotated() {
    let m = model(ZeroVariant::Shifted2Deg);
    let mut rng = Rng::new(4);
    for _ in 0..200 {
        let q = rng.joints(&m, 0.0);
        let world_T_base = rng.isometry(1.0);
        let j_base = m.frames(&q, &Isometry3::identity()).tcp_jacobian();
        let j_world = m.frames(&q, &world_T_base).tcp_jacobian();
        let r = world_T_base.rotation.to_rotation_matrix();
        let mut rotated = j_base;
        for c in 0..JOINT_COUNT {
            let v: Vector3<f64> = r * j_base.fixed_view::<3, 1>(0, c);
            let w: Vector3<f64> = r * j_base.fixed_view::<3, 1>(3, c);
            rotated.fixed_view_mut::<3, 1>(0, c).copy_from(&v);
            rotated.fixed_view_mut::<3, 1>(3, c).copy_from(&w);
        }
        assert!((rotated - j_world).amax() < 1e-12);
    }
}

#[test]
fn workcell_places_both_arms_and_the_camera() {
    let m = model(ZeroVariant::Shifted2Deg);
    let mut rng = Rng::new(5);
    let cell = Workcell { world_T_base: [rng.isometry(0.5), rng.isometry(0.5)], cam_T_world: rng.isometry(1.0) };
    let q = [rng.joints(&m, 0.0), rng.joints(&m, 0.0)];
    let frames = cell.frames(&m, &q);
    for arm in ArmSide::BOTH {
        let base_T_ee = m.base_T_ee(&q[arm.index()]);
        let world_T_ee = frames[arm.index()].world_T_tcp;
        let expect = cell.world_T_base(arm) * base_T_ee;
        assert!((expect.to_homogeneous() - world_T_ee.to_homogeneous()).amax() < 1e-12);
        // SPEC §3: cam_T_ee = cam_T_world · world_T_base · base_T_ee(q).
        let cam_T_ee = cell.cam_T_ee(arm, &base_T_ee);
        let expect = cell.cam_T_world * world_T_ee;
        assert!((expect.to_homogeneous() - cam_T_ee.to_homogeneous()).amax() < 1e-12);
        // The 3×12 layout puts each arm's columns in its own block.
        let p = Point3::from(world_T_ee.translation.vector);
        let j = frames[arm.index()].point_jacobian(LinkId::Link6, &p);
        let j12 = two_arm_point_jacobian(arm, &j);
        assert_eq!(j12.fixed_view::<3, 6>(0, arm.first_column()), j);
        let other = 6 - arm.first_column();
        assert_eq!(j12.fixed_view::<3, 6>(0, other).amax(), 0.0);
    }
}
