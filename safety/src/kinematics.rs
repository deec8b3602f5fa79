//! Forward kinematics and Jacobians of the PiPER arm, loaded from its URDF, in firmware joint coordinates.
//!
//! Frames are named `a_T_b` (the pose of frame b in frame a, so `a_T_b * p_b = p_a`). Every joint value that
//! enters here is a *firmware* joint angle; the J2/J3 zero variant of the firmware (SPEC §1, protocol §5.4) is
//! folded into the joint origins once at load time, so the hot path never adds offsets. Loading allocates (the
//! URDF parser); everything after it ([`ArmModel::frames`], the Jacobians, [`Workcell`]) uses fixed-size
//! `nalgebra` types only: no allocation, no locks.

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3x6, Matrix6, Point3, SMatrix, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::firmware::FirmwareVersion;

/// Number of arm joints (the gripper is not one of them).
pub const JOINT_COUNT: usize = 6;

/// The default TCP: 0.145 m along the flange z (SPEC §1).
pub const DEFAULT_TCP_OFFSET_M: f64 = 0.145;

/// The first firmware with the "new" J2/J3 zero (protocol §2.9, §5.4).
pub const FIRST_SHIFTED_ZERO_FIRMWARE: FirmwareVersion = FirmwareVersion::new(1, 6, 3);

/// The project's URDF asset (`assets/piper_description.urdf`, joint1 limit corrected), located from this
/// crate's source tree. For tests, benchmarks and development runs; a deployed daemon names its file in config.
pub fn bundled_urdf_path() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/piper_description.urdf"))
}

/// Which J2/J3 zero the firmware uses. The published URDF encodes the old one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZeroVariant {
    /// Firmware before S-V1.6-3: firmware angles are URDF angles ("old DH", `dh_is_offset = 0`).
    UrdfOriginal,
    /// Firmware S-V1.6-3 and later: q_urdf = q_fw + [0, +2°, −2°, 0, 0, 0] ("new DH", `dh_is_offset = 1`).
    Shifted2Deg,
}

impl ZeroVariant {
    /// The variant a firmware version uses.
    pub fn for_firmware(version: FirmwareVersion) -> Self {
        if version >= FIRST_SHIFTED_ZERO_FIRMWARE { Self::Shifted2Deg } else { Self::UrdfOriginal }
    }

    /// q_urdf − q_fw per joint, in rad, for the unmodified URDF.
    pub fn urdf_minus_firmware_rad(self) -> [f64; JOINT_COUNT] {
        match self {
            Self::UrdfOriginal => [0.0; JOINT_COUNT],
            Self::Shifted2Deg => {
                let d = 2.0_f64.to_radians();
                [0.0, d, -d, 0.0, 0.0, 0.0]
            }
        }
    }

    /// The other variant: what the start-up check names when FK and the arm's own pose disagree.
    pub fn other(self) -> Self {
        match self {
            Self::UrdfOriginal => Self::Shifted2Deg,
            Self::Shifted2Deg => Self::UrdfOriginal,
        }
    }
}

impl fmt::Display for ZeroVariant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::UrdfOriginal => "URDF-original J2/J3 zero (firmware < S-V1.6-3)",
            Self::Shifted2Deg => "J2 +2°/J3 −2° shifted zero (firmware >= S-V1.6-3)",
        })
    }
}

/// The rigid links of one arm, in chain order. Link `k` is moved by joints `1..=k`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkId {
    /// `base_link`, fixed to the arm's mount.
    BaseLink,
    /// `link1`, after joint1.
    Link1,
    /// `link2`, after joint2.
    Link2,
    /// `link3`, after joint3.
    Link3,
    /// `link4`, after joint4.
    Link4,
    /// `link5`, after joint5.
    Link5,
    /// `link6`, the flange, after joint6; the gripper is fixed to it.
    Link6,
}

impl LinkId {
    /// All links, base first.
    pub const ALL: [LinkId; JOINT_COUNT + 1] =
        [Self::BaseLink, Self::Link1, Self::Link2, Self::Link3, Self::Link4, Self::Link5, Self::Link6];

    /// Position in [`LinkId::ALL`]; also the number of joints that move the link.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The link's name in the URDF.
    pub const fn urdf_name(self) -> &'static str {
        match self {
            Self::BaseLink => "base_link",
            Self::Link1 => "link1",
            Self::Link2 => "link2",
            Self::Link3 => "link3",
            Self::Link4 => "link4",
            Self::Link5 => "link5",
            Self::Link6 => "link6",
        }
    }
}

/// One of the two arms of the Cobot Magic (left and right as seen from behind the robot).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmSide {
    /// The left arm; joint columns 0..6 of two-arm Jacobians.
    Left,
    /// The right arm; joint columns 6..12 of two-arm Jacobians.
    Right,
}

impl ArmSide {
    /// Both arms, left first.
    pub const BOTH: [ArmSide; 2] = [Self::Left, Self::Right];

    /// 0 for left, 1 for right: the index into per-arm arrays.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The first of this arm's six columns in a two-arm (12-column) Jacobian.
    pub const fn first_column(self) -> usize {
        self.index() * JOINT_COUNT
    }
}

/// Kinematics settings from config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicsConfig {
    /// TCP distance along the flange z, m.
    pub tcp_offset_m: f64,
}

impl Default for KinematicsConfig {
    fn default() -> Self {
        Self { tcp_offset_m: DEFAULT_TCP_OFFSET_M }
    }
}

/// Why an arm model could not be built. Each message says what to fix.
#[derive(Clone, Debug, PartialEq)]
pub enum KinematicsError {
    /// The URDF file does not exist.
    UrdfNotFound {
        /// The path tried.
        path: PathBuf,
    },
    /// The URDF file exists but could not be read.
    UrdfUnreadable {
        /// The path tried.
        path: PathBuf,
        /// The operating system's reason.
        reason: String,
    },
    /// The text is not a URDF urdf-rs can parse.
    UrdfInvalid {
        /// The parser's reason.
        reason: String,
    },
    /// A joint the PiPER chain needs is not in the URDF.
    MissingJoint {
        /// The joint's name.
        joint: &'static str,
    },
    /// A joint has the wrong type (e.g. a prismatic or fixed joint where a revolute one is needed).
    WrongJointType {
        /// The joint's name.
        joint: String,
        /// The type found, as urdf-rs names it.
        found: String,
        /// The type needed.
        expected: &'static str,
    },
    /// Joint i+1 does not hang off joint i's child link.
    BrokenChain {
        /// The joint whose parent is wrong.
        joint: String,
        /// Its parent link in the file.
        parent: String,
        /// The link it should hang off.
        expected_parent: String,
    },
    /// A joint's axis is zero or not finite.
    BadAxis {
        /// The joint's name.
        joint: String,
    },
    /// A joint's origin is not finite.
    BadOrigin {
        /// The joint's name.
        joint: String,
    },
    /// A joint's limits are not finite or lower ≥ upper.
    BadLimits {
        /// The joint's name.
        joint: String,
        /// Lower limit in the file.
        lower: f64,
        /// Upper limit in the file.
        upper: f64,
    },
    /// The configured TCP offset is not a finite number.
    BadTcpOffset {
        /// The configured value, m.
        tcp_offset_m: f64,
    },
}

impl fmt::Display for KinematicsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UrdfNotFound { path } => write!(
                f,
                "URDF file {} not found: point the config at the project asset assets/piper_description.urdf",
                path.display()
            ),
            Self::UrdfUnreadable { path, reason } => {
                write!(f, "cannot read URDF file {}: {reason}; check its permissions", path.display())
            }
            Self::UrdfInvalid { reason } => {
                write!(f, "the URDF does not parse ({reason}); use the project asset assets/piper_description.urdf")
            }
            Self::MissingJoint { joint } => write!(
                f,
                "the URDF has no joint named {joint:?}; the PiPER chain needs joint1..joint6 \
                 (use assets/piper_description.urdf)"
            ),
            Self::WrongJointType { joint, found, expected } => write!(
                f,
                "URDF joint {joint:?} is {found}, but the PiPER chain needs it {expected}; \
                 is this the PiPER description?"
            ),
            Self::BrokenChain { joint, parent, expected_parent } => write!(
                f,
                "URDF joint {joint:?} hangs off link {parent:?}, but the chain needs it on {expected_parent:?} \
                 (the child of the previous joint)"
            ),
            Self::BadAxis { joint } => {
                write!(f, "URDF joint {joint:?} has a zero or non-finite axis; give it a unit axis such as \"0 0 1\"")
            }
            Self::BadOrigin { joint } => {
                write!(f, "URDF joint {joint:?} has a non-finite origin; fix its <origin xyz rpy>")
            }
            Self::BadLimits { joint, lower, upper } => write!(
                f,
                "URDF joint {joint:?} has limits lower={lower} upper={upper}; they must be finite with \
                 lower < upper"
            ),
            Self::BadTcpOffset { tcp_offset_m } => write!(
                f,
                "kinematics.tcp_offset_m = {tcp_offset_m} is not a finite distance; the PiPER gripper's is 0.145"
            ),
        }
    }
}

impl std::error::Error for KinematicsError {}

/// Joint limits from the URDF, in firmware coordinates (they equal the SDK's and are never shifted, SPEC §1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lower limit per joint, rad.
    pub lower_rad: [f64; JOINT_COUNT],
    /// Upper limit per joint, rad.
    pub upper_rad: [f64; JOINT_COUNT],
    /// Velocity limit per joint, rad/s.
    pub velocity_rad_s: [f64; JOINT_COUNT],
}

/// A finger's prismatic joint, relative to the flange (link6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerJoint {
    /// The finger joint's frame at zero travel, in the flange frame.
    pub link6_T_joint: Isometry3<f64>,
    /// Travel axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Travel range, m (URDF coordinates: finger travel = stroke / 2).
    pub lower_m: f64,
    /// Travel range, m.
    pub upper_m: f64,
}

impl FingerJoint {
    /// The finger link's frame in the flange frame at travel `q_m` (clamped into the URDF range).
    pub fn link6_T_finger(&self, q_m: f64) -> Isometry3<f64> {
        let q_m = q_m.clamp(self.lower_m, self.upper_m);
        self.link6_T_joint * Translation3::from(self.axis.into_inner() * q_m)
    }
}

/// One PiPER arm: its six revolute joints with the zero variant applied, the TCP and the fingers.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmModel {
    /// Joint i's frame in link i's parent frame, zero-variant offset already rotated in.
    parent_T_joint: [Isometry3<f64>; JOINT_COUNT],
    /// Joint i's axis in its own frame.
    axis: [Unit<Vector3<f64>>; JOINT_COUNT],
    /// The TCP in the flange frame.
    flange_T_tcp: Isometry3<f64>,
    limits: JointLimits,
    variant: ZeroVariant,
    /// The two finger joints (URDF joint7, joint8) when the file has a gripper.
    fingers: Option<[FingerJoint; 2]>,
}

const JOINT_NAMES: [&str; JOINT_COUNT] = ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6"];
const FINGER_JOINT_NAMES: [&str; 2] = ["joint7", "joint8"];

fn urdf_isometry(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    // URDF rpy: R = Rz(yaw)·Ry(pitch)·Rx(roll), which is nalgebra's from_euler_angles.
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
}

fn joint_type_name(t: &urdf_rs::JointType) -> String {
    format!("{t:?}").to_lowercase()
}

fn unit_axis(joint: &urdf_rs::Joint) -> Result<Unit<Vector3<f64>>, KinematicsError> {
    let v = Vector3::from(joint.axis.xyz.0);
    let n = v.norm();
    if !n.is_finite() || n < 1e-9 {
        return Err(KinematicsError::BadAxis { joint: joint.name.clone() });
    }
    Ok(Unit::new_unchecked(v / n))
}

fn checked_origin(joint: &urdf_rs::Joint) -> Result<Isometry3<f64>, KinematicsError> {
    let finite = joint.origin.xyz.0.iter().chain(joint.origin.rpy.0.iter()).all(|v| v.is_finite());
    if !finite {
        return Err(KinematicsError::BadOrigin { joint: joint.name.clone() });
    }
    Ok(urdf_isometry(&joint.origin))
}

fn checked_limits(joint: &urdf_rs::Joint) -> Result<(f64, f64), KinematicsError> {
    let (lower, upper) = (joint.limit.lower, joint.limit.upper);
    if !(lower.is_finite() && upper.is_finite() && lower < upper) {
        return Err(KinematicsError::BadLimits { joint: joint.name.clone(), lower, upper });
    }
    Ok((lower, upper))
}

impl ArmModel {
    /// Loads the URDF at `path` (start-up only: this allocates).
    pub fn from_urdf_file(
        path: &Path,
        variant: ZeroVariant,
        config: &KinematicsConfig,
    ) -> Result<Self, KinematicsError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                KinematicsError::UrdfNotFound { path: path.to_owned() }
            } else {
                KinematicsError::UrdfUnreadable { path: path.to_owned(), reason: e.to_string() }
            }
        })?;
        Self::from_urdf_str(&text, variant, config)
    }

    /// Builds the model from URDF text (start-up only: this allocates).
    pub fn from_urdf_str(urdf: &str, variant: ZeroVariant, config: &KinematicsConfig) -> Result<Self, KinematicsError> {
        let robot =
            urdf_rs::read_from_string(urdf).map_err(|e| KinematicsError::UrdfInvalid { reason: e.to_string() })?;
        Self::from_urdf_robot(&robot, variant, config)
    }

    /// Builds the model from a parsed URDF.
    pub fn from_urdf_robot(
        robot: &urdf_rs::Robot,
        variant: ZeroVariant,
        config: &KinematicsConfig,
    ) -> Result<Self, KinematicsError> {
        if !config.tcp_offset_m.is_finite() {
            return Err(KinematicsError::BadTcpOffset { tcp_offset_m: config.tcp_offset_m });
        }
        let find = |name: &'static str| {
            robot.joints.iter().find(|j| j.name == name).ok_or(KinematicsError::MissingJoint { joint: name })
        };
        let offsets = variant.urdf_minus_firmware_rad();
        let mut parent_T_joint = [Isometry3::identity(); JOINT_COUNT];
        let mut axis = [Vector3::z_axis(); JOINT_COUNT];
        let mut limits = JointLimits {
            lower_rad: [0.0; JOINT_COUNT],
            upper_rad: [0.0; JOINT_COUNT],
            velocity_rad_s: [0.0; JOINT_COUNT],
        };
        let mut previous_child: Option<&str> = None;
        for (i, name) in JOINT_NAMES.iter().enumerate() {
            let joint = find(name)?;
            if !matches!(joint.joint_type, urdf_rs::JointType::Revolute) {
                return Err(KinematicsError::WrongJointType {
                    joint: joint.name.clone(),
                    found: joint_type_name(&joint.joint_type),
                    expected: "revolute",
                });
            }
            if let Some(expected) = previous_child
                && joint.parent.link != expected
            {
                return Err(KinematicsError::BrokenChain {
                    joint: joint.name.clone(),
                    parent: joint.parent.link.clone(),
                    expected_parent: expected.to_owned(),
                });
            }
            previous_child = Some(&joint.child.link);
            axis[i] = unit_axis(joint)?;
            // The zero variant rotates the joint's origin about its own axis: the same as adding the offset
            // to q, done once here so the hot path needs no per-call offset.
            parent_T_joint[i] = checked_origin(joint)? * UnitQuaternion::from_axis_angle(&axis[i], offsets[i]);
            let (lower, upper) = checked_limits(joint)?;
            limits.lower_rad[i] = lower;
            limits.upper_rad[i] = upper;
            limits.velocity_rad_s[i] = joint.limit.velocity;
        }
        let flange = previous_child.unwrap_or("link6");

        // The gripper body hangs off the flange through a fixed joint (identity in the PiPER file); the
        // fingers are prismatic joints on it. A file without a gripper simply has no fingers.
        let gripper =
            robot.joints.iter().find(|j| j.parent.link == flange && matches!(j.joint_type, urdf_rs::JointType::Fixed));
        let link6_T_gripper = match gripper {
            Some(j) => checked_origin(j)?,
            None => Isometry3::identity(),
        };
        let gripper_link = gripper.map(|j| j.child.link.as_str()).unwrap_or(flange);
        let mut fingers = [None, None];
        for (slot, name) in fingers.iter_mut().zip(FINGER_JOINT_NAMES) {
            let Some(joint) = robot.joints.iter().find(|j| j.name == name) else {
                continue;
            };
            if !matches!(joint.joint_type, urdf_rs::JointType::Prismatic) {
                return Err(KinematicsError::WrongJointType {
                    joint: joint.name.clone(),
                    found: joint_type_name(&joint.joint_type),
                    expected: "prismatic",
                });
            }
            if joint.parent.link != gripper_link {
                return Err(KinematicsError::BrokenChain {
                    joint: joint.name.clone(),
                    parent: joint.parent.link.clone(),
                    expected_parent: gripper_link.to_owned(),
                });
            }
            let (lower_m, upper_m) = checked_limits(joint)?;
            *slot = Some(FingerJoint {
                link6_T_joint: link6_T_gripper * checked_origin(joint)?,
                axis: unit_axis(joint)?,
                lower_m,
                upper_m,
            });
        }
        let fingers = match fingers {
            [Some(a), Some(b)] => Some([a, b]),
            _ => None,
        };

        Ok(Self {
            parent_T_joint,
            axis,
            flange_T_tcp: Isometry3::translation(0.0, 0.0, config.tcp_offset_m),
            limits,
            variant,
            fingers,
        })
    }

    /// The zero variant this model was built for.
    pub fn zero_variant(&self) -> ZeroVariant {
        self.variant
    }

    /// Joint limits from the URDF, firmware coordinates.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The TCP in the flange frame.
    pub fn flange_T_tcp(&self) -> &Isometry3<f64> {
        &self.flange_T_tcp
    }

    /// The finger joints (URDF joint7 and joint8), if the URDF has a gripper.
    pub fn fingers(&self) -> Option<&[FingerJoint; 2]> {
        self.fingers.as_ref()
    }

    /// Every link frame, the TCP and the joint axes at firmware angles `q_fw_rad`, in the frame that
    /// `world_T_base` maps into (pass the identity for the arm's base frame).
    pub fn frames(&self, q_fw_rad: &[f64; JOINT_COUNT], world_T_base: &Isometry3<f64>) -> ArmFrames {
        let mut world_T_link = [*world_T_base; JOINT_COUNT + 1];
        let mut joint_axis_world = [Vector3::zeros(); JOINT_COUNT];
        let mut joint_origin_world = [Point3::origin(); JOINT_COUNT];
        for i in 0..JOINT_COUNT {
            let world_T_joint = world_T_link[i] * self.parent_T_joint[i];
            joint_axis_world[i] = world_T_joint.rotation * self.axis[i].into_inner();
            joint_origin_world[i] = Point3::from(world_T_joint.translation.vector);
            world_T_link[i + 1] = world_T_joint * UnitQuaternion::from_axis_angle(&self.axis[i], q_fw_rad[i]);
        }
        let world_T_tcp = world_T_link[JOINT_COUNT] * self.flange_T_tcp;
        ArmFrames { world_T_link, world_T_tcp, joint_axis_world, joint_origin_world }
    }

    /// The flange (link6) in the arm's base frame.
    pub fn base_T_flange(&self, q_fw_rad: &[f64; JOINT_COUNT]) -> Isometry3<f64> {
        let mut base_T_link = Isometry3::identity();
        for ((parent_T_joint, axis), q) in self.parent_T_joint.iter().zip(&self.axis).zip(q_fw_rad) {
            base_T_link = base_T_link * parent_T_joint * UnitQuaternion::from_axis_angle(axis, *q);
        }
        base_T_link
    }

    /// The TCP in the arm's base frame.
    pub fn base_T_ee(&self, q_fw_rad: &[f64; JOINT_COUNT]) -> Isometry3<f64> {
        self.base_T_flange(q_fw_rad) * self.flange_T_tcp
    }
}

/// The kinematic state of one arm at one configuration, in one frame (world, or base for the identity).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmFrames {
    /// Link frames in [`LinkId::ALL`] order; `world_T_link[0]` is `world_T_base`.
    pub world_T_link: [Isometry3<f64>; JOINT_COUNT + 1],
    /// The TCP.
    pub world_T_tcp: Isometry3<f64>,
    /// Joint i's unit axis.
    pub joint_axis_world: [Vector3<f64>; JOINT_COUNT],
    /// A point on joint i's axis (the joint frame's origin).
    pub joint_origin_world: [Point3<f64>; JOINT_COUNT],
}

impl ArmFrames {
    /// A link's frame.
    pub fn world_T(&self, link: LinkId) -> &Isometry3<f64> {
        &self.world_T_link[link.index()]
    }

    /// The 6×6 geometric Jacobian of the TCP: rows 0..3 the linear velocity of the TCP point, rows 3..6 the
    /// angular velocity, both in this frame, per firmware joint rate.
    pub fn tcp_jacobian(&self) -> Matrix6<f64> {
        let p = Point3::from(self.world_T_tcp.translation.vector);
        let mut j = Matrix6::zeros();
        for i in 0..JOINT_COUNT {
            let z = self.joint_axis_world[i];
            let v = z.cross(&(p - self.joint_origin_world[i]));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }

    /// The 3×6 Jacobian of the velocity of point `p_world`, rigidly attached to `link`, per firmware joint
    /// rate. Columns of joints that do not move the link are zero.
    pub fn point_jacobian(&self, link: LinkId, p_world: &Point3<f64>) -> Matrix3x6<f64> {
        let mut j = Matrix3x6::zeros();
        for i in 0..link.index() {
            let v = self.joint_axis_world[i].cross(&(p_world - self.joint_origin_world[i]));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        }
        j
    }
}

/// Places one arm's 3×6 point Jacobian into the two-arm 3×12 layout (left columns 0..6, right 6..12).
pub fn two_arm_point_jacobian(arm: ArmSide, j: &Matrix3x6<f64>) -> SMatrix<f64, 3, 12> {
    let mut out = SMatrix::<f64, 3, 12>::zeros();
    out.fixed_view_mut::<3, 6>(0, arm.first_column()).copy_from(j);
    out
}

/// Where the arms and the third-person camera sit: both arms in one world frame, the camera through one
/// `cam_T_world` (SPEC §3: `cam_T_ee = cam_T_world · world_T_base · base_T_ee(q)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Workcell {
    /// Each arm's base in the world, indexed by [`ArmSide::index`].
    pub world_T_base: [Isometry3<f64>; 2],
    /// The world in the third-person camera's frame (OpenCV axes).
    pub cam_T_world: Isometry3<f64>,
}

impl Workcell {
    /// One arm's base in the world.
    pub fn world_T_base(&self, arm: ArmSide) -> &Isometry3<f64> {
        &self.world_T_base[arm.index()]
    }

    /// One arm's base in the camera frame.
    pub fn cam_T_base(&self, arm: ArmSide) -> Isometry3<f64> {
        self.cam_T_world * self.world_T_base[arm.index()]
    }

    /// A TCP pose from the arm's base frame into the camera frame.
    pub fn cam_T_ee(&self, arm: ArmSide, base_T_ee: &Isometry3<f64>) -> Isometry3<f64> {
        self.cam_T_base(arm) * base_T_ee
    }

    /// Both arms' frames in the world at firmware angles `q_fw_rad` (indexed by [`ArmSide::index`]).
    pub fn frames(&self, model: &ArmModel, q_fw_rad: &[[f64; JOINT_COUNT]; 2]) -> [ArmFrames; 2] {
        [model.frames(&q_fw_rad[0], &self.world_T_base[0]), model.frames(&q_fw_rad[1], &self.world_T_base[1])]
    }
}
