//! A closed-loop harness for the projection tests and benchmark: two PiPER arms 0.6 m apart facing forward (as on
//! the Cobot Magic), the real collision scene, a Ruckig-like reference generator, and a small IK for set-ups.
#![allow(dead_code)]
#![allow(non_snake_case)] // frame names: world_T_base

use hvla_safety::collision::{Candidate, CandidateBuffer, CollisionConfig, CollisionScene, PairNormals};
use hvla_safety::kinematics::{
    ArmFrames, ArmModel, ArmSide, JOINT_COUNT, KinematicsConfig, Workcell, ZeroVariant, bundled_urdf_path,
};
use hvla_safety::projection::{ProjectionConfig, ProjectionFailure, ProjectionInput, ProjectionOutput, Projector};
use nalgebra::{Isometry3, SMatrix, SVector, Vector3, Vector6};

pub const DT_S: f64 = 0.005;
pub const N: usize = 12;
/// Candidate buffer capacity: at least the default scene's pair count (asserted in `Sim::new`).
pub const CANDIDATES: usize = 256;

pub fn model() -> ArmModel {
    ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default())
        .expect("the project URDF asset loads")
}

/// Left arm at y = +0.3 m, right at −0.3 m, both facing +x (Cobot Magic layout).
pub fn cell() -> Workcell {
    Workcell {
        world_T_base: [Isometry3::translation(0.0, 0.3, 0.0), Isometry3::translation(0.0, -0.3, 0.0)],
        cam_T_world: Isometry3::identity(),
    }
}

pub fn split(q: &[f64; N]) -> [[f64; JOINT_COUNT]; 2] {
    [std::array::from_fn(|i| q[i]), std::array::from_fn(|i| q[6 + i])]
}

pub fn join(l: &[f64; JOINT_COUNT], r: &[f64; JOINT_COUNT]) -> [f64; N] {
    std::array::from_fn(|i| if i < 6 { l[i] } else { r[i - 6] })
}

/// The right arm's mirror image of a left-arm configuration (mirror in the world's xz plane): J1, J4, J6 flip.
pub fn mirrored(q_left: &[f64; JOINT_COUNT]) -> [f64; JOINT_COUNT] {
    [-q_left[0], q_left[1], q_left[2], -q_left[3], q_left[4], -q_left[5]]
}

/// The closed loop: the projector, the scene and the last sent state.
pub struct Sim {
    pub model: ArmModel,
    pub cell: Workcell,
    pub collision: CollisionConfig,
    pub scene: CollisionScene,
    pub normals: PairNormals,
    pub buffer: Box<CandidateBuffer<CANDIDATES>>,
    pub projector: Projector,
    pub out: ProjectionOutput,
    pub q: [f64; N],
    pub qd1: [f64; N],
    pub qd2: [f64; N],
    pub q_min: [f64; N],
    pub q_max: [f64; N],
    pub stroke_m: [f64; 2],
    pub protective_stop: bool,
}

impl Sim {
    pub fn new(config: &ProjectionConfig, collision: CollisionConfig, q0: [f64; N]) -> Self {
        let model = model();
        let scene = CollisionScene::new(&collision, &model).expect("the collision config is valid");
        assert!(scene.pair_count() <= CANDIDATES, "{} pairs", scene.pair_count());
        let projector = Projector::new(config, &collision, &scene).expect("the projection config is valid");
        let l = *model.limits();
        let q_min = std::array::from_fn(|i| l.lower_rad[i % 6]);
        let q_max = std::array::from_fn(|i| l.upper_rad[i % 6]);
        Self {
            normals: scene.new_pair_normals(),
            buffer: Box::new(CandidateBuffer::new()),
            cell: cell(),
            model,
            collision,
            scene,
            projector,
            out: ProjectionOutput::default(),
            q: q0,
            qd1: [0.0; N],
            qd2: [0.0; N],
            q_min,
            q_max,
            stroke_m: [0.07, 0.07],
            protective_stop: false,
        }
    }

    pub fn frames(&self, q: &[f64; N]) -> [ArmFrames; 2] {
        self.cell.frames(&self.model, &split(q))
    }

    /// The candidates at `q` (into the sim's buffer).
    pub fn query(&mut self, q: &[f64; N]) -> &[Candidate] {
        let frames = self.frames(q);
        self.scene.query(&frames, &self.stroke_m, &mut self.normals, &mut self.buffer);
        assert!(!self.buffer.overflowed());
        self.buffer.as_slice()
    }

    /// One tick towards Ruckig's target `q_ref`. The sent state advances to the output; on a failure that is
    /// the fallback (the last sent target again, at rest), as the daemon would send it.
    pub fn step(&mut self, q_ref: &[f64; N]) -> Result<(), ProjectionFailure> {
        let frames = self.frames(&self.q);
        self.scene.query(&frames, &self.stroke_m, &mut self.normals, &mut self.buffer);
        assert!(!self.buffer.overflowed());
        let input = ProjectionInput {
            dt_s: DT_S,
            q_sent_prev_rad: self.q,
            qd_sent_prev_rad_s: self.qd1,
            qd_sent_prev2_rad_s: self.qd2,
            q_ref_rad: *q_ref,
            q_min_rad: self.q_min,
            q_max_rad: self.q_max,
            frames: &frames,
            candidates: self.buffer.as_slice(),
            protective_stop: self.protective_stop,
        };
        let r = self.projector.project(&input, &mut self.out);
        self.qd2 = self.qd1;
        self.qd1 = self.out.qd_cmd_rad_s;
        self.q = self.out.q_cmd_rad;
        r
    }

    /// The smallest d − d_safe over the candidates at the current command, with that candidate.
    pub fn worst_clearance(&mut self) -> Option<(f64, Candidate)> {
        let q = self.q;
        self.query(&q).iter().map(|c| (c.distance_m - c.params.d_safe_m, *c)).min_by(|a, b| a.0.total_cmp(&b.0))
    }
}

/// A Ruckig stand-in: per joint, time-optimal-ish braking towards a goal under velocity and acceleration limits
/// (no jerk limit: the projection's jerk rows see its corners, which is the harder case). After a projected
/// tick its state is reset from the projection (SPEC §5 step 3).
#[derive(Clone, Debug)]
pub struct RefGen {
    pub q: [f64; N],
    pub qd: [f64; N],
    pub v_max: f64,
    pub a_max: f64,
}

impl RefGen {
    pub fn new(q: [f64; N]) -> Self {
        Self { q, qd: [0.0; N], v_max: 1.5, a_max: 4.0 }
    }

    /// The next target towards `goal`.
    pub fn next(&mut self, goal: &[f64; N]) -> [f64; N] {
        for i in 0..N {
            let e = goal[i] - self.q[i];
            let v_des = (0.9 * (2.0 * self.a_max * e.abs()).sqrt()).min(self.v_max).min(e.abs() / DT_S) * e.signum();
            let dv = (v_des - self.qd[i]).clamp(-self.a_max * DT_S, self.a_max * DT_S);
            let v = self.qd[i] + dv;
            self.q[i] += 0.5 * (self.qd[i] + v) * DT_S;
            self.qd[i] = v;
        }
        self.q
    }

    /// After a tick: follow the projection when it projected, keep its own state otherwise.
    pub fn sync(&mut self, out: &ProjectionOutput) {
        if let Some(r) = &out.ruckig_restart {
            self.q = r.q_rad;
            self.qd = r.qd_rad_s;
        }
    }
}

/// Damped least-squares IK of one arm's TCP to `world_T_goal`'s position and tool axis (flange z), for test
/// set-ups.
pub fn ik(
    model: &ArmModel,
    world_T_base: &Isometry3<f64>,
    seed: [f64; JOINT_COUNT],
    world_T_goal: &Isometry3<f64>,
) -> [f64; JOINT_COUNT] {
    let (q, residual) = ik_towards(model, world_T_base, seed, world_T_goal);
    assert!(residual < 1e-6, "test IK did not converge (residual {residual}) from {seed:?}");
    q
}

/// [`ik`] without the convergence check: the joints that get closest, and the residual.
pub fn ik_towards(
    model: &ArmModel,
    world_T_base: &Isometry3<f64>,
    seed: [f64; JOINT_COUNT],
    world_T_goal: &Isometry3<f64>,
) -> ([f64; JOINT_COUNT], f64) {
    let mut q = seed;
    let l = *model.limits();
    let mut residual = f64::INFINITY;
    for _ in 0..500 {
        let f = model.frames(&q, world_T_base);
        let dp = world_T_goal.translation.vector - f.world_T_tcp.translation.vector;
        // Only the tool axis is prescribed (roll about it is free): the error turns the flange z onto the goal's.
        let z = f.world_T_tcp.rotation * Vector3::z();
        let dr = z.cross(&(world_T_goal.rotation * Vector3::z()));
        let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
        residual = e.norm();
        if residual < 1e-10 {
            break;
        }
        let j = f.tcp_jacobian();
        let jjt = j * j.transpose() + SMatrix::<f64, 6, 6>::identity() * 1e-4;
        let mut dq: SVector<f64, 6> = j.transpose() * jjt.lu().solve(&e).expect("damped");
        // Small steps: a full Gauss–Newton step from a far seed can leave the basin.
        let big = dq.amax();
        if big > 0.1 {
            dq *= 0.1 / big;
        }
        for i in 0..JOINT_COUNT {
            q[i] = (q[i] + dq[i]).clamp(l.lower_rad[i], l.upper_rad[i]);
        }
    }
    (q, residual)
}

/// A TCP pose at `p` whose tool axis (flange z) points forward (+x) and `pitch_rad` down; π/2 is straight down,
/// which the PiPER's J5 range (±70°) only reaches close to the table.
pub fn pitched_down(p: Vector3<f64>, pitch_rad: f64) -> Isometry3<f64> {
    let about_y = std::f64::consts::FRAC_PI_2 + pitch_rad;
    Isometry3::from_parts(p.into(), nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), about_y))
}

/// A seed from which [`ik`] finds the pitched-down poses of the tests (left arm).
pub const DOWN_SEED: [f64; JOINT_COUNT] = [0.0, 1.8, -1.36, 0.0, 1.2, 0.0];

/// Resolved-rate joint velocity (both arms) that moves each TCP at `v_tcp[arm]` m/s and holds its orientation
/// `hold[arm]`, damped least squares.
pub fn resolved_rate(
    frames: &[ArmFrames; 2],
    v_tcp: &[Vector3<f64>; 2],
    hold: &[Isometry3<f64>; 2],
    p_goal: &[Vector3<f64>; 2],
) -> [f64; N] {
    let mut qd = [0.0; N];
    for arm in ArmSide::BOTH {
        let f = &frames[arm.index()];
        let dp = p_goal[arm.index()] - f.world_T_tcp.translation.vector;
        let dr = (hold[arm.index()].rotation * f.world_T_tcp.rotation.inverse()).scaled_axis();
        let v = v_tcp[arm.index()] + dp * 2.0;
        let e = Vector6::new(v.x, v.y, v.z, 4.0 * dr.x, 4.0 * dr.y, 4.0 * dr.z);
        let j = f.tcp_jacobian();
        let jjt = j * j.transpose() + SMatrix::<f64, 6, 6>::identity() * 1e-4;
        let dq: SVector<f64, 6> = j.transpose() * jjt.lu().solve(&e).expect("damped");
        for i in 0..JOINT_COUNT {
            qd[arm.first_column() + i] = dq[i];
        }
    }
    qd
}

/// p-th percentile (0..=100) of sorted samples.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}
