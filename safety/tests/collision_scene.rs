//! The collision scene: SPEC §5 classes, parameters and exclusions, config parsing, the candidate query and its
//! buffer, and the Jacobian rows the projection builds from a candidate.
#![allow(non_snake_case)] // frame names: world_T_base
// Each test changes one field of the default config, which reads best as an assignment.
#![allow(clippy::field_reassign_with_default)]

mod common;

use common::{Rng, model};
use hvla_safety::collision::{
    BodyId, BodyRef, BoxFace, Candidate, CandidateBuffer, CollisionConfig, CollisionConfigError, CollisionScene,
    ObstacleConfig, PairClass, PairTarget, PosedCapsules, WorkspaceBoxConfig,
};
use hvla_safety::kinematics::{ArmFrames, ArmModel, ArmSide, JOINT_COUNT, Workcell, ZeroVariant};
use nalgebra::{Isometry3, SVector, Vector3};

fn cell() -> Workcell {
    Workcell {
        world_T_base: [Isometry3::translation(0.0, 0.3, 0.0), Isometry3::translation(0.0, -0.3, 0.0)],
        cam_T_world: Isometry3::identity(),
    }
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

fn random_frames(rng: &mut Rng, m: &ArmModel, cell: &Workcell) -> ([[f64; JOINT_COUNT]; 2], [ArmFrames; 2]) {
    let q = [rng.joints(m, 0.0), rng.joints(m, 0.0)];
    (q, cell.frames(m, &q))
}

#[test]
fn default_classes_match_spec_section_5() {
    let c = CollisionConfig::default();
    assert_eq!((c.tcp_speed_cap_m_s, c.t_react_s, c.finger_radius_m), (0.5, 0.02, 0.008));
    let scene = CollisionScene::new(&c, &model(ZeroVariant::Shifted2Deg)).unwrap();
    // d_infl = d_safe + v²/(2 a_sep) + v t_react, v = 0.5 m/s (arm–environment) or 1.0 m/s (arm–arm).
    for (class, d_safe, v, d_infl) in [
        (PairClass::ArmArm, 0.03, 1.0, 0.55),
        (PairClass::LinkTable, 0.02, 0.5, 0.155),
        (PairClass::FingerTable, 0.005, 0.5, 0.14),
        (PairClass::Workspace, 0.0, 0.5, 0.135),
        (PairClass::Obstacle, 0.02, 0.5, 0.155),
    ] {
        let p = scene.class_params(class);
        assert_eq!((p.d_safe_m, p.a_sep_m_s2, p.v_pair_m_s), (d_safe, 1.0, v), "{class:?}");
        assert!((p.d_infl_m - d_infl).abs() < 1e-12, "{class:?}: {}", p.d_infl_m);
        // At d_infl the bound is already v_pair, so entering the zone never steps the bound (SPEC §5).
        assert!((p.approach_bound_m_s(p.d_infl_m, 0.005) - v).abs() < 1e-12);
        assert_eq!(p.approach_bound_m_s(d_safe, 0.005), 0.0);
        assert_eq!(p.approach_bound_m_s(d_safe - 0.01, 0.005), 0.0);
    }
}

#[test]
fn default_exclusions_are_applied() {
    let scene = CollisionScene::new(&busy_config(), &model(ZeroVariant::Shifted2Deg)).unwrap();
    use BodyId::*;
    let adjacent = [
        (BaseLink, Link1),
        (Link1, Link2),
        (Link2, Link3),
        (Link3, Link4),
        (Link4, Link5),
        (Link5, Link6),
        (Link6, Gripper),
    ];
    let mut fingers_on_table = 0;
    for spec in scene.pairs() {
        let a = spec.id.a;
        match spec.id.b {
            PairTarget::Body(b) => {
                assert_eq!(spec.class, PairClass::ArmArm);
                assert!(!matches!(a.body, Finger1 | Finger2) && !matches!(b.body, Finger1 | Finger2));
                assert!(!(a.body == BaseLink && b.body == BaseLink), "two fixed bodies");
                if a.arm == b.arm {
                    let pair = (a.body.min(b.body), a.body.max(b.body));
                    assert!(!adjacent.contains(&pair), "adjacent {pair:?}");
                    assert!(pair != (Link5, Gripper) && pair != (Link6, Gripper), "gripper–wrist {pair:?}");
                }
            }
            PairTarget::Table => {
                assert!(!matches!(a.body, BaseLink | Link1 | Link2 | Gripper), "{a:?} vs table");
                let finger = matches!(a.body, Finger1 | Finger2);
                fingers_on_table += usize::from(finger);
                let expected = if finger { PairClass::FingerTable } else { PairClass::LinkTable };
                assert_eq!(spec.class, expected);
            }
            PairTarget::WorkspaceFace { arm, .. } => {
                assert_eq!(spec.class, PairClass::Workspace);
                assert_eq!(arm, a.arm, "each arm has its own box");
                assert!(!matches!(a.body, BaseLink | Link1 | Finger1 | Finger2));
            }
            PairTarget::Obstacle { .. } => {
                assert_eq!(spec.class, PairClass::Obstacle);
                assert!(!matches!(a.body, BaseLink | Finger1 | Finger2));
            }
        }
    }
    assert_eq!(fingers_on_table, 4, "two fingers per arm against the table");
    // Every body of one arm against every body of the other (but the two bases).
    let inter = scene.pairs().iter().filter(|s| matches!(s.id.b, PairTarget::Body(b) if b.arm != s.id.a.arm)).count();
    assert_eq!(inter, 8 * 8 - 1);
}

#[test]
fn the_rest_pose_is_clear_of_every_checked_pair() {
    // Parking ends at q = 0 and the measured-distance check runs there: no active pair may be inside d_safe.
    for variant in [ZeroVariant::UrdfOriginal, ZeroVariant::Shifted2Deg] {
        let m = model(variant);
        let scene = CollisionScene::new(&busy_config(), &m).unwrap();
        let frames = cell().frames(&m, &[[0.0; JOINT_COUNT]; 2]);
        let mut normals = scene.new_pair_normals();
        let mut out = CandidateBuffer::<256>::new();
        for stroke in [0.0, 0.07] {
            scene.query(&frames, &[stroke, stroke], &mut normals, &mut out);
            for c in out.as_slice() {
                assert!(c.distance_m >= c.params.d_safe_m, "{variant:?} {:?}: {}", c.pair, c.distance_m);
            }
        }
    }
}

#[test]
fn config_parses_from_toml_with_defaults_and_rejects_unknown_keys() {
    #[derive(serde::Deserialize)]
    struct Root {
        collision: CollisionConfig,
    }
    let text = r#"
        [collision]
        tcp_speed_cap_m_s = 0.4

        [collision.arm_arm]
        d_safe_m = 0.04

        [collision.capsules.gripper]
        a_m = [0.0, 0.0, 0.03]
        b_m = [0.0, 0.0, 0.12]
        radius_m = 0.05

        [[collision.obstacles]]
        name = "shelf"
        center_m = [0.4, 0.0, 0.3]
        half_extents_m = [0.1, 0.3, 0.01]

        [collision.exclude]
        table = ["base_link", "link1", "link2", "gripper", "finger1"]
    "#;
    let c = toml::from_str::<Root>(text).unwrap().collision;
    let d = CollisionConfig::default();
    assert_eq!(c.tcp_speed_cap_m_s, 0.4);
    assert_eq!((c.arm_arm.d_safe_m, c.arm_arm.a_sep_m_s2), (0.04, 1.0));
    assert_eq!(c.link_table, d.link_table);
    assert_eq!(c.capsules.gripper.radius_m, 0.05);
    assert_eq!(c.capsules.link2, d.capsules.link2);
    assert_eq!(c.obstacles.len(), 1);
    assert_eq!(c.obstacles[0].rpy_rad, [0.0; 3]);
    assert_eq!(c.exclude.self_pairs, d.exclude.self_pairs);
    let scene = CollisionScene::new(&c, &model(ZeroVariant::Shifted2Deg)).unwrap();
    assert_eq!(
        scene.pairs().iter().filter(|s| s.class == PairClass::FingerTable).count(),
        2,
        "finger1 excluded on both arms"
    );

    let unknown = toml::from_str::<Root>("[collision]\ntcp_speed_cap = 0.4\n").err().unwrap().to_string();
    assert!(unknown.contains("tcp_speed_cap"), "{unknown}");
    let unknown = toml::from_str::<Root>("[collision.arm_arm]\nd_safe_m = 0.1\nd_infl_m = 1\n").err().unwrap();
    assert!(unknown.to_string().contains("d_infl_m"), "{unknown}");
    let missing = toml::from_str::<Root>("[collision.obstacle]\na_sep_m_s2 = 2.0\n").err().unwrap();
    assert!(missing.to_string().contains("d_safe_m"), "{missing}");
}

#[test]
fn bad_configs_are_refused_with_the_key_to_fix() {
    let m = model(ZeroVariant::Shifted2Deg);
    let refuse = |c: CollisionConfig| CollisionScene::new(&c, &m).unwrap_err();

    let mut c = CollisionConfig::default();
    c.capsules.link3.radius_m = -0.01;
    let e = refuse(c);
    assert!(e.to_string().contains("capsules.link3.radius_m"), "{e}");

    let mut c = CollisionConfig::default();
    c.workspace_right.min_m[2] = 2.0;
    assert_eq!(refuse(c), CollisionConfigError::EmptyWorkspace { key: "workspace_right", axis: 2 });

    let mut c = CollisionConfig::default();
    c.table.normal = [0.0; 3];
    assert_eq!(refuse(c), CollisionConfigError::ZeroTableNormal);

    let mut c = CollisionConfig::default();
    c.arm_arm.a_sep_m_s2 = 0.0;
    assert!(refuse(c).to_string().contains("arm_arm.a_sep_m_s2"));

    let mut c = busy_config();
    c.obstacles[1].half_extents_m[0] = 0.0;
    assert!(refuse(c).to_string().contains("obstacles[1].half_extents_m[0]"));

    // A URDF without fingers: finger–table pairs cannot be built, and the message says how to go on.
    let asset = std::fs::read_to_string(hvla_safety::kinematics::bundled_urdf_path()).unwrap();
    let cut = asset.find("<joint name=\"joint8\"").unwrap();
    let end = asset[cut..].find("</joint>").unwrap() + cut + "</joint>".len();
    let mut no_fingers = asset.clone();
    no_fingers.replace_range(cut..end, "");
    let m2 = ArmModel::from_urdf_str(&no_fingers, ZeroVariant::Shifted2Deg, &Default::default()).unwrap();
    let e = CollisionScene::new(&CollisionConfig::default(), &m2).unwrap_err();
    assert_eq!(e, CollisionConfigError::NoFingers);
    assert!(e.to_string().contains("collision.exclude.table"));
    let mut c = CollisionConfig::default();
    c.exclude.table.extend([BodyId::Finger1, BodyId::Finger2]);
    assert!(CollisionScene::new(&c, &m2).is_ok());
}

#[test]
fn query_returns_exactly_the_pairs_inside_their_influence_distance() {
    let m = model(ZeroVariant::Shifted2Deg);
    let cell = cell();
    let scene = CollisionScene::new(&busy_config(), &m).unwrap();
    let mut out = Box::new(CandidateBuffer::<256>::new());
    assert!(scene.pair_count() <= out.capacity(), "{}", scene.pair_count());
    let mut rng = Rng::new(0x0071_7565_7279);
    let mut seen_class = [0usize; 5];
    for _ in 0..500 {
        let (_, frames) = random_frames(&mut rng, &m, &cell);
        let stroke = [rng.range(0.0, 0.07), rng.range(0.0, 0.07)];
        // Fresh normal memories: the configurations are unrelated, so "the previous tick" means nothing here.
        let (mut normals, mut brute_normals) = (scene.new_pair_normals(), scene.new_pair_normals());
        scene.query(&frames, &stroke, &mut normals, &mut out);
        assert!(!out.overflowed());
        let posed = scene.posed_capsules(&frames, &stroke);
        let mut expected = Vec::new();
        for i in 0..scene.pair_count() {
            let c = scene.evaluate_pair(i, &frames, &posed, &mut brute_normals);
            if c.distance_m < c.params.d_infl_m {
                expected.push(c);
            }
        }
        assert_eq!(out.as_slice(), &expected[..]);
        assert_eq!(out.found(), expected.len());
        for c in out.as_slice() {
            seen_class[c.class.index()] += 1;
            let spec = scene.pairs()[usize::from(c.pair_index)];
            assert_eq!((spec.id, spec.class), (c.pair, c.class));
            assert_eq!(c.link_a.arm, c.pair.a.arm);
            assert_eq!(c.link_a.link, c.pair.a.body.link());
            match c.pair.b {
                PairTarget::Body(b) => assert_eq!(c.link_b.map(|l| (l.arm, l.link)), Some((b.arm, b.body.link()))),
                _ => assert_eq!(c.link_b, None),
            }
            assert!((c.normal_world.norm() - 1.0).abs() < 1e-12);
        }
    }
    assert!(seen_class.iter().all(|&n| n > 0), "every class appears: {seen_class:?}");
}

#[test]
fn a_full_buffer_keeps_the_closest_and_counts_the_rest() {
    let m = model(ZeroVariant::Shifted2Deg);
    let scene = CollisionScene::new(&busy_config(), &m).unwrap();
    let mut normals = scene.new_pair_normals();
    let mut rng = Rng::new(99);
    let (_, frames) = random_frames(&mut rng, &m, &cell());
    let mut all = CandidateBuffer::<256>::new();
    scene.query(&frames, &[0.0, 0.0], &mut normals, &mut all);
    let mut small = CandidateBuffer::<8>::new();
    scene.query(&frames, &[0.0, 0.0], &mut normals, &mut small);
    assert!(all.len() > 8);
    assert!(small.overflowed());
    assert_eq!((small.found(), small.len(), small.dropped()), (all.len(), 8, all.len() - 8));
    let mut d_all: Vec<f64> = all.as_slice().iter().map(|c| c.distance_m).collect();
    let mut d_small: Vec<f64> = small.as_slice().iter().map(|c| c.distance_m).collect();
    d_all.sort_by(f64::total_cmp);
    d_small.sort_by(f64::total_cmp);
    assert_eq!(d_small, d_all[..8]);
}

fn distance_of(
    scene: &CollisionScene,
    m: &ArmModel,
    q: &[[f64; JOINT_COUNT]; 2],
    stroke: &[f64; 2],
    pair_index: usize,
) -> Candidate {
    let frames = cell().frames(m, q);
    let posed = scene.posed_capsules(&frames, stroke);
    scene.evaluate_pair(pair_index, &frames, &posed, &mut scene.new_pair_normals())
}

#[test]
fn distance_rate_row_predicts_how_d_changes() {
    // ḋ = nᵀ(J_a − J_b)·q̇ is what the projection's collision rows constrain; check it against d(q ± h q̇).
    let m = model(ZeroVariant::Shifted2Deg);
    let scene = CollisionScene::new(&busy_config(), &m).unwrap();
    let mut normals = scene.new_pair_normals();
    let mut out = CandidateBuffer::<256>::new();
    let mut rng = Rng::new(0x726f_7773);
    let h = 1e-7;
    let (mut checked, mut kinks) = (0, 0);
    for _ in 0..100 {
        let (q, frames) = random_frames(&mut rng, &m, &cell());
        let stroke = [0.03, 0.05];
        let qdot: SVector<f64, 12> = SVector::from_fn(|_, _| rng.range(-1.0, 1.0));
        scene.query(&frames, &stroke, &mut normals, &mut out);
        let step = |s: f64| -> [[f64; JOINT_COUNT]; 2] {
            std::array::from_fn(|a| std::array::from_fn(|j| q[a][j] + s * qdot[6 * a + j]))
        };
        for c in out.as_slice() {
            if (c.p_a_world - c.p_b_world).norm() < 1e-9 {
                // Overlapping cores: d sits at −r (not differentiable), while the row still says how fast the
                // witness leaves along n, which is what the projection needs there.
                continue;
            }
            let row = c.distance_rate_row(&frames);
            let predicted = (row * qdot)[0];
            let i = usize::from(c.pair_index);
            let plus = distance_of(&scene, &m, &step(h), &stroke, i).distance_m;
            let minus = distance_of(&scene, &m, &step(-h), &stroke, i).distance_m;
            let fd = (plus - minus) / (2.0 * h);
            // Where the closest feature switches inside ±h the two one-sided slopes differ: d is not
            // differentiable there, and either slope is a valid answer.
            let fwd = (plus - c.distance_m) / h;
            let bwd = (c.distance_m - minus) / h;
            if (fwd - bwd).abs() > 1e-4 {
                kinks += 1;
                continue;
            }
            checked += 1;
            assert!((predicted - fd).abs() < 1e-5 * (1.0 + fd.abs()), "{:?}: {predicted} vs {fd}", c.pair);
        }
    }
    assert!(checked > 1000 && kinks * 100 < checked, "{checked} checked, {kinks} kinks");
}

#[test]
fn workspace_faces_point_inward_and_go_negative_outside() {
    let m = model(ZeroVariant::Shifted2Deg);
    let mut c = CollisionConfig::default();
    c.workspace_left = WorkspaceBoxConfig { enabled: true, min_m: [-0.2, -0.3, -0.1], max_m: [0.3, 0.3, 0.8] };
    let scene = CollisionScene::new(&c, &m).unwrap();
    // Left base rotated 90° about z: its +x (where the arm reaches) is the world's +y.
    let mut cell = cell();
    cell.world_T_base[0] = Isometry3::new(Vector3::new(0.0, 0.3, 0.0), Vector3::z() * std::f64::consts::FRAC_PI_2);
    // Arm stretched forward: the gripper is beyond max x = 0.3 in the base frame.
    let q = [[0.0, 1.57, -1.57, 0.0, 0.0, 0.0], [0.0; 6]];
    let frames = cell.frames(&m, &q);
    let mut out = CandidateBuffer::<256>::new();
    scene.query(&frames, &[0.0, 0.0], &mut scene.new_pair_normals(), &mut out);
    let gripper_max_x = out
        .as_slice()
        .iter()
        .find(|c| {
            c.pair.a == BodyRef { arm: ArmSide::Left, body: BodyId::Gripper }
                && c.pair.b == PairTarget::WorkspaceFace { arm: ArmSide::Left, face: BoxFace::MaxX }
        })
        .expect("the gripper is outside the max-x face");
    assert!(gripper_max_x.distance_m < 0.0, "{}", gripper_max_x.distance_m);
    assert!((gripper_max_x.normal_world - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    // d = n·(p_a − p_b) − r with the inward normal.
    let signed = gripper_max_x.normal_world.dot(&(gripper_max_x.p_a_world - gripper_max_x.p_b_world));
    let r = c.capsules.gripper.radius_m;
    assert!((signed - r - gripper_max_x.distance_m).abs() < 1e-12);
}

#[test]
fn fingers_meet_the_table_where_the_stroke_puts_them() {
    let m = model(ZeroVariant::Shifted2Deg);
    let q = [[0.3, 1.2, -1.0, 0.2, 1.0, 0.4], [0.0; 6]];
    let frames = cell().frames(&m, &q);
    let probe = CollisionScene::new(&CollisionConfig::default(), &m).unwrap();
    let posed = |stroke| probe.posed_capsules(&frames, &[stroke, 0.0]);
    let (closed, open) = (posed(0.0), posed(0.07));
    let f = |p: &PosedCapsules, b| *p.get(BodyRef { arm: ArmSide::Left, body: b });
    let gap =
        |p: &PosedCapsules| (f(p, BodyId::Finger1).segment.at(0.5) - f(p, BodyId::Finger2).segment.at(0.5)).norm();
    // Closed: the finger axes are 2 × 9 mm apart; open: 70 mm more (URDF: each finger travels stroke/2).
    assert!((gap(&closed) - 0.018).abs() < 1e-6, "{}", gap(&closed));
    assert!((gap(&open) - 0.088).abs() < 1e-6, "{}", gap(&open));

    // Put the table 3 cm below the lowest point of the open fingers.
    let lowest = [BodyId::Finger1, BodyId::Finger2]
        .iter()
        .flat_map(|&b| [f(&open, b).segment.a.z, f(&open, b).segment.b.z])
        .fold(f64::INFINITY, f64::min);
    let mut c = CollisionConfig::default();
    c.table.height_m = lowest - 0.008 - 0.03;
    let scene = CollisionScene::new(&c, &m).unwrap();
    let mut out = CandidateBuffer::<256>::new();
    scene.query(&frames, &[0.07, 0.0], &mut scene.new_pair_normals(), &mut out);
    let finger = out
        .as_slice()
        .iter()
        .filter(|c| c.class == PairClass::FingerTable && c.pair.a.arm == ArmSide::Left)
        .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m))
        .copied()
        .expect("the fingertips are within d_infl of the table");
    assert!((finger.distance_m - 0.03).abs() < 1e-12, "{}", finger.distance_m);
    assert_eq!(finger.normal_world, Vector3::z());
    assert!((finger.p_b_world.z - c.table.height_m).abs() < 1e-15);
    assert_eq!(finger.link_a.link, hvla_safety::kinematics::LinkId::Link6);
    // Closed, the same finger sits elsewhere: the stroke moves the witness.
    scene.query(&frames, &[0.0, 0.0], &mut scene.new_pair_normals(), &mut out);
    let closed_d = out.as_slice().iter().find(|c| c.pair == finger.pair).map_or(f64::INFINITY, |c| c.distance_m);
    assert!((closed_d - finger.distance_m).abs() > 1e-4, "{closed_d}");
}

#[test]
fn coincident_witnesses_keep_the_previous_ticks_normal() {
    // Two scenes with the same pair table: an obstacle clear of the gripper, then the same obstacle moved onto it.
    let m = model(ZeroVariant::Shifted2Deg);
    let q = [[0.0, 1.2, -1.0, 0.0, 1.22, 0.0], [0.0; 6]];
    let frames = cell().frames(&m, &q);
    let gripper_axis_mid = |scene: &CollisionScene| {
        scene
            .posed_capsules(&frames, &[0.0, 0.0])
            .get(BodyRef { arm: ArmSide::Left, body: BodyId::Gripper })
            .segment
            .at(0.5)
    };
    let mut clear = CollisionConfig::default();
    let probe = CollisionScene::new(&clear, &m).unwrap();
    let mid = gripper_axis_mid(&probe);
    let obstacle = |dx: f64| ObstacleConfig {
        name: "box".into(),
        center_m: [mid.x + dx, mid.y, mid.z],
        rpy_rad: [0.0; 3],
        half_extents_m: [0.01, 0.01, 0.01],
    };
    clear.obstacles = vec![obstacle(0.1)];
    let mut engulfing = clear.clone();
    engulfing.obstacles = vec![obstacle(0.0)];
    let (a, b) = (CollisionScene::new(&clear, &m).unwrap(), CollisionScene::new(&engulfing, &m).unwrap());
    assert_eq!(a.pairs(), b.pairs());
    let index = a
        .pairs()
        .iter()
        .position(|s| {
            s.id.a == BodyRef { arm: ArmSide::Left, body: BodyId::Gripper }
                && s.id.b == PairTarget::Obstacle { index: 0 }
        })
        .unwrap();
    let mut normals = a.new_pair_normals();
    let before = a.evaluate_pair(index, &frames, &a.posed_capsules(&frames, &[0.0, 0.0]), &mut normals);
    assert!(before.normal_world.x < -0.9, "the box is on the gripper's +x side: {:?}", before.normal_world);
    let inside = b.evaluate_pair(index, &frames, &b.posed_capsules(&frames, &[0.0, 0.0]), &mut normals);
    assert!((inside.p_a_world - inside.p_b_world).norm() < 1e-9);
    assert_eq!(inside.normal_world, before.normal_world);
    assert!((inside.distance_m + engulfing.capsules.gripper.radius_m).abs() < 1e-12);
    assert_eq!(normals.get(index), Some(before.normal_world));
}
