//! The safety projection QP: the 200 Hz clarabel problem that keeps every command inside the limits and away from collisions (SPEC section 5).
