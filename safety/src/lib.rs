//! Safety layer: kinematics from the URDF, joint limits, the clarabel QPs for IK and collision-avoidance projection, and the watchdogs.
//!
//! Frame names follow `a_T_b` (pose of b in a), as in SPEC §3; the capital `T` is deliberate.
#![allow(non_snake_case)]

pub mod collision;
pub mod firmware;
pub mod ik;
pub mod kinematics;
pub mod projection;
pub mod supervisor;
