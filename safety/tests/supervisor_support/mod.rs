//! Shared helpers for the supervisor tests: a healthy input, and a rig that steps a supervisor in simulated time.
#![allow(dead_code)]

use hvla_safety::supervisor::{
    ArmInput, CommissioningProfile, EnableReport, OperatorCommand, State, Supervisor, SupervisorConfig,
    SupervisorInput, SupervisorOutput,
};

/// One control tick at 200 Hz.
pub const TICK_NS: u64 = 5_000_000;
pub const MS: u64 = 1_000_000;

/// A held pose away from the limits (the rest pose sits on the J2/J3 limits).
pub const POSE_RAD: [f64; 6] = [0.1, 0.8, -0.9, 0.2, 0.3, -0.1];

/// One follower as a healthy, enabled, holding arm reports it.
pub fn healthy_arm() -> ArmInput {
    ArmInput {
        joint_feedback_age_ns: Some(2 * MS),
        motor_feedback_age_ns: Some(2 * MS),
        q_meas_rad: POSE_RAD,
        q_cmd_rad: POSE_RAD,
        qd_cmd_rad_s: [0.0; 6],
        motor_position_rad: POSE_RAD,
        current_a: [0.3; 6],
        control_mode: 0x01,
        arm_status: 0x00,
        angle_limit_bits: 0,
        comm_error_bits: 0,
        driver_status: [0x40; 6],
        gripper_status: 0xC0,
        ..ArmInput::default()
    }
}

pub fn healthy_input() -> SupervisorInput {
    SupervisorInput { arms: [healthy_arm(), healthy_arm()], ..SupervisorInput::default() }
}

/// A supervisor, its clock and the input that is repeated every tick unless a test changes it.
pub struct Rig {
    pub sup: Supervisor,
    pub t_ns: u64,
    pub input: SupervisorInput,
}

impl Rig {
    pub fn new() -> Self {
        Self::with(SupervisorConfig::default(), None)
    }

    pub fn with(config: SupervisorConfig, profile: Option<CommissioningProfile>) -> Self {
        Self { sup: Supervisor::new(config, profile).unwrap(), t_ns: 1_000_000_000, input: healthy_input() }
    }

    pub fn state(&self) -> State {
        self.sup.state()
    }

    /// Steps at the current time with the current input (operator command and enable reports are one-shot).
    pub fn step_now(&mut self) -> SupervisorOutput {
        self.input.t_ns = self.t_ns;
        let out = *self.sup.step(&self.input);
        self.input.operator = None;
        out
    }

    /// Advances by `dt_ns`, then steps.
    pub fn step_after(&mut self, dt_ns: u64) -> SupervisorOutput {
        self.t_ns += dt_ns;
        self.step_now()
    }

    /// One 5 ms tick.
    pub fn tick(&mut self) -> SupervisorOutput {
        self.step_after(TICK_NS)
    }

    /// Ticks for `duration_ns` and returns the last output.
    pub fn run_for(&mut self, duration_ns: u64) -> SupervisorOutput {
        let end = self.t_ns + duration_ns;
        let mut out = self.tick();
        while self.t_ns < end {
            out = self.tick();
        }
        out
    }

    pub fn op(&mut self, cmd: OperatorCommand) -> SupervisorOutput {
        self.input.operator = Some(cmd);
        self.tick()
    }

    /// Disabled → Enabling → Holding.
    pub fn enter_holding(&mut self) {
        assert_eq!(self.op(OperatorCommand::Start).state, State::Enabling);
        self.input.enable = [EnableReport::Done; 2];
        assert_eq!(self.tick().state, State::Holding);
        self.input.enable = [EnableReport::Pending; 2];
    }

    /// ... → Running.
    pub fn enter_running(&mut self) {
        self.enter_holding();
        let out = self.op(OperatorCommand::Start);
        assert_eq!(out.state, State::Running, "{:?}", out.command_refused);
    }
}

/// The reasons of a tick's events.
pub fn reasons(out: &SupervisorOutput) -> Vec<(hvla_safety::supervisor::ArmTag, hvla_safety::supervisor::Reason)> {
    out.events.as_slice().iter().map(|e| (e.arm, e.reason)).collect()
}
