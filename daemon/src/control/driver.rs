//! Drives the control loop period after period: absolute deadlines, deadline-miss detection, operator commands from a lock-free inbox, and the end of the run.

use hvla_drivers::time::MonoTime;
use hvla_safety::supervisor::{Exit, Motion, OperatorCommand};

use super::ControlLoop;
use super::pacer::Pacer;

/// A command for the control thread from the rest of the daemon (operator API, signals, the run script).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LoopCommand {
    /// A supervisor command.
    Operator(OperatorCommand),
    /// The speed override (the chunk clock's rate), 0.1–1.0.
    Speed(f64),
    /// A teleop command for one arm (0 left, 1 right) or both.
    Teleop(crate::teleop::TeleopCommand, Option<usize>),
    /// Send the leaders home (0x191), then back to drag.
    HomeLeaders,
}

/// How many ticks the loop keeps running after the supervisor decided the exit: the disable frames (exit 0) or
/// the hold target (exit 3) are repeated a little so they surely reach the arms.
pub const TICKS_AFTER_EXIT: u32 = 20;

/// How a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunEnd {
    /// The supervisor's exit (None: stopped by `max_ticks`).
    pub exit: Option<Exit>,
    /// Ticks run.
    pub ticks: u64,
}

/// Runs ticks until the supervisor's exit (plus [`TICKS_AFTER_EXIT`]) or `max_ticks`. `inbox` is polled once per
/// tick (at most one operator command per tick; a speed change is applied at once). Allocation-free per tick
/// (the pacer's own work aside: the simulated one steps the world).
pub fn run_ticks(
    ctl: &mut ControlLoop,
    pacer: &mut dyn Pacer,
    inbox: &mut rtrb::Consumer<LoopCommand>,
    max_ticks: Option<u64>,
) -> RunEnd {
    let period_ns = (ctl.s.dt_s * 1e9).round() as u64;
    let mut deadline = MonoTime::from_nanos(pacer.now().as_nanos() + period_ns);
    let mut missed = false;
    let mut after_exit = 0u32;
    let mut ticks = 0u64;
    loop {
        let now = pacer.wait_until(deadline);
        let mut operator = None;
        while operator.is_none() {
            match inbox.pop() {
                Ok(LoopCommand::Operator(cmd)) => operator = Some(cmd),
                Ok(LoopCommand::Speed(s)) => {
                    // Out of range is refused by the executor and the operator API already said so.
                    let _ = ctl.set_speed_scale(s);
                }
                Ok(LoopCommand::Teleop(cmd, arm)) => ctl.teleop_command(cmd, arm),
                Ok(LoopCommand::HomeLeaders) => ctl.request_leader_home(),
                Err(_) => break,
            }
        }
        ctl.tick(now, operator, missed);
        let done_ns = pacer.now().as_nanos();
        ctl.record.compute_ns = done_ns.saturating_sub(now.as_nanos());
        ctl.record.wake_late_ns = now.as_nanos().saturating_sub(deadline.as_nanos());
        ctl.publish_record();
        ticks += 1;
        // The next deadline; a tick that ended past it is a deadline miss, and the grid skips ahead rather than
        // bursting ticks to catch up.
        let next = deadline.as_nanos() + period_ns;
        missed = done_ns > next;
        deadline = MonoTime::from_nanos(if missed { done_ns.div_ceil(period_ns) * period_ns } else { next });
        let exit = ctl.supervisor_output().exit;
        if exit.is_some() {
            after_exit += 1;
            let settled = ctl.record.motion == Motion::Disable || exit.is_some_and(|e| e.arms_still_powered());
            if settled && after_exit >= TICKS_AFTER_EXIT {
                return RunEnd { exit, ticks };
            }
        }
        if max_ticks.is_some_and(|m| ticks >= m) {
            return RunEnd { exit, ticks };
        }
    }
}
