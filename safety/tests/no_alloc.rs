//! A counting allocator proves the per-tick work (FK, Jacobians, the pair query, the rows built from it)
//! allocates nothing (SPEC §5 allocation rule).
#![allow(non_snake_case)] // frame names: world_T_base

mod common;
mod counting_alloc;

use std::hint::black_box;

use common::{Rng, model};
use hvla_safety::collision::geometry::{Capsule, OrientedBox, Plane, capsule_box, capsule_capsule, capsule_plane};
use hvla_safety::collision::{CandidateBuffer, CollisionConfig, CollisionScene, ObstacleConfig};
use hvla_safety::kinematics::{LinkId, Workcell, ZeroVariant};
use nalgebra::{Isometry3, Point3, Vector3};

#[global_allocator]
static GLOBAL: counting_alloc::CountingAllocator = counting_alloc::CountingAllocator;

use counting_alloc::allocations_in;

#[test]
fn fk_jacobians_and_the_pair_query_do_not_allocate() {
    // Start-up work allocates, and is done before counting.
    let m = model(ZeroVariant::Shifted2Deg);
    let mut config = CollisionConfig::default();
    config.obstacles.push(ObstacleConfig {
        name: "shelf".into(),
        center_m: [0.35, 0.0, 0.3],
        rpy_rad: [0.0, 0.0, 0.2],
        half_extents_m: [0.1, 0.3, 0.01],
    });
    let scene = CollisionScene::new(&config, &m).unwrap();
    let mut normals = scene.new_pair_normals();
    let mut out = Box::new(CandidateBuffer::<256>::new());
    let cell = Workcell {
        world_T_base: [Isometry3::translation(0.0, 0.3, 0.0), Isometry3::translation(0.0, -0.3, 0.0)],
        cam_T_world: Isometry3::identity(),
    };
    let mut rng = Rng::new(1);
    let configs: Vec<_> = (0..200).map(|_| [rng.joints(&m, 0.0), rng.joints(&m, 0.0)]).collect();
    let obb = OrientedBox { world_T_box: Isometry3::identity(), half_extents_m: Vector3::new(0.1, 0.2, 0.3) };
    let plane = Plane { normal: Vector3::z_axis(), offset_m: 0.0 };

    let n = allocations_in(|| {
        let mut rows = 0;
        for q in &configs {
            let frames = cell.frames(&m, q);
            black_box(frames[0].tcp_jacobian());
            black_box(frames[1].point_jacobian(LinkId::Link4, &Point3::new(0.1, 0.2, 0.3)));
            black_box(m.base_T_ee(&q[0]));
            black_box(cell.cam_T_ee(hvla_safety::kinematics::ArmSide::Right, &m.base_T_ee(&q[1])));
            scene.query(&frames, &[0.02, 0.06], &mut normals, &mut out);
            for c in out.as_slice() {
                black_box(c.distance_rate_row(&frames));
                black_box(c.params.approach_bound_m_s(c.distance_m, 0.005));
                rows += 1;
            }
            let a = Capsule::new(Point3::new(q[0][0], q[0][1], q[0][2]) * 0.1, Point3::origin(), 0.02);
            let b = Capsule::new(Point3::new(0.1, 0.1, 0.1), Point3::new(0.3, -0.1, 0.2), 0.03);
            black_box(capsule_capsule(&a, &b, None));
            black_box(capsule_plane(&a, &plane));
            black_box(capsule_box(&a, &obb, None));
        }
        assert!(rows > 1000, "the query produced candidates: {rows}");
    });
    assert_eq!(n, 0, "allocations in the per-tick path");
    // The counter works: a deliberate allocation is seen.
    assert!(allocations_in(|| drop(black_box(vec![1u8; 16]))) >= 1);
}
