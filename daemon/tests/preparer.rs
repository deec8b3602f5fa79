//! The daemon's chunk preparer: FK of known joint paths comes back through IK, the seed is the observation's joint state, IK and `joint_abs` rejections name arm, step and numbers, hard limits set through the handle apply, and the preparer in the policy runner with the demo backend hands off a chunk that is finite, inside the limits and on its targets.
#![allow(non_snake_case)] // frame names: base_T_ee, cam_T_base

use std::sync::{Arc, Mutex};
use std::time::Duration;

use hvla_daemon::preparer::{IkChunkPreparer, PreparerError, PreparerHandle};
use hvla_drivers::time::{Clock, MonoTime, SimClock};
use hvla_policy::action::{CameraExtrinsics, arm_u_from_base, dual, pose_from_arm_u};
use hvla_policy::backends::demo::{BusKind, DemoBackend, DemoConfig};
use hvla_policy::chunk::{ActionSpace, Chunk, PolicyBackend};
use hvla_policy::frames::{ObservationError, ObservationSource};
use hvla_policy::observation::{CameraFrame, CameraId, JointState, Observation};
use hvla_policy::prepare::{
    BasePoseTargets, ChunkPreparer, ChunkTargets, JointTargets, JointWaypoints, PrepareRejection, PrepareRequest,
    ValidationLimits, chunk_targets, validate_chunk,
};
use hvla_policy::runner::{MonoClock, RunnerConfig, spawn_runner};
use hvla_policy::{Arm, ArmJoints, CHUNK_STEPS};
use hvla_safety::ik::IkConfig;
use hvla_safety::kinematics::{ArmModel, ArmSide, JointLimits, KinematicsConfig, ZeroVariant, bundled_urdf_path};

const ACTION_HZ: f64 = 30.0;
/// A well-conditioned pose away from every limit.
const HOLD_RAD: ArmJoints = [0.0, 1.0, -1.0, 0.0, 0.6, 0.0];

fn model() -> ArmModel {
    ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default())
        .expect("the project URDF asset loads")
}

fn models() -> [ArmModel; 2] {
    let m = model();
    [m.clone(), m]
}

fn preparer() -> (IkChunkPreparer, PreparerHandle, [ArmModel; 2]) {
    let models = models();
    let limits = [*models[0].limits(), *models[1].limits()];
    let p = IkChunkPreparer::new(IkConfig::default(), models.clone(), limits, ACTION_HZ).expect("defaults are valid");
    let h = p.handle();
    (p, h, models)
}

/// A joint path: `seed + (j + 1)·rate/action_hz` per joint, steps 1…16.
fn ramp(seed: ArmJoints, rate_rad_s: [f64; 6]) -> [ArmJoints; CHUNK_STEPS] {
    std::array::from_fn(|j| std::array::from_fn(|i| seed[i] + rate_rad_s[i] * (j + 1) as f64 / ACTION_HZ))
}

fn pose_targets(models: &[ArmModel; 2], paths: &[[ArmJoints; CHUNK_STEPS]; 2]) -> BasePoseTargets {
    BasePoseTargets {
        base_T_ee: [paths[0].map(|q| models[0].base_T_ee(&q)), paths[1].map(|q| models[1].base_T_ee(&q))],
        gripper: [[1.0; CHUNK_STEPS]; 2],
    }
}

fn observation(models: &[ArmModel; 2], q: [ArmJoints; 2], t_obs_ns: u64) -> Observation {
    let frame = CameraFrame::new(CameraId::High, t_obs_ns, 4, 3, Arc::from(vec![128u8; 36])).expect("4×3×3 bytes");
    Observation {
        obs_id: 7,
        t_obs_ns,
        cam_high: frame,
        wrist: [None, None],
        wrist_mask: [false, false],
        state_cam: [0.0; 14],
        joints: JointState { q_rad: q, qd_rad_s: [[0.0; 6]; 2], gripper_stroke_m: [0.07; 2] },
        base_T_ee: [models[0].base_T_ee(&q[0]), models[1].base_T_ee(&q[1])],
        prompt: Arc::from("test"),
    }
}

fn chunk(observation: &Observation, action_space: ActionSpace) -> Chunk {
    Chunk {
        obs_id: observation.obs_id,
        t_obs_ns: observation.t_obs_ns,
        anchor_u: observation.state_cam,
        joints_at_obs: observation.joints,
        key_action: None,
        action_space,
        actions: [[0.0; 14]; CHUNK_STEPS],
        action_hz: ACTION_HZ,
    }
}

fn prepare(
    p: &mut IkChunkPreparer,
    observation: &Observation,
    targets: ChunkTargets,
) -> Result<JointWaypoints, PrepareRejection> {
    let space = match targets {
        ChunkTargets::BasePoses(_) => ActionSpace::CamDelta,
        ChunkTargets::Joints(_) => ActionSpace::JointAbs,
    };
    let c = chunk(observation, space);
    p.prepare(&PrepareRequest { chunk: &c, observation, targets: &targets })
}

/// The largest TCP position and rotation error of the waypoints against the targets, over both arms.
fn max_pose_error(models: &[ArmModel; 2], w: &JointWaypoints, targets: &BasePoseTargets) -> (f64, f64) {
    let (mut e_m, mut e_rad) = (0.0f64, 0.0f64);
    for a in 0..2 {
        for j in 0..CHUNK_STEPS {
            let got = models[a].base_T_ee(&w.q_rad[a][j]);
            let want = &targets.base_T_ee[a][j];
            e_m = e_m.max((got.translation.vector - want.translation.vector).norm());
            e_rad = e_rad.max(got.rotation.angle_to(&want.rotation));
        }
    }
    (e_m, e_rad)
}

fn max_joint_error(a: &[ArmJoints; CHUNK_STEPS], b: &[ArmJoints; CHUNK_STEPS]) -> f64 {
    a.iter().zip(b).flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs())).fold(0.0, f64::max)
}

/// σ_min of the TCP Jacobian with its angular rows weighted by w_rot = 0.1 (the IK's damping criterion).
fn weighted_sigma_min(m: &ArmModel, q: &ArmJoints) -> f64 {
    let frames = m.frames(q, &pose_from_arm_u(&[0.0; 7]));
    let mut j = frames.tcp_jacobian();
    for r in 3..6 {
        for c in 0..6 {
            j[(r, c)] *= 0.1;
        }
    }
    j.singular_values().min()
}

#[test]
fn fk_of_known_joint_paths_comes_back_within_tolerance() {
    let (mut p, handle, models) = preparer();
    let seeds = [[0.2, 1.2, -1.0, 0.3, 1.2, 0.4], [-0.3, 1.3, -1.1, -0.2, 1.1, -0.5]];
    let paths = [ramp(seeds[0], [0.4, -0.3, 0.3, 0.5, -0.2, 0.6]), ramp(seeds[1], [-0.2, 0.4, -0.3, 0.3, -0.3, -0.4])];
    for a in 0..2 {
        let sigma = paths[a].iter().map(|q| weighted_sigma_min(&models[a], q)).fold(f64::INFINITY, f64::min);
        let sigma0 = IkConfig::default().ik_sigma_threshold;
        assert!(sigma > sigma0, "arm {a}'s path is never damped (σ_min {sigma}), so IK converges fully");
    }
    let targets = pose_targets(&models, &paths);
    let obs = observation(&models, seeds, 1_000_000_000);
    let w = prepare(&mut p, &obs, ChunkTargets::BasePoses(targets)).expect("smooth reachable paths are prepared");
    let (e_m, e_rad) = max_pose_error(&models, &w, &targets);
    let e_q = max_joint_error(&w.q_rad[0], &paths[0]).max(max_joint_error(&w.q_rad[1], &paths[1]));
    println!("round trip: {e_m:.2e} m, {e_rad:.2e} rad; joints within {e_q:.2e} rad");
    assert!(e_m < 1e-6 && e_rad < 1e-6, "FK of the waypoints is on the targets: {e_m} m, {e_rad} rad");
    // Far from singularities and limits the solution near the seed is the path itself.
    for a in 0..2 {
        assert!(max_joint_error(&w.q_rad[a], &paths[a]) < 1e-5, "arm {a} follows the known path");
    }
    assert_eq!(w.near_singular, [false, false]);
    let c = handle.counters();
    assert_eq!((c.ik.chunks, c.ik.prepared, c.near_singular_chunks()), (1, 1, 0));
}

#[test]
fn waypoint_1_is_seeded_with_the_observations_joint_state() {
    // Two wrist configurations with (nearly) one TCP pose: A, and B = A flipped (q4 − π, −q5, q6 − π). The
    // targets are FK(A), held; which branch comes out is decided only by the seed, and the seed must be the
    // observation's joint state, not whatever else the request carries.
    let (mut p, _, models) = preparer();
    let a: ArmJoints = [0.2, 1.2, -1.0, 1.5, 0.6, 1.2];
    let pi = std::f64::consts::PI;
    let b: ArmJoints = [0.2, 1.2, -1.0, 1.5 - pi, -0.6, 1.2 - pi];
    let (fa, fb) = (models[0].base_T_ee(&a), models[0].base_T_ee(&b));
    let apart_m = (fa.translation.vector - fb.translation.vector).norm();
    assert!(apart_m < 1e-3 && fa.rotation.angle_to(&fb.rotation) < 1e-3, "A and B are one pose: {apart_m} m");
    let targets = pose_targets(&models, &[[a; CHUNK_STEPS], [HOLD_RAD; CHUNK_STEPS]]);

    for (seed, name) in [(a, "A"), (b, "B")] {
        let obs = observation(&models, [seed, HOLD_RAD], 1_000_000_000);
        // The chunk's own copy of the joints points at the other branch: it must not be used.
        let mut c = chunk(&obs, ActionSpace::CamDelta);
        c.joints_at_obs.q_rad[0] = if name == "A" { b } else { a };
        let t = ChunkTargets::BasePoses(targets);
        let w = p.prepare(&PrepareRequest { chunk: &c, observation: &obs, targets: &t }).expect("on the pose");
        let from_seed = max_joint_error(&w.q_rad[0], &[seed; CHUNK_STEPS]);
        assert!(from_seed < 0.01, "seeded with {name}, the waypoints stay on {name}'s branch: {from_seed} rad");
    }
}

#[test]
fn an_unreachable_target_is_ik_unreachable_naming_arm_and_step() {
    let (mut p, handle, models) = preparer();
    let path = ramp(HOLD_RAD, [0.2, 0.1, -0.1, 0.1, 0.1, 0.1]);
    let mut targets = pose_targets(&models, &[[HOLD_RAD; CHUNK_STEPS], path]);
    // Step 5 of the right arm: 0.6 m further out along the base x axis, far past the arm's reach.
    targets.base_T_ee[1][4] = pose_from_arm_u(&[0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]) * targets.base_T_ee[1][4];
    let obs = observation(&models, [HOLD_RAD, HOLD_RAD], 1_000_000_000);
    let err = prepare(&mut p, &obs, ChunkTargets::BasePoses(targets)).expect_err("out of reach");
    println!("{err}");
    let PrepareRejection::IkUnreachable { arm, step, residual_m, .. } = err else {
        panic!("expected ik_unreachable, got {err:?}");
    };
    assert_eq!((err.reason(), arm, step), ("ik_unreachable", Arm::Right, 5));
    assert!(residual_m > 0.1, "the miss is in the numbers: {residual_m} m");
    assert!(err.to_string().contains("right arm step 5"), "{err}");
    let c = handle.counters();
    assert_eq!((c.ik.chunks, c.ik.ik_unreachable, c.ik.prepared), (1, 1, 0));
}

#[test]
fn a_joint_space_jump_is_ik_branch_jump_with_its_numbers() {
    // q5 = 0.8: undamped (σ_min just above σ_0). q4 +0.1 and q6 −0.1 rad per step move the TCP little but
    // need 3 rad/s: the IK finds exactly that and the jump check refuses step 1 (limit 1.5 · 1.5 / 30 rad).
    let (mut p, handle, models) = preparer();
    let seed = [0.0, 1.2, -1.0, 0.0, 0.8, 0.0];
    assert!(weighted_sigma_min(&models[0], &seed) > 0.02, "undamped here");
    let path = ramp(seed, [0.0, 0.0, 0.0, 3.0, 0.0, -3.0]);
    let targets = pose_targets(&models, &[path, [HOLD_RAD; CHUNK_STEPS]]);
    let obs = observation(&models, [seed, HOLD_RAD], 1_000_000_000);
    let err = prepare(&mut p, &obs, ChunkTargets::BasePoses(targets)).expect_err("3 rad/s is a jump");
    println!("{err}");
    let PrepareRejection::IkBranchJump { arm, step, jump_rad, limit_rad } = err else {
        panic!("expected ik_branch_jump, got {err:?}");
    };
    assert_eq!((err.reason(), arm, step), ("ik_branch_jump", Arm::Left, 1));
    assert!((jump_rad - 0.1).abs() < 1e-6, "{jump_rad}");
    assert!((limit_rad - 1.5 * 1.5 / ACTION_HZ).abs() < 1e-12, "{limit_rad}");
    assert!((p.jump_limit_rad() - limit_rad).abs() < 1e-15);
    assert_eq!(handle.counters().ik.ik_branch_jump, 1);
}

#[test]
fn damping_near_a_singularity_is_flagged_and_counted() {
    // The left wrist close to straight (q5 = 0.3): the IK damps while holding the pose; the right one is
    // well conditioned (q5 = 1.2).
    let (mut p, handle, models) = preparer();
    let left = [0.0, 1.2, -1.0, 0.0, 0.3, 0.0];
    let right = [0.0, 1.2, -1.0, 0.0, 1.2, 0.0];
    assert!(weighted_sigma_min(&models[0], &left) < 0.02 && weighted_sigma_min(&models[1], &right) > 0.02);
    let targets = pose_targets(&models, &[[left; CHUNK_STEPS], [right; CHUNK_STEPS]]);
    let obs = observation(&models, [left, right], 1_000_000_000);
    let w = prepare(&mut p, &obs, ChunkTargets::BasePoses(targets)).expect("holding still is prepared");
    assert_eq!(w.near_singular, [true, false]);
    assert_eq!(handle.counters().near_singular_chunks(), 1);
}

#[test]
fn bad_input_is_chunk_invalid_with_the_iks_words() {
    let (mut p, handle, models) = preparer();
    let mut targets = pose_targets(&models, &[[HOLD_RAD; CHUNK_STEPS], [HOLD_RAD; CHUNK_STEPS]]);
    targets.base_T_ee[0][2].translation.vector.x = f64::NAN;
    let obs = observation(&models, [HOLD_RAD, HOLD_RAD], 1_000_000_000);
    let err = prepare(&mut p, &obs, ChunkTargets::BasePoses(targets)).expect_err("NaN target");
    let PrepareRejection::ChunkInvalid { detail } = &err else { panic!("expected chunk_invalid, got {err:?}") };
    assert_eq!(err.reason(), "chunk_invalid");
    assert!(detail.contains("left arm step 3") && !detail.starts_with("chunk_invalid"), "{detail}");

    // A chunk for another rate than the preparer's: a wiring mistake, refused before IK.
    let targets = pose_targets(&models, &[[HOLD_RAD; CHUNK_STEPS], [HOLD_RAD; CHUNK_STEPS]]);
    let mut c = chunk(&obs, ActionSpace::CamDelta);
    c.action_hz = 15.0;
    let t = ChunkTargets::BasePoses(targets);
    let err = p.prepare(&PrepareRequest { chunk: &c, observation: &obs, targets: &t }).expect_err("15 Hz");
    assert!(err.reason() == "chunk_invalid" && err.to_string().contains("15 Hz"), "{err}");
    let c = handle.counters();
    assert_eq!((c.ik.invalid_input, c.rate_mismatch, c.ik.chunks), (1, 1, 1));
}

fn joint_targets(paths: [[ArmJoints; CHUNK_STEPS]; 2]) -> ChunkTargets {
    ChunkTargets::Joints(JointTargets { q_rad: paths, gripper: [[1.0; CHUNK_STEPS]; 2] })
}

#[test]
fn joint_abs_chunks_are_checked_for_finiteness_limits_and_jumps() {
    let (mut p, handle, models) = preparer();
    let obs = observation(&models, [HOLD_RAD, HOLD_RAD], 1_000_000_000);
    let good = [ramp(HOLD_RAD, [0.5, -0.5, 0.5, 1.0, -1.0, 1.0]), ramp(HOLD_RAD, [-0.5, 0.5, -0.5, -1.0, 1.0, -1.0])];
    let w = prepare(&mut p, &obs, joint_targets(good)).expect("a slow joint path inside the limits");
    assert_eq!(w.q_rad, good, "joint_abs waypoints are passed on unchanged");
    assert_eq!(w.near_singular, [false, false]);

    // Beyond a hard limit: the right arm's seed 0.02 rad inside J5's upper limit, +0.015 rad per step, so
    // step 2 is over. Named with arm, step and joint.
    let j5_max = models[1].limits().upper_rad[4];
    let mut seed_r = HOLD_RAD;
    seed_r[4] = j5_max - 0.02;
    let obs_near = observation(&models, [HOLD_RAD, seed_r], 1_000_000_000);
    let path_r = ramp(seed_r, [0.0, 0.0, 0.0, 0.0, 0.45, 0.0]);
    let err = prepare(&mut p, &obs_near, joint_targets([good[0], path_r])).expect_err("past J5's limit");
    println!("{err}");
    let PrepareRejection::ChunkInvalid { detail } = &err else { panic!("expected chunk_invalid, got {err:?}") };
    assert_eq!(err.reason(), "chunk_invalid");
    assert!(detail.contains("right arm step 2 J5") && detail.contains("hard limits"), "{detail}");

    // A jump: step 1 against the joint state at t_obs, then a later step against its predecessor.
    let mut jump = good;
    jump[0][0][1] = HOLD_RAD[1] + 0.08;
    let err = prepare(&mut p, &obs, joint_targets(jump)).expect_err("0.08 rad from the seed");
    let PrepareRejection::IkBranchJump { arm, step, jump_rad, limit_rad } = err else {
        panic!("expected ik_branch_jump, got {err:?}");
    };
    assert_eq!((arm, step), (Arm::Left, 1));
    assert!((jump_rad - 0.08).abs() < 1e-12 && (limit_rad - 1.5 * 1.5 / ACTION_HZ).abs() < 1e-12, "{err:?}");
    let mut jump = good;
    for q in jump[1].iter_mut().skip(10) {
        q[0] += 0.1;
    }
    let err = prepare(&mut p, &obs, joint_targets(jump)).expect_err("a 0.1 rad step at step 11");
    println!("{err}");
    assert!(matches!(err, PrepareRejection::IkBranchJump { arm: Arm::Right, step: 11, .. }), "{err:?}");
    assert_eq!(err.reason(), "ik_branch_jump");

    // Not finite.
    let mut nan = good;
    nan[0][5][2] = f64::INFINITY;
    let err = prepare(&mut p, &obs, joint_targets(nan)).expect_err("inf");
    let PrepareRejection::ChunkInvalid { detail } = &err else { panic!("expected chunk_invalid, got {err:?}") };
    assert!(detail.contains("left arm step 6 J3"), "{detail}");

    let c = handle.counters();
    assert_eq!(
        (c.joint_chunks, c.joint_prepared, c.joint_out_of_limits, c.joint_branch_jump, c.joint_non_finite),
        (5, 1, 1, 2, 1)
    );
    assert_eq!(c.ik.chunks, 0, "joint_abs chunks never reach the IK");
}

#[test]
fn hard_limits_set_through_the_handle_apply_to_the_next_chunk_and_bad_ones_are_refused() {
    let (mut p, handle, models) = preparer();
    let asset = *models[0].limits();
    // A left-arm path that moves J1 from 0.4 rad at 0.04 rad per step (J1 = 0.48 at step 2): fine with the
    // asset's limits, as joints and as poses.
    let seed = [0.4, 1.2, -1.0, 0.0, 1.2, 0.0];
    let obs = observation(&models, [seed, HOLD_RAD], 1_000_000_000);
    let path = ramp(seed, [1.2, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let joints = joint_targets([path, [HOLD_RAD; CHUNK_STEPS]]);
    let poses = ChunkTargets::BasePoses(pose_targets(&models, &[path, [HOLD_RAD; CHUNK_STEPS]]));
    prepare(&mut p, &obs, joints).expect("joint_abs inside the asset's limits");
    prepare(&mut p, &obs, poses).expect("poses inside the asset's limits");

    // The left arm's firmware limits turn out narrower on J1: [−2.0, 0.45] rad.
    let mut pairs: [(f64, f64); 6] = std::array::from_fn(|j| (asset.lower_rad[j], asset.upper_rad[j]));
    pairs[0] = (-2.0, 0.45);
    handle.set_arm_hard_limits_rad(ArmSide::Left, &pairs).expect("inside the asset");
    assert_eq!(handle.hard_limits()[0].upper_rad[0], 0.45);
    assert_eq!(handle.hard_limits()[0].velocity_rad_s, asset.velocity_rad_s, "velocity limits stay the model's");
    assert_eq!(handle.hard_limits()[1], *models[1].limits(), "the right arm is untouched");

    // The same chunks now: joint_abs is past the limit at step 2; IK cannot take J1 past q_max − m = 0.40 rad
    // and cannot make up for it without leaving the tolerance or jumping.
    let err = prepare(&mut p, &obs, joints).expect_err("past 0.45");
    assert!(err.to_string().contains("left arm step 2 J1"), "{err}");
    let err = prepare(&mut p, &obs, poses).expect_err("J1 stops at 0.40");
    println!("{err}");
    assert!(
        matches!(
            err,
            PrepareRejection::IkUnreachable { arm: Arm::Left, .. }
                | PrepareRejection::IkBranchJump { arm: Arm::Left, .. }
        ),
        "{err:?}"
    );

    // Refused: inverted, no room inside the margin, wider than the URDF. Nothing changes on a refusal.
    let before = handle.hard_limits();
    let mut bad = pairs;
    bad[2] = (0.0, -1.0);
    let e = handle.set_arm_hard_limits_rad(ArmSide::Left, &bad).expect_err("inverted");
    assert!(matches!(e, PreparerError::BadHardLimits { arm: ArmSide::Left, joint: 2, .. }), "{e:?}");
    assert!(e.to_string().contains("left arm J3"), "{e}");
    bad[2] = (-1.0, -0.95);
    assert!(matches!(handle.set_arm_hard_limits_rad(ArmSide::Left, &bad), Err(PreparerError::BadHardLimits { .. })));
    let mut wide: [JointLimits; 2] = [asset, asset];
    wide[1].upper_rad[3] += 0.1;
    let e = handle.set_hard_limits(wide).expect_err("wider than the asset");
    assert!(matches!(e, PreparerError::WiderThanAsset { arm: ArmSide::Right, joint: 3, bound: "upper", .. }), "{e:?}");
    assert!(e.to_string().contains("firmware ∩ asset"), "{e}");
    assert_eq!(handle.hard_limits(), before);

    // A bad rate or IK setting is refused at construction, by name.
    let limits = [asset, asset];
    let e = IkChunkPreparer::new(IkConfig::default(), models.clone(), limits, 0.0).expect_err("0 Hz");
    assert!(matches!(e, PreparerError::BadActionHz { .. }), "{e:?}");
    let config = IkConfig { iterations: 0, ..IkConfig::default() };
    let e = IkChunkPreparer::new(config, models, limits, ACTION_HZ).expect_err("0 iterations");
    assert!(e.to_string().contains("ik.iterations"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// In the runner, with the demo backend.

/// The runner's clock on the simulated clock.
struct SimMono(Arc<SimClock>);

impl MonoClock for SimMono {
    fn now_ns(&self) -> u64 {
        self.0.now().as_nanos()
    }
}

/// Observations of two arms standing at known joints: FK for `base_T_ee`, the camera-frame state from the
/// extrinsics. Remembers the last one so the test can replay the backend on it.
struct StandingArms {
    models: [ArmModel; 2],
    extrinsics: CameraExtrinsics,
    q: [ArmJoints; 2],
    next_id: u64,
    last: Arc<Mutex<Option<Observation>>>,
}

impl ObservationSource for StandingArms {
    fn observe(&mut self, now_ns: u64) -> Result<Observation, ObservationError> {
        self.next_id += 1;
        let mut obs = observation(&self.models, self.q, now_ns);
        obs.obs_id = self.next_id;
        let cam_T_base = self.extrinsics.cam_T_base_both();
        obs.state_cam = dual(
            &arm_u_from_base(&cam_T_base[0], &obs.base_T_ee[0], 1.0),
            &arm_u_from_base(&cam_T_base[1], &obs.base_T_ee[1], 1.0),
        );
        if let Ok(mut slot) = self.last.lock() {
            *slot = Some(obs.clone());
        }
        Ok(obs)
    }
}

/// A camera 1 m above the table looking straight down (OpenCV axes: image y = world −y, z = world −z), the arm
/// bases 0.3 m either side of the world origin.
fn extrinsics() -> CameraExtrinsics {
    let world_T_cam = pose_from_arm_u(&[0.0, 0.0, 1.0, std::f64::consts::PI, 0.0, 0.0, 0.0]);
    CameraExtrinsics {
        cam_T_world: world_T_cam.inverse(),
        world_T_base: [
            pose_from_arm_u(&[0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]),
            pose_from_arm_u(&[0.0, -0.3, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ],
    }
}

#[test]
fn in_the_runner_with_the_demo_backend_the_handed_off_chunk_is_finite_inside_the_limits_and_on_target() {
    let (p, handle, models) = preparer();
    let ext = extrinsics();
    let q = [[0.1, 1.2, -1.2, 0.1, 1.2, 0.0], [-0.1, 1.3, -1.1, -0.1, 1.1, 0.2]];
    let last = Arc::new(Mutex::new(None));
    let source = StandingArms { models: models.clone(), extrinsics: ext, q, next_id: 0, last: Arc::clone(&last) };
    let demo = || DemoBackend::new(DemoConfig::default(), BusKind::Simulated, false).expect("the demo's defaults");
    let limits = ValidationLimits::new(ACTION_HZ);
    let config = RunnerConfig::new(limits, ext.cam_T_base_both());
    let clock = SimClock::new(MonoTime::from_nanos(5_000_000_000));
    let parts = spawn_runner(config, Box::new(demo()), Box::new(p), Box::new(source), Arc::new(SimMono(clock.clone())))
        .expect("the runner's threads start");

    parts.trigger.request(clock.now().as_nanos());
    // A generous bound, never asserted as a duration: IK takes milliseconds.
    let event = parts.handle.events().recv_timeout(Duration::from_secs(120)).expect("the runner answers the trigger");
    let handoff =
        event.outcome.unwrap_or_else(|e| panic!("the demo's first chunk is prepared, got {}: {e}", e.reason()));
    let mut consumer = parts.consumer;
    let prepared = *consumer.poll().expect("a chunk was handed off");
    assert_eq!((prepared.seq, prepared.obs_id), (handoff.seq, handoff.obs_id));

    let hard = handle.hard_limits();
    for a in 0..2 {
        for (j, w) in prepared.q_rad[a].iter().enumerate() {
            for i in 0..6 {
                assert!(w[i].is_finite(), "arm {a} step {} J{} is {}", j + 1, i + 1, w[i]);
                assert!(
                    w[i] >= hard[a].lower_rad[i] && w[i] <= hard[a].upper_rad[i],
                    "arm {a} step {} J{} = {} is outside the hard limits",
                    j + 1,
                    i + 1,
                    w[i]
                );
            }
        }
    }

    // Replay the (deterministic) demo on the same observation: the waypoints are on its targets.
    let obs = last.lock().ok().and_then(|o| o.clone()).expect("the source saw the observation");
    let raw = demo().infer(&obs).expect("the demo answers");
    let validated = validate_chunk(&raw, &obs, &limits).expect("the demo's chunk is valid");
    let ChunkTargets::BasePoses(targets) = chunk_targets(&validated.chunk, &ext.cam_T_base_both()) else {
        panic!("the demo speaks cam_delta");
    };
    let waypoints = JointWaypoints { q_rad: prepared.q_rad, near_singular: prepared.near_singular };
    let (e_m, e_rad) = max_pose_error(&models, &waypoints, &targets);
    println!("demo chunk through the runner: on target within {e_m:.2e} m / {e_rad:.2e} rad");
    assert!(e_m <= 0.002 && e_rad <= 0.02, "{e_m} m, {e_rad} rad");
    let moved_m =
        (targets.base_T_ee[0][CHUNK_STEPS - 1].translation.vector - obs.base_T_ee[0].translation.vector).norm();
    assert!(moved_m > 0.02, "the demo's chunk really moves the left arm ({moved_m} m), so this is not a still chunk");
    assert_eq!(prepared.gripper, targets.gripper);

    let stats = parts.handle.shutdown();
    assert_eq!((stats.chunks_handed_off, stats.errors.len()), (1, 0), "{stats:?}");
    let c = handle.counters();
    assert_eq!((c.ik.chunks, c.ik.prepared), (1, 1));
    assert_eq!(stats.near_singular_chunks, c.near_singular_chunks(), "runner and preparer count alike");
}
