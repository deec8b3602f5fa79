//! The follower arm driver: feedback aggregation, the frames hvla sends, and start-up that cannot move the arm.
//!
//! The driver has no threads of its own (the bus has its RX thread) and allocates nothing per tick:
//! the control thread feeds it frames and steps its sequences.

pub mod commands;
pub mod feedback;
pub mod startup;

pub use commands::{CommandError, FollowerCommand, TxBatch, push_tick_commands};
pub use feedback::{EndPose, FeedbackCounters, FirmwareJointLimits, FollowerFeedback, JointState, Stamped};
pub use startup::{
    EnableConfig, EnableError, EnableGate, EnableSequence, Holding, LimitsError, NoGate, QueryConfig, QueryResults,
    QueryTimeout, ResetConfirmation, ResetSequence, StartupQueries, Step, hard_limits, push_emergency_stop,
};
