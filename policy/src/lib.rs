//! Policy side: the camera-centric action space, the model contract, key-action labels, chunk and observation types, backends, the frame store and the runner.
//!
//! This crate depends on no other hvla crate: it takes poses (`base_T_ee` as [`nalgebra::Isometry3`])
//! and images, never joints to interpret, and every time is a plain `t_ns: u64` on the daemon's one
//! monotonic clock. The daemon wires it to the drivers (frames, joint state) and to `safety::ik`
//! (through [`prepare::ChunkPreparer`]).
//!
//! Modules, in data-flow order:
//! - [`action`]: the 7-D `u` per arm, the 14-D vector, frames, Euler angles, deltas and their integration.
//! - [`normalize`]: q01/q99 normalization with masks, un-normalization with gripper thresholding.
//! - [`contract`]: `model_contract.json`, parsed and checked against config, calibration and dataset.
//! - [`labels`]: key-action labels from gripper transitions, per arm, per episode.
//! - [`observation`]: camera frames, joint state and the [`observation::Observation`] handed to a backend.
//! - [`frames`]: the frame store and the observation builder (state interpolated at t_obs).
//! - [`backbone`]: the [`backbone::Backbone`] trait (observation → f_cog, f_cls, wrist features) and the test backbone.
//! - [`chunk`]: the backend's raw reply, the validated [`chunk::Chunk`], the [`chunk::PolicyBackend`] trait.
//! - [`prepare`]: chunk validation, pose targets in the base frame, the [`prepare::ChunkPreparer`] trait.
//! - [`handoff`]: the lock-free, allocation-free hand-off of the prepared chunk to the control thread.
//! - [`latency`]: p50/p95 over the last queries, cold start excluded.
//! - [`runner`]: the policy runner thread (trigger, observe, infer, validate, prepare, hand off).
//! - [`backends`]: `replay` and `demo` (no model), and `remote` (an openpi websocket policy server).
//! - [`pnp`]: camera extrinsics from gripper points and their pixels (`hvla calibrate`), one arm or both.
//! - `hvla` (feature `heads`, on by default): the embedded H-VLA heads in candle (KAM, MPM,
//!   DDIM with CFG, the adaptive ensemble).

// Frame names keep their capital T (`cam_T_base`, `base_T_ee`): the house convention, read a_T_b.
#![allow(non_snake_case)]

pub mod action;
pub mod backbone;
pub mod backends;
pub mod chunk;
pub mod contract;
pub mod frames;
pub mod handoff;
#[cfg(feature = "heads")]
pub mod hvla;
pub mod labels;
pub mod latency;
pub mod normalize;
pub mod observation;
pub mod pnp;
pub mod prepare;
pub mod runner;

use serde::{Deserialize, Serialize};

/// Steps per chunk, H (SPEC section 3). Fixed at compile time so chunks and the hand-off are plain
/// arrays that never allocate; the model contract must say the same ([`contract`] checks it).
pub const CHUNK_STEPS: usize = 16;
/// Length of one arm's `u = [x, y, z, roll, pitch, yaw, g]`.
pub const ARM_DIM: usize = 7;
/// Length of the two-arm vector `[u_left, u_right]`.
pub const ACTION_DIM: usize = 14;
/// Joints per PiPER arm (the gripper is not a joint here).
pub const ARM_JOINTS: usize = 6;
/// Where the two grippers sit in the 14-D vector (index 6 of each arm's block).
pub const GRIPPER_INDICES: [usize; 2] = [6, 13];

/// One arm's 7-D vector `[x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad, g]`.
pub type ArmVector = [f64; ARM_DIM];
/// The two-arm vector `[u_left, u_right]` (left first, as in every recorded column).
pub type DualVector = [f64; ACTION_DIM];
/// One arm's joint positions, firmware coordinates.
pub type ArmJoints = [f64; ARM_JOINTS];

/// Which follower arm. Left and right as seen from behind the robot (SPEC section 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arm {
    Left,
    Right,
}

impl Arm {
    /// Both arms, left first (the order of every two-arm array in this crate).
    pub const BOTH: [Arm; 2] = [Arm::Left, Arm::Right];

    /// 0 for left, 1 for right: the index into `[_; 2]` arrays.
    pub const fn index(self) -> usize {
        match self {
            Arm::Left => 0,
            Arm::Right => 1,
        }
    }

    /// `"left"` / `"right"`, as in reports and events.
    pub const fn name(self) -> &'static str {
        match self {
            Arm::Left => "left",
            Arm::Right => "right",
        }
    }
}

impl core::fmt::Display for Arm {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}
