//! The gripper command of one arm (SPEC section 5 "Gripper"): the policy's binary signal, a dwell, and the effort cap.

use hvla_drivers::protocol::GripperCode;

/// The numbers the gripper logic needs, resolved at start-up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperSettings {
    /// g ≥ this → open.
    pub threshold: f64,
    /// The open stroke (config `gripper.open_m`, else the arm's max stroke from 0x47E), m.
    pub open_m: f64,
    /// The effort when closing (and holding), capped by `max_effort_n_m`, N·m.
    pub close_effort_n_m: f64,
    /// A change needs this long in the new state, ns.
    pub min_dwell_ns: u64,
}

/// The command sent to one gripper each tick (0x159 code 0x01).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperCommand {
    pub stroke_m: f64,
    pub effort_n_m: f64,
    pub code: GripperCode,
}

/// One gripper's state on the control thread.
#[derive(Clone, Copy, Debug)]
pub struct GripperState {
    settings: GripperSettings,
    command: GripperCommand,
    /// Whether the current command is the open one (`None` until the policy first commands it).
    open: Option<bool>,
    last_change_ns: u64,
}

impl GripperState {
    /// Holding `stroke_m` (the measured stroke at enable).
    pub fn new(settings: GripperSettings, stroke_m: f64) -> GripperState {
        GripperState {
            settings,
            command: GripperCommand { stroke_m, effort_n_m: settings.close_effort_n_m, code: GripperCode::Enable },
            open: None,
            last_change_ns: 0,
        }
    }

    /// Hold `stroke_m` from now on (after enabling).
    pub fn hold(&mut self, stroke_m: f64, t_ns: u64) {
        self.command.stroke_m = stroke_m;
        self.open = None;
        self.last_change_ns = t_ns;
    }

    /// Follow the policy's gripper signal `g` (1 = open) at `t_ns`, respecting the dwell.
    pub fn follow(&mut self, g: f64, t_ns: u64) {
        let want_open = g >= self.settings.threshold;
        if self.open == Some(want_open) {
            return;
        }
        // The first command after holding may change at once; later changes need the dwell.
        if self.open.is_some() && t_ns.saturating_sub(self.last_change_ns) < self.settings.min_dwell_ns {
            return;
        }
        self.open = Some(want_open);
        self.last_change_ns = t_ns;
        self.command.stroke_m = if want_open { self.settings.open_m } else { 0.0 };
    }

    /// Teleop: the leader's stroke and effort as they are (already mapped and capped by the caller); the policy's
    /// binary state and dwell do not apply to a hand on a handle.
    pub fn follow_stroke(&mut self, stroke_m: f64, effort_n_m: f64) {
        self.command.stroke_m = stroke_m;
        self.command.effort_n_m = effort_n_m;
        self.open = None;
    }

    /// The open stroke, m.
    pub fn open_m(&self) -> f64 {
        self.settings.open_m
    }

    /// The command to send this tick.
    pub fn command(&self) -> GripperCommand {
        self.command
    }

    /// The commanded binary state as the policy's `g` (1 open), for the observation.
    pub fn commanded_g(&self) -> f64 {
        match self.open {
            Some(true) => 1.0,
            Some(false) => 0.0,
            None => {
                if self.command.stroke_m >= 0.5 * self.settings.open_m {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> GripperSettings {
        GripperSettings { threshold: 0.5, open_m: 0.07, close_effort_n_m: 1.0, min_dwell_ns: 300_000_000 }
    }

    #[test]
    fn thresholds_and_dwell() {
        let mut g = GripperState::new(settings(), 0.03);
        assert_eq!(g.command().stroke_m, 0.03);
        g.follow(0.9, 1_000);
        assert_eq!(g.command().stroke_m, 0.07);
        // Within the dwell a change is refused.
        g.follow(0.1, 100_000_000);
        assert_eq!(g.command().stroke_m, 0.07);
        g.follow(0.1, 400_000_000);
        assert_eq!(g.command().stroke_m, 0.0);
        assert_eq!(g.command().effort_n_m, 1.0);
        assert_eq!(g.commanded_g(), 0.0);
        g.follow(0.5, 800_000_000);
        assert_eq!(g.command().stroke_m, 0.07, "g = threshold opens");
    }
}
