//! Hardware-in-the-loop mock: simulated PiPER followers and leaders that speak the real CAN protocol, with fault injection.
//!
//! - [`firmware`]: one follower's main controller (feedback, queries, enable, MOVE J, e-stop, reset).
//! - [`leader`]: a leader that emits its own control frames from a script.
//! - [`dh`]: the arm's own forward kinematics (the protocol's DH table) for the reported end pose.
//! - [`faults`]: the fault kinds of SPEC section 7 and how each reaches the frames.
//! - [`world`]: the workcell: arms on their buses, contact, the frame log. Clocks are
//!   `hvla_drivers::time` (`SimClock` for deterministic runs, `MonotonicClock` for wall-clock runs).

// Frame names follow `a_T_b` (pose of b in a), as in SPEC section 3.
#![allow(non_snake_case)]

pub mod contact;
pub mod dh;
pub mod faults;
pub mod firmware;
pub mod leader;
pub mod world;
