//! The supervisor: watchdogs, the pair's state machine, start-up gating and shutdown decisions, as pure logic with time passed in.
