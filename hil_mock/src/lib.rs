//! Hardware-in-the-loop mock: simulated PiPER followers and leaders that speak the real CAN protocol, with fault injection.
//!
//! - [`firmware`]: one follower's main controller (feedback, queries, enable, MOVE J, e-stop, reset).
//! - [`leader`]: a leader that emits its own control frames from a script.
//! - [`dh`]: the arm's own forward kinematics (the protocol's DH table) for the reported end pose.
//! - [`faults`]: the fault kinds of SPEC section 7 and how each reaches the frames.
//! - [`world`]: the workcell: arms on their buses, contact, the frame log. Clocks are
//!   `hvla_drivers::time` (`SimClock` for deterministic runs, `MonotonicClock` for wall-clock runs).
//! - [`socketcand_server`]: the world's buses over socketcand (`hvla mock --listen`), and
//!   [`socketcand_server::MockServer`], the world stepped on its own thread and served.
//! - [`camera`]: the synthetic cameras (`cam_high` and the two wrist cameras) behind
//!   `hvla_drivers::camera::Camera`, rendered from the arms' joint angles.

// Frame names follow `a_T_b` (pose of b in a), as in SPEC section 3.
#![allow(non_snake_case)]

pub mod camera;
pub mod contact;
pub mod dh;
pub mod faults;
pub mod firmware;
pub mod leader;
pub mod socketcand_server;
pub mod world;
