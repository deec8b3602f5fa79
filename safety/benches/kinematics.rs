//! Criterion benchmarks of the per-tick kinematics: FK + TCP Jacobian per arm, a point Jacobian, and the full
//! collision pair query for two arms. Figures go in BENCHMARKS.md (safety section).
#![allow(non_snake_case)] // frame names: world_T_base

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use hvla_safety::collision::{CandidateBuffer, CollisionConfig, CollisionScene, ObstacleConfig, WorkspaceBoxConfig};
use hvla_safety::kinematics::{
    ArmModel, JOINT_COUNT, KinematicsConfig, LinkId, Workcell, ZeroVariant, bundled_urdf_path,
};
use nalgebra::{Isometry3, Point3};

/// Deterministic joint vectors inside the limits (a fixed LCG: the benchmark needs variety, not statistics).
fn configs(model: &ArmModel, n: usize) -> Vec<[f64; JOINT_COUNT]> {
    let mut s: u64 = 0x5eed;
    let mut unit = move || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let l = *model.limits();
    (0..n).map(|_| std::array::from_fn(|i| l.lower_rad[i] + unit() * (l.upper_rad[i] - l.lower_rad[i]))).collect()
}

fn busy_config() -> CollisionConfig {
    // Tight enough to matter in random poses, loose enough for the rest pose (link2 reaches x = −0.31 there).
    let tight = WorkspaceBoxConfig { enabled: true, min_m: [-0.4, -0.45, -0.05], max_m: [0.55, 0.45, 0.6] };
    CollisionConfig {
        obstacles: vec![
            ObstacleConfig {
                name: "shelf".into(),
                center_m: [0.35, 0.0, 0.35],
                rpy_rad: [0.0, 0.0, 0.3],
                half_extents_m: [0.08, 0.25, 0.01],
            },
            ObstacleConfig {
                name: "post".into(),
                center_m: [0.25, 0.45, 0.2],
                rpy_rad: [0.1, 0.2, 0.0],
                half_extents_m: [0.03, 0.03, 0.2],
            },
        ],
        workspace_left: tight,
        workspace_right: tight,
        ..CollisionConfig::default()
    }
}

fn bench(c: &mut Criterion) {
    let model = ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default())
        .expect("the project URDF asset loads");
    let qs = configs(&model, 1024);
    let world_T_base = Isometry3::translation(0.0, 0.3, 0.0);
    let cell = Workcell {
        world_T_base: [world_T_base, Isometry3::translation(0.0, -0.3, 0.0)],
        cam_T_world: Isometry3::identity(),
    };

    let mut i = 0;
    c.bench_function("fk_frames/one_arm", |b| {
        b.iter(|| {
            i = (i + 1) % qs.len();
            black_box(model.frames(black_box(&qs[i]), &world_T_base))
        })
    });
    c.bench_function("fk_plus_tcp_jacobian/one_arm", |b| {
        b.iter(|| {
            i = (i + 1) % qs.len();
            let f = model.frames(black_box(&qs[i]), &world_T_base);
            black_box(f.tcp_jacobian())
        })
    });
    let frames: Vec<_> = qs.iter().map(|q| model.frames(q, &world_T_base)).collect();
    c.bench_function("point_jacobian/link5", |b| {
        b.iter(|| {
            i = (i + 1) % frames.len();
            black_box(frames[i].point_jacobian(LinkId::Link5, black_box(&Point3::new(0.2, 0.3, 0.3))))
        })
    });

    for (name, config) in [("default", CollisionConfig::default()), ("two_obstacles_tight_workspace", busy_config())] {
        let scene = CollisionScene::new(&config, &model).expect("valid config");
        let mut normals = scene.new_pair_normals();
        let mut out = Box::new(CandidateBuffer::<256>::new());
        let pairs: Vec<_> = (0..qs.len()).map(|k| [qs[k], qs[(k * 7 + 3) % qs.len()]]).collect();
        let two_arm_frames: Vec<_> = pairs.iter().map(|q| cell.frames(&model, q)).collect();
        let mut found = 0usize;
        let mut runs = 0usize;
        c.bench_function(&format!("pair_query/two_arms/{name}/{}_pairs", scene.pair_count()), |b| {
            b.iter(|| {
                i = (i + 1) % two_arm_frames.len();
                scene.query(black_box(&two_arm_frames[i]), &[0.03, 0.05], &mut normals, &mut out);
                found += out.len();
                runs += 1;
                black_box(out.len())
            })
        });
        println!("  mean candidates per query: {:.1}", found as f64 / runs.max(1) as f64);
        c.bench_function(&format!("fk_both_arms_plus_pair_query_plus_rows/{name}"), |b| {
            b.iter(|| {
                i = (i + 1) % pairs.len();
                let frames = cell.frames(&model, black_box(&pairs[i]));
                let j = [frames[0].tcp_jacobian(), frames[1].tcp_jacobian()];
                scene.query(&frames, &[0.03, 0.05], &mut normals, &mut out);
                let mut acc = 0.0;
                for cand in out.as_slice() {
                    acc += cand.distance_rate_row(&frames)[0];
                }
                black_box((j, acc))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
