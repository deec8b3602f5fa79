use hvla_safety::collision::*;
use hvla_safety::kinematics::*;
use nalgebra::Isometry3;
#[test]
fn explore() {
    let m =
        ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::UrdfOriginal, &KinematicsConfig::default()).unwrap();
    let mut cfg = CollisionConfig::default();
    cfg.exclude.self_pairs.truncate(8);
    let scene = CollisionScene::new(&cfg, &m).unwrap();
    let wc = Workcell {
        world_T_base: [Isometry3::translation(0.0, 0.3, 0.0), Isometry3::translation(0.0, -0.3, 0.0)],
        cam_T_world: Isometry3::identity(),
    };
    let mut normals = scene.new_pair_normals();
    let q = [[0.0; 6]; 2];
    let frames = wc.frames(&m, &q);
    let posed = scene.posed_capsules(&frames, &[0.0, 0.07]);
    println!("pairs {}", scene.pair_count());
    for i in 0..scene.pair_count() {
        let c = scene.evaluate_pair(i, &frames, &posed, &mut normals);
        if c.pair.a.arm == ArmSide::Left
            && !matches!(
                c.pair.b,
                PairTarget::Body(BodyRef { arm: ArmSide::Right, .. }) | PairTarget::WorkspaceFace { .. }
            )
        {
            println!("{:?} vs {:?}: d = {:.4}", c.pair.a.body, c.pair.b, c.distance_m);
        }
    }
    // random configs: per self pair, min distance and fraction below d_safe
    let mut state = 12345u64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let lim = m.limits().clone();
    let mut stats = vec![(f64::INFINITY, 0usize); scene.pair_count()];
    let n = 20000;
    for _ in 0..n {
        let mut q = [0.0; 6];
        for j in 0..6 {
            q[j] = lim.lower_rad[j] + rnd() * (lim.upper_rad[j] - lim.lower_rad[j]);
        }
        let frames = wc.frames(&m, &[q, [0.0; 6]]);
        let posed = scene.posed_capsules(&frames, &[0.0, 0.0]);
        for i in 0..scene.pair_count() {
            let c = scene.evaluate_pair(i, &frames, &posed, &mut normals);
            if c.class == PairClass::ArmArm && matches!(c.pair.b, PairTarget::Body(BodyRef { arm: ArmSide::Left, .. }))
            {
                stats[i].0 = stats[i].0.min(c.distance_m);
                if c.distance_m < 0.03 {
                    stats[i].1 += 1;
                }
            }
        }
    }
    for (i, s) in stats.iter().enumerate() {
        if s.0.is_finite() {
            let p = scene.pairs()[i];
            println!("self {:?}-{:?}: min {:.4} frac<dsafe {:.4}", p.id.a.body, p.id.b, s.0, s.1 as f64 / n as f64);
        }
    }
}
