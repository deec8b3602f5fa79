//! The mock's contact detection: the followers' capsules grown by a margin (5 mm by default), against each other and the table.
//!
//! The geometry is configured separately from hvla's: by default hvla's capsules plus 5 mm, so the
//! mock reports contact (status 0x07, counted) only where hvla's own collision rows should already
//! have stopped the arms. Link positions use hvla's URDF chain (the mock has no other model of the
//! link shapes); the reported end pose does not ([`crate::dh`]).

use hvla_safety::collision::{
    CandidateBuffer, CollisionConfig, CollisionConfigError, CollisionScene, PairClass, PairNormals,
};
use hvla_safety::kinematics::{
    ArmModel, ArmSide, KinematicsConfig, KinematicsError, Workcell, ZeroVariant, bundled_urdf_path,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::world::ContactModel;

/// How the mock sees the workcell.
#[derive(Debug, Clone)]
pub struct ContactConfig {
    /// Added to every capsule and finger radius.
    pub margin_m: f64,
    /// The shapes before the margin (hvla's by default).
    pub collision: CollisionConfig,
    /// Both arms' bases in the world, left then right.
    pub world_T_base: [Isometry3<f64>; 2],
    /// The firmware's J2/J3 zero (the arms' real geometry).
    pub zero_variant: ZeroVariant,
    /// Jaw opening used for the finger capsules (the mock does not pass the stroke through yet).
    pub gripper_stroke_m: [f64; 2],
}

/// The Cobot Magic layout hvla's defaults assume: two arms 0.6 m apart, facing the same way (+x).
pub fn default_world_T_base() -> [Isometry3<f64>; 2] {
    [
        Isometry3::from_parts(Translation3::new(0.0, 0.3, 0.0), UnitQuaternion::identity()),
        Isometry3::from_parts(Translation3::new(0.0, -0.3, 0.0), UnitQuaternion::identity()),
    ]
}

impl Default for ContactConfig {
    fn default() -> Self {
        ContactConfig {
            margin_m: 0.005,
            collision: CollisionConfig::default(),
            world_T_base: default_world_T_base(),
            zero_variant: ZeroVariant::Shifted2Deg,
            gripper_stroke_m: [0.0; 2],
        }
    }
}

/// Why the contact model could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum ContactError {
    Kinematics(KinematicsError),
    Collision(CollisionConfigError),
}

impl std::fmt::Display for ContactError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ContactError::Kinematics(e) => write!(f, "hil_mock contact model: {e}"),
            ContactError::Collision(e) => write!(f, "hil_mock contact geometry: {e}"),
        }
    }
}

impl std::error::Error for ContactError {}

/// Capsule contact between the followers, with themselves and with the table.
pub struct CapsuleContact {
    model: ArmModel,
    workcell: Workcell,
    scene: CollisionScene,
    normals: PairNormals,
    candidates: Box<CandidateBuffer<512>>,
    gripper_stroke_m: [f64; 2],
    /// The smallest surface distance seen in the last call, per arm, m (negative = contact).
    pub min_distance_m: [f64; 2],
}

impl std::fmt::Debug for CapsuleContact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CapsuleContact").field("min_distance_m", &self.min_distance_m).finish_non_exhaustive()
    }
}

impl CapsuleContact {
    pub fn new(config: &ContactConfig) -> Result<CapsuleContact, ContactError> {
        let model = ArmModel::from_urdf_file(bundled_urdf_path(), config.zero_variant, &KinematicsConfig::default())
            .map_err(ContactError::Kinematics)?;
        let mut geometry = config.collision.clone();
        let caps = &mut geometry.capsules;
        for c in [
            &mut caps.base_link,
            &mut caps.link1,
            &mut caps.link2,
            &mut caps.link3,
            &mut caps.link4,
            &mut caps.link5,
            &mut caps.link6,
            &mut caps.gripper,
        ] {
            c.radius_m += config.margin_m;
        }
        geometry.finger_radius_m += config.margin_m;
        let scene = CollisionScene::new(&geometry, &model).map_err(ContactError::Collision)?;
        let normals = scene.new_pair_normals();
        // The cam frame does not matter for contact.
        let workcell = Workcell { world_T_base: config.world_T_base, cam_T_world: Isometry3::identity() };
        Ok(CapsuleContact {
            model,
            workcell,
            scene,
            normals,
            candidates: Box::new(CandidateBuffer::new()),
            gripper_stroke_m: config.gripper_stroke_m,
            min_distance_m: [f64::INFINITY; 2],
        })
    }
}

impl ContactModel for CapsuleContact {
    fn contacts(&mut self, left_q_rad: &[f64; 6], right_q_rad: &[f64; 6]) -> [bool; 2] {
        let frames = self.workcell.frames(&self.model, &[*left_q_rad, *right_q_rad]);
        self.scene.query(&frames, &self.gripper_stroke_m, &mut self.normals, &mut self.candidates);
        let mut touching = [false; 2];
        self.min_distance_m = [f64::INFINITY; 2];
        for c in self.candidates.as_slice() {
            // The workspace box is hvla's rule, not a physical thing to touch.
            if c.class == PairClass::Workspace {
                continue;
            }
            let mut arms = [Some(c.link_a.arm), c.link_b.map(|l| l.arm)];
            if arms[0] == arms[1] {
                arms[1] = None;
            }
            for arm in arms.into_iter().flatten() {
                let i = match arm {
                    ArmSide::Left => 0,
                    ArmSide::Right => 1,
                };
                self.min_distance_m[i] = self.min_distance_m[i].min(c.distance_m);
                if c.distance_m < 0.0 {
                    touching[i] = true;
                }
            }
        }
        touching
    }
}
