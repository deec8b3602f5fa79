//! The per-waypoint IK QP that turns a 16-step two-arm chunk of pose targets into joint waypoints (SPEC section 5, "Preparation").
