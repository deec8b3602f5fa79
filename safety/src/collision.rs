//! Collision geometry for the projection QP: capsules on the arms, the table, workspace boxes and obstacles, and
//! the per-tick query that lists every pair inside its class's influence distance (SPEC §5).
//!
//! Start-up ([`CollisionScene::new`]) turns the config into a fixed pair table (allocation happens here only);
//! each tick [`CollisionScene::query`] evaluates every pair exactly and writes the candidates into a
//! caller-owned fixed-capacity [`CandidateBuffer`]. Witness points carry their arm and link so the projection
//! can build the 3×12 point-Jacobian rows ([`Candidate::distance_rate_row`]).

pub mod geometry;

use std::fmt;

use nalgebra::{Isometry3, Point3, SMatrix, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::{ArmFrames, ArmModel, ArmSide, FingerJoint, LinkId, two_arm_point_jacobian};
pub use geometry::NORMAL_FALLBACK_M;
use geometry::{Capsule, OrientedBox, Plane, Segment, Separation, capsule_box, capsule_capsule, capsule_plane};

// ---------------------------------------------------------------------------------------------------------------
// Identities
// ---------------------------------------------------------------------------------------------------------------

/// A capsule body of one arm. Bodies 0..8 are checked against everything; the fingers only against the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyId {
    /// `base_link` (fixed to the mount).
    BaseLink,
    /// `link1`.
    Link1,
    /// `link2`.
    Link2,
    /// `link3`.
    Link3,
    /// `link4`.
    Link4,
    /// `link5`.
    Link5,
    /// `link6` (the flange).
    Link6,
    /// The gripper body (on the flange).
    Gripper,
    /// The finger on URDF joint7 (moves towards the flange's −y as the gripper opens); table contact only.
    Finger1,
    /// The finger on URDF joint8 (moves towards +y); table contact only.
    Finger2,
}

impl BodyId {
    /// The bodies checked in every class.
    pub const CORE: [BodyId; 8] =
        [Self::BaseLink, Self::Link1, Self::Link2, Self::Link3, Self::Link4, Self::Link5, Self::Link6, Self::Gripper];

    /// Index into per-body arrays (core bodies 0..8, fingers 8 and 9).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The link the body is rigidly attached to (whose point Jacobian moves it).
    pub const fn link(self) -> LinkId {
        match self {
            Self::BaseLink => LinkId::BaseLink,
            Self::Link1 => LinkId::Link1,
            Self::Link2 => LinkId::Link2,
            Self::Link3 => LinkId::Link3,
            Self::Link4 => LinkId::Link4,
            Self::Link5 => LinkId::Link5,
            Self::Link6 | Self::Gripper | Self::Finger1 | Self::Finger2 => LinkId::Link6,
        }
    }

    /// Whether no joint moves the body (pairs of two such things are never generated).
    pub const fn is_fixed(self) -> bool {
        matches!(self, Self::BaseLink)
    }
}

/// A body of a given arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BodyRef {
    /// Which arm.
    pub arm: ArmSide,
    /// Which body.
    pub body: BodyId,
}

/// A link of a given arm: where a witness point sits, for its point Jacobian.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LinkRef {
    /// Which arm.
    pub arm: ArmSide,
    /// Which link.
    pub link: LinkId,
}

/// A face of an axis-aligned box, named by the coordinate it bounds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BoxFace {
    /// x ≥ min.x.
    MinX,
    /// x ≤ max.x.
    MaxX,
    /// y ≥ min.y.
    MinY,
    /// y ≤ max.y.
    MaxY,
    /// z ≥ min.z.
    MinZ,
    /// z ≤ max.z.
    MaxZ,
}

impl BoxFace {
    /// All six faces.
    pub const ALL: [BoxFace; 6] = [Self::MinX, Self::MaxX, Self::MinY, Self::MaxY, Self::MinZ, Self::MaxZ];

    /// The inward unit normal in the box's frame.
    pub fn inward_normal(self) -> Vector3<f64> {
        match self {
            Self::MinX => Vector3::x(),
            Self::MaxX => -Vector3::x(),
            Self::MinY => Vector3::y(),
            Self::MaxY => -Vector3::y(),
            Self::MinZ => Vector3::z(),
            Self::MaxZ => -Vector3::z(),
        }
    }
}

/// What a body is paired with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PairTarget {
    /// A body of the same or the other arm.
    Body(BodyRef),
    /// The table plane.
    Table,
    /// One face of an arm's workspace box (containment: the body must stay on the inner side).
    WorkspaceFace {
        /// Whose workspace box.
        arm: ArmSide,
        /// Which face.
        face: BoxFace,
    },
    /// A static box obstacle, by its index in the config.
    Obstacle {
        /// Index into `collision.obstacles`.
        index: u16,
    },
}

/// Which pair: body `a` against `b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PairId {
    /// The arm body (first witness).
    pub a: BodyRef,
    /// What it is checked against (second witness).
    pub b: PairTarget,
}

/// The pair classes of SPEC §5, each with its own d_safe and a_sep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PairClass {
    /// Two bodies of the two arms, or two non-excluded bodies of one arm (self-collision).
    ArmArm,
    /// An arm body against the table.
    LinkTable,
    /// A finger capsule against the table.
    FingerTable,
    /// An arm body against a face of its workspace box.
    Workspace,
    /// An arm body against a static box obstacle.
    Obstacle,
}

impl PairClass {
    /// All classes, in [`PairClass::index`] order.
    pub const ALL: [PairClass; 5] = [Self::ArmArm, Self::LinkTable, Self::FingerTable, Self::Workspace, Self::Obstacle];

    /// Index into per-class arrays.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The config table name (`[collision.<name>]`).
    pub const fn config_name(self) -> &'static str {
        match self {
            Self::ArmArm => "arm_arm",
            Self::LinkTable => "link_table",
            Self::FingerTable => "finger_table",
            Self::Workspace => "workspace",
            Self::Obstacle => "obstacle",
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Config
// ---------------------------------------------------------------------------------------------------------------

fn default_a_sep_m_s2() -> f64 {
    1.0
}

/// One pair class's parameters (`[collision.<class>]`). When the table is given, `d_safe_m` must be in it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairClassConfig {
    /// Distance the projection never lets the pair close below, m.
    pub d_safe_m: f64,
    /// Separation deceleration the approach bound assumes, m/s².
    #[serde(default = "default_a_sep_m_s2")]
    pub a_sep_m_s2: f64,
}

impl PairClassConfig {
    const fn new(d_safe_m: f64) -> Self {
        Self { d_safe_m, a_sep_m_s2: 1.0 }
    }
}

/// A capsule in its link's frame (the flange frame for the gripper, the finger link's for the fingers).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapsuleConfig {
    /// One end of the axis, m.
    pub a_m: [f64; 3],
    /// The other end, m.
    pub b_m: [f64; 3],
    /// Radius, m.
    pub radius_m: f64,
}

impl CapsuleConfig {
    const fn new(a_m: [f64; 3], b_m: [f64; 3], radius_m: f64) -> Self {
        Self { a_m, b_m, radius_m }
    }
}

/// The capsule of each core body, in its link's frame.
///
/// Defaults are fitted to the PiPER from the URDF's joint origins and link inertials (the meshes are not in the
/// repository): axes run between the joint centres a link connects, radii cover the motor housings as far as the
/// published dimensions tell. VERIFY against the real arm (or the STL meshes) before trusting centimetres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CapsuleSetConfig {
    /// J1 housing, vertical, up to the joint1 flange at z = 0.123.
    pub base_link: CapsuleConfig,
    /// The turret carrying the J2 motor (axis along link1 y at the J2 centre).
    pub link1: CapsuleConfig,
    /// Upper arm: J2 centre to J3 centre (0.285 m along link2 x).
    pub link2: CapsuleConfig,
    /// Forearm: J3 centre to the wrist centre (joint4 origin).
    pub link3: CapsuleConfig,
    /// J5 housing at the wrist centre, along the J5 axis (link4 y).
    pub link4: CapsuleConfig,
    /// J6 housing, from near the wrist centre towards the flange (link5 −y).
    pub link5: CapsuleConfig,
    /// The flange disc.
    pub link6: CapsuleConfig,
    /// Gripper body, flange frame, along the flange z; covers the finger roots.
    pub gripper: CapsuleConfig,
}

impl Default for CapsuleSetConfig {
    fn default() -> Self {
        Self {
            base_link: CapsuleConfig::new([0.0, 0.0, 0.045], [0.0, 0.0, 0.085], 0.05),
            link1: CapsuleConfig::new([0.0, -0.03, 0.0], [0.0, 0.03, 0.0], 0.04),
            link2: CapsuleConfig::new([0.0, 0.0, 0.0], [0.285, 0.0, 0.0], 0.03),
            link3: CapsuleConfig::new([0.0, 0.0, 0.0], [-0.02, -0.23, 0.0], 0.028),
            link4: CapsuleConfig::new([0.0, -0.02, 0.0], [0.0, 0.02, 0.0], 0.03),
            link5: CapsuleConfig::new([0.0, -0.035, 0.0], [0.0, -0.07, 0.0], 0.03),
            link6: CapsuleConfig::new([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.025),
            gripper: CapsuleConfig::new([0.0, 0.0, 0.03], [0.0, 0.0, 0.1], 0.045),
        }
    }
}

impl CapsuleSetConfig {
    fn by_body(&self) -> [&CapsuleConfig; 8] {
        [&self.base_link, &self.link1, &self.link2, &self.link3, &self.link4, &self.link5, &self.link6, &self.gripper]
    }
}

/// The table: the plane `normal · x = height_m` in the world, solid below.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TableConfig {
    /// Whether there is a table.
    pub enabled: bool,
    /// Upward normal in the world (normalized on load).
    pub normal: [f64; 3],
    /// Offset along the normal, m.
    pub height_m: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self { enabled: true, normal: [0.0, 0.0, 1.0], height_m: 0.0 }
    }
}

/// An arm's workspace box, axis-aligned in that arm's base frame; the arm's bodies must stay inside.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkspaceBoxConfig {
    /// Whether the box is enforced.
    pub enabled: bool,
    /// Lower corner in the arm's base frame, m.
    pub min_m: [f64; 3],
    /// Upper corner in the arm's base frame, m.
    pub max_m: [f64; 3],
}

impl Default for WorkspaceBoxConfig {
    /// Beyond the PiPER's reach (about 0.82 m from the J2 centre, 0.123 m up, to the gripper capsule's far end)
    /// plus the workspace class's d_infl (0.135 m), so the default never binds; set the cell's real limits in
    /// config.
    fn default() -> Self {
        Self { enabled: true, min_m: [-1.0, -1.0, -0.2], max_m: [1.0, 1.0, 1.2] }
    }
}

/// A static box obstacle in the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleConfig {
    /// A name for logs.
    #[serde(default)]
    pub name: String,
    /// Box centre in the world, m.
    pub center_m: [f64; 3],
    /// Box orientation (URDF/SPEC rpy: R = Rz(yaw)·Ry(pitch)·Rx(roll)), rad.
    #[serde(default)]
    pub rpy_rad: [f64; 3],
    /// Half edge lengths along the box axes, m.
    pub half_extents_m: [f64; 3],
}

/// Pairs that are never checked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExclusionConfig {
    /// Body pairs within one arm (order within a pair does not matter).
    pub self_pairs: Vec<[BodyId; 2]>,
    /// Bodies never checked against the table (fingers may be listed to drop finger–table pairs).
    pub table: Vec<BodyId>,
    /// Bodies never checked against their arm's workspace box.
    pub workspace: Vec<BodyId>,
    /// Bodies never checked against obstacles.
    pub obstacle: Vec<BodyId>,
}

impl Default for ExclusionConfig {
    fn default() -> Self {
        use BodyId::*;
        Self {
            self_pairs: vec![
                // SPEC §5: adjacent links, and the gripper against link5/link6.
                [BaseLink, Link1],
                [Link1, Link2],
                [Link2, Link3],
                [Link3, Link4],
                [Link4, Link5],
                [Link5, Link6],
                [Link6, Gripper],
                [Link5, Gripper],
                // The wrist: link3 ends at the wrist centre where link4 and link5 start, and link4, link6 and the
                // gripper sit on the J6 axis through it, so within |J5| ≤ 70° these distances are fixed by the
                // construction (link3–link5 overlap at the shared centre; the others never come within d_safe):
                // a row could not change them, only take a row slot.
                [Link3, Link5],
                [Link3, Link6],
                [Link3, Gripper],
                [Link4, Link6],
                [Link4, Gripper],
                // link2 pivots on J2, 0.123 m up, right on top of the base: its root always overlaps the base
                // capsule, and joint2's range [0, π] keeps the rest of it above.
                [BaseLink, Link2],
                // The rest fold (q = 0, on the J2/J3 limits): the forearm, the J5 housing (link4) and the J6
                // housing (link5) lie on the upper arm and over the turret 5–21 mm apart, inside d_safe (MoveIt
                // would call these "in collision by default"). Checked, they would keep the arm from ever parking
                // and trip the measured-distance stop at rest. The wrist folding down into the turret or the upper
                // arm is still caught by link6 and the gripper against base_link, link1 and link2.
                [Link1, Link3],
                [Link1, Link4],
                [Link1, Link5],
                [Link2, Link4],
                [Link2, Link5],
            ],
            // SPEC §5: base_link/link1/link2 never reach the table; the gripper is its two fingers there.
            table: vec![BaseLink, Link1, Link2, Gripper],
            // The base and the turret do not leave the box the arm is mounted in.
            workspace: vec![BaseLink, Link1],
            obstacle: vec![],
        }
    }
}

/// `[collision]`: the geometry and the pair-class parameters of SPEC §5.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollisionConfig {
    /// TCP speed cap, m/s; v_pair is this for arm–environment pairs and twice it for arm–arm.
    pub tcp_speed_cap_m_s: f64,
    /// Reaction time in the influence distance, s.
    pub t_react_s: f64,
    /// Radius of the two finger capsules used against the table, m.
    pub finger_radius_m: f64,
    /// Finger capsule axis in the finger link's frame (URDF link7; link8 is its mirror image), m.
    pub finger_segment_m: [[f64; 3]; 2],
    /// Two arms' bodies, and non-excluded bodies of one arm.
    pub arm_arm: PairClassConfig,
    /// Arm bodies against the table.
    pub link_table: PairClassConfig,
    /// Fingers against the table.
    pub finger_table: PairClassConfig,
    /// Arm bodies against their workspace box.
    pub workspace: PairClassConfig,
    /// Arm bodies against obstacles.
    pub obstacle: PairClassConfig,
    /// Capsules of the core bodies.
    pub capsules: CapsuleSetConfig,
    /// The table plane.
    pub table: TableConfig,
    /// The left arm's workspace box.
    pub workspace_left: WorkspaceBoxConfig,
    /// The right arm's workspace box.
    pub workspace_right: WorkspaceBoxConfig,
    /// Static box obstacles.
    pub obstacles: Vec<ObstacleConfig>,
    /// Pairs never checked.
    pub exclude: ExclusionConfig,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            tcp_speed_cap_m_s: 0.5,
            t_react_s: 0.02,
            finger_radius_m: 0.008,
            // Along the finger from its root (URDF link7 y −0.035, i.e. 0.101 m above the flange) to near the tip
            // (0.141 m; 0.149 m with the radius), 9 mm off the jaw centre line so closed fingers touch.
            finger_segment_m: [[0.0, -0.035, 0.009], [0.0, 0.005, 0.009]],
            arm_arm: PairClassConfig::new(0.03),
            link_table: PairClassConfig::new(0.02),
            finger_table: PairClassConfig::new(0.005),
            workspace: PairClassConfig::new(0.0),
            obstacle: PairClassConfig::new(0.02),
            capsules: CapsuleSetConfig::default(),
            table: TableConfig::default(),
            workspace_left: WorkspaceBoxConfig::default(),
            workspace_right: WorkspaceBoxConfig::default(),
            obstacles: Vec::new(),
            exclude: ExclusionConfig::default(),
        }
    }
}

impl CollisionConfig {
    fn class(&self, class: PairClass) -> &PairClassConfig {
        match class {
            PairClass::ArmArm => &self.arm_arm,
            PairClass::LinkTable => &self.link_table,
            PairClass::FingerTable => &self.finger_table,
            PairClass::Workspace => &self.workspace,
            PairClass::Obstacle => &self.obstacle,
        }
    }
}

/// A collision config that cannot be used, with the key to fix.
#[derive(Clone, Debug, PartialEq)]
pub enum CollisionConfigError {
    /// A number that must be finite and positive (or non-negative) is not.
    BadValue {
        /// The config key.
        key: String,
        /// The value found.
        value: f64,
        /// What it must be.
        requirement: &'static str,
    },
    /// A workspace box has min ≥ max on some axis.
    EmptyWorkspace {
        /// `workspace_left` or `workspace_right`.
        key: &'static str,
        /// The axis (0 = x, 1 = y, 2 = z).
        axis: usize,
    },
    /// The table normal is zero.
    ZeroTableNormal,
    /// Finger–table pairs are configured but the URDF has no finger joints.
    NoFingers,
    /// More pairs than the pair index can name.
    TooManyPairs {
        /// How many pairs the config asks for.
        count: usize,
    },
}

impl fmt::Display for CollisionConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadValue { key, value, requirement } => {
                write!(f, "collision.{key} = {value}: it must be {requirement}")
            }
            Self::EmptyWorkspace { key, axis } => write!(
                f,
                "collision.{key}: min_m[{axis}] must be below max_m[{axis}] (the box is empty); \
                 or set enabled = false"
            ),
            Self::ZeroTableNormal => {
                write!(f, "collision.table.normal is zero: give the table's upward normal, e.g. [0, 0, 1]")
            }
            Self::NoFingers => write!(
                f,
                "the URDF has no finger joints (joint7, joint8) but finger–table pairs are enabled: use the \
                 PiPER description with the gripper, or add finger1 and finger2 to collision.exclude.table"
            ),
            Self::TooManyPairs { count } => {
                write!(f, "the collision config asks for {count} pairs (at most 65535): use fewer obstacles")
            }
        }
    }
}

impl std::error::Error for CollisionConfigError {}

fn check(key: impl Into<String>, value: f64, ok: bool, requirement: &'static str) -> Result<(), CollisionConfigError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(CollisionConfigError::BadValue { key: key.into(), value, requirement })
    }
}

fn check_point(key: &str, p: &[f64; 3]) -> Result<(), CollisionConfigError> {
    for (i, v) in p.iter().enumerate() {
        check(format!("{key}[{i}]"), *v, true, "a finite number")?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------------
// Scene
// ---------------------------------------------------------------------------------------------------------------

/// One pair class's derived parameters.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ClassParams {
    /// d_safe, m.
    pub d_safe_m: f64,
    /// a_sep, m/s².
    pub a_sep_m_s2: f64,
    /// v_pair: the TCP cap for arm–environment pairs, twice it for arm–arm, m/s.
    pub v_pair_m_s: f64,
    /// d_infl = d_safe + v_pair²/(2·a_sep) + v_pair·t_react, m: pairs closer than this are candidates.
    pub d_infl_m: f64,
}

impl ClassParams {
    /// The approach-speed bound of SPEC §5 at surface distance `distance_m`:
    /// min(v_pair, √(2·a_sep·x), x/(2·dt)) with x = max(d − d_safe, 0). The row reads ḋ ≥ −bound.
    pub fn approach_bound_m_s(&self, distance_m: f64, dt_s: f64) -> f64 {
        let x = (distance_m - self.d_safe_m).max(0.0);
        self.v_pair_m_s.min((2.0 * self.a_sep_m_s2 * x).sqrt()).min(x / (2.0 * dt_s))
    }
}

/// How a pair is evaluated (internal to the pair table).
#[derive(Clone, Copy, Debug, PartialEq)]
enum PairGeometry {
    /// Against another body's capsule.
    Capsules(BodyRef),
    /// Against a plane in the world (the table).
    WorldPlane(Plane),
    /// Against a plane in an arm's base frame (a workspace face), moved by that arm's `world_T_base`.
    BasePlane(ArmSide, Plane),
    /// Against an obstacle, by index.
    Obstacle(usize),
}

/// One entry of the fixed pair table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairSpec {
    /// Which pair.
    pub id: PairId,
    /// Its class.
    pub class: PairClass,
    geometry: PairGeometry,
}

/// The world-frame capsules of both arms at one configuration (computed once per query).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosedCapsules {
    /// `[arm][body]`, indexed by [`ArmSide::index`] and [`BodyId::index`]; finger entries are zero-radius points
    /// at the flange when the model has no fingers.
    pub capsules: [[Capsule; 10]; 2],
}

impl PosedCapsules {
    /// One body's capsule.
    pub fn get(&self, body: BodyRef) -> &Capsule {
        &self.capsules[body.arm.index()][body.body.index()]
    }
}

/// Per-pair memory of the last normal, for witnesses that coincide (SPEC §5: "the previous tick's n").
#[derive(Clone, Debug, PartialEq)]
pub struct PairNormals {
    /// Indexed by pair index; zero means none yet.
    normals: Box<[Vector3<f64>]>,
}

impl PairNormals {
    /// The last normal stored for a pair, if any.
    pub fn get(&self, pair_index: usize) -> Option<Vector3<f64>> {
        self.normals.get(pair_index).copied().filter(|n| n.norm_squared() > 0.5)
    }

    /// Forgets every normal (e.g. after re-enabling, when the last tick is long gone).
    pub fn clear(&mut self) {
        self.normals.fill(Vector3::zeros());
    }
}

/// One pair within its class's influence distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Index in [`CollisionScene::pairs`] (stable for the scene's lifetime).
    pub pair_index: u16,
    /// Which pair.
    pub pair: PairId,
    /// Its class.
    pub class: PairClass,
    /// The class's parameters (d_safe, a_sep, v_pair, d_infl).
    pub params: ClassParams,
    /// Witness on body a's capsule axis, world frame.
    pub p_a_world: Point3<f64>,
    /// Witness on b: its capsule axis, the table plane, the workspace face plane or the obstacle surface.
    pub p_b_world: Point3<f64>,
    /// The link `p_a_world` moves with.
    pub link_a: LinkRef,
    /// The link `p_b_world` moves with; `None` for the environment.
    pub link_b: Option<LinkRef>,
    /// Unit normal, world frame: (p_a − p_b)/‖p_a − p_b‖ (previous tick's when they coincide); the plane normal
    /// for the table; the inward face normal for the workspace box. d grows when a moves along it.
    pub normal_world: Vector3<f64>,
    /// Surface distance d = ‖p_a − p_b‖ − r_a − r_b (signed along the normal for planes; negative inside), m.
    pub distance_m: f64,
}

impl Default for Candidate {
    fn default() -> Self {
        let body = BodyRef { arm: ArmSide::Left, body: BodyId::BaseLink };
        Self {
            pair_index: 0,
            pair: PairId { a: body, b: PairTarget::Table },
            class: PairClass::ArmArm,
            params: ClassParams::default(),
            p_a_world: Point3::origin(),
            p_b_world: Point3::origin(),
            link_a: LinkRef { arm: ArmSide::Left, link: LinkId::BaseLink },
            link_b: None,
            normal_world: Vector3::z(),
            distance_m: f64::INFINITY,
        }
    }
}

impl Candidate {
    /// J_a − J_b: the 3×12 Jacobian of ṗ_a − ṗ_b per joint rate of both arms (left columns 0..6, right 6..12);
    /// the environment's J is zero.
    pub fn relative_point_jacobian(&self, frames: &[ArmFrames; 2]) -> SMatrix<f64, 3, 12> {
        let arm_a = self.link_a.arm;
        let mut j =
            two_arm_point_jacobian(arm_a, &frames[arm_a.index()].point_jacobian(self.link_a.link, &self.p_a_world));
        if let Some(b) = self.link_b {
            j -= two_arm_point_jacobian(b.arm, &frames[b.arm.index()].point_jacobian(b.link, &self.p_b_world));
        }
        j
    }

    /// nᵀ(J_a − J_b): ḋ = row · q̇ (both arms' joint rates). The projection's collision row is
    /// −row · q̇ ≤ [`ClassParams::approach_bound_m_s`].
    pub fn distance_rate_row(&self, frames: &[ArmFrames; 2]) -> SMatrix<f64, 1, 12> {
        self.normal_world.transpose() * self.relative_point_jacobian(frames)
    }
}

/// A caller-owned, fixed-capacity list of candidates. Nothing allocates after construction.
///
/// When more pairs qualify than fit, the closest `N` are kept (a new candidate replaces the farthest stored one)
/// and [`CandidateBuffer::dropped`] says how many were left out.
#[derive(Clone, Debug)]
pub struct CandidateBuffer<const N: usize> {
    items: [Candidate; N],
    len: usize,
    found: usize,
}

impl<const N: usize> Default for CandidateBuffer<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> CandidateBuffer<N> {
    /// An empty buffer.
    pub fn new() -> Self {
        Self { items: [Candidate::default(); N], len: 0, found: 0 }
    }

    /// Empties it.
    pub fn clear(&mut self) {
        self.len = 0;
        self.found = 0;
    }

    /// The stored candidates (in pair-table order, except where an overflow replaced one).
    pub fn as_slice(&self) -> &[Candidate] {
        &self.items[..self.len]
    }

    /// Number stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether none is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The capacity N.
    pub const fn capacity(&self) -> usize {
        N
    }

    /// Number of pairs that qualified, stored or not.
    pub fn found(&self) -> usize {
        self.found
    }

    /// Number of qualifying pairs left out because the buffer was full.
    pub fn dropped(&self) -> usize {
        self.found - self.len
    }

    /// Whether any qualifying pair was left out.
    pub fn overflowed(&self) -> bool {
        self.found > self.len
    }

    fn push(&mut self, c: Candidate) {
        self.found += 1;
        if self.len < N {
            self.items[self.len] = c;
            self.len += 1;
            return;
        }
        // Full: keep the closest N. O(N), and only on overflow.
        let mut far = None;
        let mut far_d = c.distance_m;
        for (i, it) in self.items.iter().enumerate() {
            if it.distance_m > far_d {
                far_d = it.distance_m;
                far = Some(i);
            }
        }
        if let Some(i) = far {
            self.items[i] = c;
        }
    }
}

/// The finger geometry: the two URDF finger joints and the capsule axis in the finger frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Fingers {
    joints: [FingerJoint; 2],
    segment: Segment,
    radius_m: f64,
}

/// The collision model of a two-arm cell: bodies, environment, pair table and class parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct CollisionScene {
    /// Core body capsules in their link frames.
    capsules_link: [Capsule; 8],
    fingers: Option<Fingers>,
    table: Option<Plane>,
    obstacles: Vec<OrientedBox>,
    /// Bounding sphere (centre, radius) of each obstacle, for the query's cheap rejection.
    obstacle_spheres: Vec<(Point3<f64>, f64)>,
    pairs: Vec<PairSpec>,
    classes: [ClassParams; 5],
}

fn excluded_self(ex: &ExclusionConfig, a: BodyId, b: BodyId) -> bool {
    ex.self_pairs.iter().any(|&[x, y]| (x == a && y == b) || (x == b && y == a))
}

impl CollisionScene {
    /// Builds the scene (start-up only: the pair table allocates). `model` supplies the finger joints.
    pub fn new(config: &CollisionConfig, model: &ArmModel) -> Result<Self, CollisionConfigError> {
        check("tcp_speed_cap_m_s", config.tcp_speed_cap_m_s, config.tcp_speed_cap_m_s > 0.0, "a positive speed")?;
        check("t_react_s", config.t_react_s, config.t_react_s >= 0.0, "a time ≥ 0")?;
        check("finger_radius_m", config.finger_radius_m, config.finger_radius_m >= 0.0, "a radius ≥ 0")?;
        let mut classes = [ClassParams::default(); 5];
        for class in PairClass::ALL {
            let c = config.class(class);
            let name = class.config_name();
            check(format!("{name}.d_safe_m"), c.d_safe_m, c.d_safe_m >= 0.0, "a distance ≥ 0")?;
            check(format!("{name}.a_sep_m_s2"), c.a_sep_m_s2, c.a_sep_m_s2 > 0.0, "a positive deceleration")?;
            let v = match class {
                PairClass::ArmArm => 2.0 * config.tcp_speed_cap_m_s,
                _ => config.tcp_speed_cap_m_s,
            };
            classes[class.index()] = ClassParams {
                d_safe_m: c.d_safe_m,
                a_sep_m_s2: c.a_sep_m_s2,
                v_pair_m_s: v,
                d_infl_m: c.d_safe_m + v * v / (2.0 * c.a_sep_m_s2) + v * config.t_react_s,
            };
        }

        let mut capsules_link = [Capsule::new(Point3::origin(), Point3::origin(), 0.0); 8];
        for (body, c) in BodyId::CORE.iter().zip(config.capsules.by_body()) {
            let key = format!("capsules.{}", body_key(*body));
            check_point(&format!("{key}.a_m"), &c.a_m)?;
            check_point(&format!("{key}.b_m"), &c.b_m)?;
            check(format!("{key}.radius_m"), c.radius_m, c.radius_m >= 0.0, "a radius ≥ 0")?;
            capsules_link[body.index()] = Capsule::new(Point3::from(c.a_m), Point3::from(c.b_m), c.radius_m);
        }
        for (i, p) in config.finger_segment_m.iter().enumerate() {
            check_point(&format!("finger_segment_m[{i}]"), p)?;
        }

        let ex = &config.exclude;
        let fingers_wanted =
            config.table.enabled && [BodyId::Finger1, BodyId::Finger2].iter().any(|f| !ex.table.contains(f));
        let fingers = match model.fingers() {
            Some(joints) => Some(Fingers {
                joints: *joints,
                segment: Segment::new(
                    Point3::from(config.finger_segment_m[0]),
                    Point3::from(config.finger_segment_m[1]),
                ),
                radius_m: config.finger_radius_m,
            }),
            None if fingers_wanted => return Err(CollisionConfigError::NoFingers),
            None => None,
        };

        let table = if config.table.enabled {
            check_point("table.normal", &config.table.normal)?;
            check("table.height_m", config.table.height_m, true, "a finite number")?;
            let n = Vector3::from(config.table.normal);
            let norm = n.norm();
            if norm < 1e-9 {
                return Err(CollisionConfigError::ZeroTableNormal);
            }
            Some(Plane { normal: Unit::new_unchecked(n / norm), offset_m: config.table.height_m })
        } else {
            None
        };

        let mut workspace_base = [None, None];
        for (arm, (key, ws)) in ArmSide::BOTH
            .iter()
            .zip([("workspace_left", &config.workspace_left), ("workspace_right", &config.workspace_right)])
        {
            if !ws.enabled {
                continue;
            }
            check_point(&format!("{key}.min_m"), &ws.min_m)?;
            check_point(&format!("{key}.max_m"), &ws.max_m)?;
            for axis in 0..3 {
                if ws.min_m[axis] >= ws.max_m[axis] {
                    return Err(CollisionConfigError::EmptyWorkspace { key, axis });
                }
            }
            let (lo, hi) = (Point3::from(ws.min_m), Point3::from(ws.max_m));
            workspace_base[arm.index()] = Some(BoxFace::ALL.map(|face| {
                let n = Unit::new_unchecked(face.inward_normal());
                let on_face = match face {
                    BoxFace::MinX | BoxFace::MinY | BoxFace::MinZ => lo,
                    BoxFace::MaxX | BoxFace::MaxY | BoxFace::MaxZ => hi,
                };
                Plane::through(&on_face, n)
            }));
        }

        let mut obstacles = Vec::with_capacity(config.obstacles.len());
        for (i, o) in config.obstacles.iter().enumerate() {
            let key = format!("obstacles[{i}]");
            check_point(&format!("{key}.center_m"), &o.center_m)?;
            check_point(&format!("{key}.rpy_rad"), &o.rpy_rad)?;
            for (k, h) in o.half_extents_m.iter().enumerate() {
                check(format!("{key}.half_extents_m[{k}]"), *h, *h > 0.0, "a positive half length")?;
            }
            let [r, p, y] = o.rpy_rad;
            obstacles.push(OrientedBox {
                world_T_box: Isometry3::from_parts(
                    Translation3::from(Vector3::from(o.center_m)),
                    UnitQuaternion::from_euler_angles(r, p, y),
                ),
                half_extents_m: Vector3::from(o.half_extents_m),
            });
        }

        let mut pairs = Vec::new();
        let body = |arm, body| BodyRef { arm, body };
        // Self pairs, within each arm.
        for arm in ArmSide::BOTH {
            for (i, &a) in BodyId::CORE.iter().enumerate() {
                for &b in &BodyId::CORE[i + 1..] {
                    if excluded_self(ex, a, b) || (a.is_fixed() && b.is_fixed()) {
                        continue;
                    }
                    pairs.push(PairSpec {
                        id: PairId { a: body(arm, a), b: PairTarget::Body(body(arm, b)) },
                        class: PairClass::ArmArm,
                        geometry: PairGeometry::Capsules(body(arm, b)),
                    });
                }
            }
        }
        // The two arms against each other.
        for &a in &BodyId::CORE {
            for &b in &BodyId::CORE {
                if a.is_fixed() && b.is_fixed() {
                    continue;
                }
                pairs.push(PairSpec {
                    id: PairId { a: body(ArmSide::Left, a), b: PairTarget::Body(body(ArmSide::Right, b)) },
                    class: PairClass::ArmArm,
                    geometry: PairGeometry::Capsules(body(ArmSide::Right, b)),
                });
            }
        }
        for arm in ArmSide::BOTH {
            if let Some(plane) = table {
                for b in BodyId::CORE {
                    if !b.is_fixed() && !ex.table.contains(&b) {
                        pairs.push(PairSpec {
                            id: PairId { a: body(arm, b), b: PairTarget::Table },
                            class: PairClass::LinkTable,
                            geometry: PairGeometry::WorldPlane(plane),
                        });
                    }
                }
                if fingers.is_some() {
                    for f in [BodyId::Finger1, BodyId::Finger2] {
                        if !ex.table.contains(&f) {
                            pairs.push(PairSpec {
                                id: PairId { a: body(arm, f), b: PairTarget::Table },
                                class: PairClass::FingerTable,
                                geometry: PairGeometry::WorldPlane(plane),
                            });
                        }
                    }
                }
            }
            if let Some(planes) = workspace_base[arm.index()] {
                for b in BodyId::CORE {
                    if b.is_fixed() || ex.workspace.contains(&b) {
                        continue;
                    }
                    for (face, plane) in BoxFace::ALL.into_iter().zip(planes) {
                        pairs.push(PairSpec {
                            id: PairId { a: body(arm, b), b: PairTarget::WorkspaceFace { arm, face } },
                            class: PairClass::Workspace,
                            geometry: PairGeometry::BasePlane(arm, plane),
                        });
                    }
                }
            }
        }
        for index in 0..obstacles.len() {
            for arm in ArmSide::BOTH {
                for b in BodyId::CORE {
                    if b.is_fixed() || ex.obstacle.contains(&b) {
                        continue;
                    }
                    pairs.push(PairSpec {
                        id: PairId { a: body(arm, b), b: PairTarget::Obstacle { index: index as u16 } },
                        class: PairClass::Obstacle,
                        geometry: PairGeometry::Obstacle(index),
                    });
                }
            }
        }
        if pairs.len() > usize::from(u16::MAX) {
            return Err(CollisionConfigError::TooManyPairs { count: pairs.len() });
        }

        let obstacle_spheres = obstacles
            .iter()
            .map(|o| (Point3::from(o.world_T_box.translation.vector), o.half_extents_m.norm()))
            .collect();
        Ok(Self { capsules_link, fingers, table, obstacles, obstacle_spheres, pairs, classes })
    }

    /// The fixed pair table; a candidate's `pair_index` points into it.
    pub fn pairs(&self) -> &[PairSpec] {
        &self.pairs
    }

    /// Number of pairs: a [`CandidateBuffer`] at least this large never overflows.
    pub fn pair_count(&self) -> usize {
        self.pairs.len()
    }

    /// A class's derived parameters.
    pub fn class_params(&self, class: PairClass) -> &ClassParams {
        &self.classes[class.index()]
    }

    /// The table plane, if enabled.
    pub fn table(&self) -> Option<&Plane> {
        self.table.as_ref()
    }

    /// The obstacles, in config order.
    pub fn obstacles(&self) -> &[OrientedBox] {
        &self.obstacles
    }

    /// Empty normal memory sized for this scene (start-up: this allocates).
    pub fn new_pair_normals(&self) -> PairNormals {
        PairNormals { normals: vec![Vector3::zeros(); self.pairs.len()].into_boxed_slice() }
    }

    /// Every body's capsule in the world for both arms; `gripper_stroke_m` is the jaw opening (0..0.07 m) that
    /// places the fingers.
    pub fn posed_capsules(&self, frames: &[ArmFrames; 2], gripper_stroke_m: &[f64; 2]) -> PosedCapsules {
        let mut capsules = [[Capsule::new(Point3::origin(), Point3::origin(), 0.0); 10]; 2];
        for arm in ArmSide::BOTH {
            let f = &frames[arm.index()];
            let out = &mut capsules[arm.index()];
            for body in BodyId::CORE {
                out[body.index()] = self.capsules_link[body.index()].transformed(f.world_T(body.link()));
            }
            let world_T_flange = f.world_T(LinkId::Link6);
            match &self.fingers {
                Some(fingers) => {
                    // URDF finger travel = stroke / 2; joint8 travels on a negative range.
                    let half = 0.5 * gripper_stroke_m[arm.index()];
                    for (k, q_m) in [half, -half].into_iter().enumerate() {
                        let world_T_finger = world_T_flange * fingers.joints[k].link6_T_finger(q_m);
                        out[BodyId::Finger1.index() + k] = Capsule {
                            segment: fingers.segment.transformed(&world_T_finger),
                            radius_m: fingers.radius_m,
                        };
                    }
                }
                None => {
                    let p = world_T_flange * Point3::origin();
                    out[BodyId::Finger1.index()] = Capsule::new(p, p, 0.0);
                    out[BodyId::Finger2.index()] = Capsule::new(p, p, 0.0);
                }
            }
        }
        PosedCapsules { capsules }
    }

    /// Evaluates one pair at posed capsules, using (and updating) the normal memory. Returns the candidate
    /// whether or not it is inside d_infl.
    pub fn evaluate_pair(
        &self,
        pair_index: usize,
        frames: &[ArmFrames; 2],
        posed: &PosedCapsules,
        normals: &mut PairNormals,
    ) -> Candidate {
        let sep = self.separation(pair_index, frames, posed, normals);
        self.candidate(pair_index, &sep)
    }

    fn separation(
        &self,
        pair_index: usize,
        frames: &[ArmFrames; 2],
        posed: &PosedCapsules,
        normals: &mut PairNormals,
    ) -> Separation {
        let spec = &self.pairs[pair_index];
        let a = posed.get(spec.id.a);
        let prev = normals.get(pair_index);
        let sep = match spec.geometry {
            PairGeometry::Capsules(b_ref) => capsule_capsule(a, posed.get(b_ref), prev),
            PairGeometry::WorldPlane(plane) => capsule_plane(a, &plane),
            PairGeometry::BasePlane(arm, plane_base) => {
                capsule_plane(a, &plane_base.transformed(frames[arm.index()].world_T(LinkId::BaseLink)))
            }
            PairGeometry::Obstacle(k) => capsule_box(a, &self.obstacles[k], prev),
        };
        if let Some(slot) = normals.normals.get_mut(pair_index) {
            *slot = sep.normal;
        }
        sep
    }

    fn candidate(&self, pair_index: usize, sep: &Separation) -> Candidate {
        let spec = &self.pairs[pair_index];
        let link_b = match spec.geometry {
            PairGeometry::Capsules(b) => Some(LinkRef { arm: b.arm, link: b.body.link() }),
            _ => None,
        };
        Candidate {
            pair_index: pair_index as u16,
            pair: spec.id,
            class: spec.class,
            params: self.classes[spec.class.index()],
            p_a_world: sep.p_a,
            p_b_world: sep.p_b,
            link_a: LinkRef { arm: spec.id.a.arm, link: spec.id.a.body.link() },
            link_b,
            normal_world: sep.normal,
            distance_m: sep.distance_m,
        }
    }

    /// Every pair within its class's d_infl, written into `out` (cleared first). `frames` are both arms' frames
    /// in the world, `gripper_stroke_m` each jaw opening, `normals` the memory for coincident witnesses. No
    /// allocation.
    ///
    /// Pairs whose bounding spheres are already d_infl apart are skipped without the exact test (their d can
    /// only be larger); their stored normal is then left as it was, which is harmless: witnesses can only
    /// coincide after the pair has come through the influence zone, where it is evaluated every tick.
    pub fn query<const N: usize>(
        &self,
        frames: &[ArmFrames; 2],
        gripper_stroke_m: &[f64; 2],
        normals: &mut PairNormals,
        out: &mut CandidateBuffer<N>,
    ) {
        out.clear();
        let posed = self.posed_capsules(frames, gripper_stroke_m);
        // Bounding sphere of each capsule: centre at the axis midpoint, radius half the axis plus r.
        let mut spheres = [[(Point3::origin(), 0.0); 10]; 2];
        for (arm_spheres, arm_capsules) in spheres.iter_mut().zip(&posed.capsules) {
            for (sphere, c) in arm_spheres.iter_mut().zip(arm_capsules) {
                let half = 0.5 * (c.segment.b - c.segment.a);
                *sphere = (c.segment.a + half, half.norm() + c.radius_m);
            }
        }
        let sphere = |b: BodyRef| spheres[b.arm.index()][b.body.index()];
        for (i, spec) in self.pairs.iter().enumerate() {
            let d_infl = self.classes[spec.class.index()].d_infl_m;
            let (ca, ra) = sphere(spec.id.a);
            let lower_bound = match spec.geometry {
                PairGeometry::Capsules(b) => {
                    let (cb, rb) = sphere(b);
                    (ca - cb).norm() - ra - rb
                }
                PairGeometry::Obstacle(k) => {
                    let (cb, rb) = self.obstacle_spheres[k];
                    (ca - cb).norm() - ra - rb
                }
                PairGeometry::WorldPlane(_) | PairGeometry::BasePlane(..) => f64::NEG_INFINITY,
            };
            if lower_bound >= d_infl {
                continue;
            }
            let sep = self.separation(i, frames, &posed, normals);
            if sep.distance_m < d_infl {
                out.push(self.candidate(i, &sep));
            }
        }
    }
}

fn body_key(b: BodyId) -> &'static str {
    match b {
        BodyId::BaseLink => "base_link",
        BodyId::Link1 => "link1",
        BodyId::Link2 => "link2",
        BodyId::Link3 => "link3",
        BodyId::Link4 => "link4",
        BodyId::Link5 => "link5",
        BodyId::Link6 => "link6",
        BodyId::Gripper => "gripper",
        BodyId::Finger1 => "finger1",
        BodyId::Finger2 => "finger2",
    }
}
