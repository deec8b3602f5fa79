//! Every transition of the pair's state machine, the operator commands, and the shutdown decisions (SPEC §5
//! "States", "Entering Holding", "Shutdown").

mod supervisor_support;

use hvla_safety::supervisor::{
    ALLOWED_TRANSITIONS, Action, ArmTag, BusHealth, EnableReport, Exit, Motion, OperatorCommand, Reason, RefusalWhy,
    ShutdownConfig, State, SupervisorConfig, SupervisorOutput,
};
use supervisor_support::{MS, Rig};

fn transition(out: &SupervisorOutput) -> (State, State, ArmTag, Reason, Option<Action>) {
    let t = out.transition.unwrap_or_else(|| panic!("expected a transition in state {}", out.state));
    assert!(t.from.can_become(t.to));
    (t.from, t.to, t.arm, t.reason, t.action)
}

#[test]
fn the_allowed_table_has_no_duplicates_and_no_self_loops() {
    for (i, &(a, b)) in ALLOWED_TRANSITIONS.iter().enumerate() {
        assert_ne!(a, b);
        assert!(!ALLOWED_TRANSITIONS[i + 1..].contains(&(a, b)), "{a} → {b} twice");
    }
    // Every state is reachable and can be left.
    for &s in State::ALL {
        assert!(ALLOWED_TRANSITIONS.iter().any(|&(_, b)| b == s), "{s} unreachable");
        assert!(ALLOWED_TRANSITIONS.iter().any(|&(a, _)| a == s), "{s} is a dead end");
    }
    // Faulted never disables or parks by itself; EmergencyStopped only re-enables.
    assert!(!State::Faulted.can_become(State::Parking));
    assert_eq!(ALLOWED_TRANSITIONS.iter().filter(|&&(a, _)| a == State::EmergencyStopped).count(), 1);
}

#[test]
fn start_enables_and_both_arms_must_finish_entering_holding() {
    let mut r = Rig::new();
    assert_eq!(r.tick().motion, Motion::Nothing);
    let out = r.op(OperatorCommand::Start);
    assert_eq!(transition(&out), (State::Disabled, State::Enabling, ArmTag::None, Reason::OperatorStart, None));
    assert_eq!(out.motion, Motion::Enable { reset_first: false });
    r.input.enable = [EnableReport::Done, EnableReport::Pending];
    assert_eq!(r.tick().state, State::Enabling);
    r.input.enable = [EnableReport::Done; 2];
    let out = r.tick();
    assert_eq!(transition(&out), (State::Enabling, State::Holding, ArmTag::None, Reason::Enabled, None));
    assert_eq!((out.motion, out.protective_stop), (Motion::Hold, None));
}

#[test]
fn a_gating_refusal_returns_to_disabled_and_a_failure_after_sending_faults() {
    let mut r = Rig::new();
    r.op(OperatorCommand::Start);
    r.input.enable = [EnableReport::Pending, EnableReport::Refused(Reason::ZeroVariantMismatch)];
    let out = r.tick();
    assert_eq!(
        transition(&out),
        (State::Enabling, State::Disabled, ArmTag::Right, Reason::ZeroVariantMismatch, Some(Action::RefuseEnable))
    );
    let e = out.events.as_slice();
    assert_eq!(
        (e[0].arm, e[0].reason, e[0].action),
        (ArmTag::Right, Reason::ZeroVariantMismatch, Action::RefuseEnable)
    );
    assert_eq!(out.motion, Motion::Nothing);

    let mut r = Rig::new();
    r.op(OperatorCommand::Start);
    r.input.enable = [EnableReport::Failed(Reason::EnableTimeout), EnableReport::Done];
    let out = r.tick();
    assert_eq!(
        transition(&out),
        (State::Enabling, State::Faulted, ArmTag::Left, Reason::EnableTimeout, Some(Action::Fault))
    );
    assert_eq!(out.motion, Motion::Stop, "the arms may be powered: keep holding");
}

#[test]
fn a_dead_link_while_enabling_faults_and_an_estop_wins() {
    let mut r = Rig::new();
    r.op(OperatorCommand::Start);
    r.input.arms[0].bus = BusHealth::BusOff;
    assert_eq!(transition(&r.tick()).1, State::Faulted);

    let mut r = Rig::new();
    r.op(OperatorCommand::Start);
    let out = r.op(OperatorCommand::Estop);
    assert_eq!(
        transition(&out),
        (State::Enabling, State::EmergencyStopped, ArmTag::None, Reason::OperatorEstop, Some(Action::Estop))
    );
    assert_eq!(out.send_firmware_estop, [true, true]);
}

#[test]
fn estop_from_disabled_holding_running_stopping_parking_and_faulted() {
    type Setup = fn(&mut Rig);
    let setups: [(State, Setup); 6] = [
        (State::Disabled, |_| {}),
        (State::Holding, |r| r.enter_holding()),
        (State::Running, |r| r.enter_running()),
        (State::Stopping, |r| {
            r.enter_running();
            r.input.arms[0].qd_cmd_rad_s[0] = 0.5;
            r.op(OperatorCommand::Stop);
        }),
        (State::Parking, |r| {
            r.enter_holding();
            r.op(OperatorCommand::Park);
        }),
        (State::Faulted, |r| {
            r.enter_running();
            r.input.arms[0].bus = BusHealth::Down;
            r.tick();
        }),
    ];
    for (state, setup) in setups {
        let mut r = Rig::new();
        setup(&mut r);
        assert_eq!(r.state(), state);
        let out = r.op(OperatorCommand::Estop);
        assert_eq!(
            transition(&out),
            (state, State::EmergencyStopped, ArmTag::None, Reason::OperatorEstop, Some(Action::Estop))
        );
        let e = out.events.as_slice().last().unwrap();
        assert_eq!((e.reason, e.action), (Reason::OperatorEstop, Action::Estop));
        assert_eq!(
            (out.motion, out.send_firmware_estop, out.write_flight_recorder),
            (Motion::Nothing, [true; 2], true)
        );
    }
}

#[test]
fn the_arms_estop_button_enters_emergency_stopped_from_every_powered_state() {
    for setup in [Rig::enter_holding as fn(&mut Rig), Rig::enter_running] {
        let mut r = Rig::new();
        setup(&mut r);
        let from = r.state();
        r.input.arms[0].arm_status = 0x01;
        let out = r.tick();
        assert_eq!(
            transition(&out),
            (from, State::EmergencyStopped, ArmTag::Left, Reason::EstopButton, Some(Action::Estop))
        );
        // The left arm reports its e-stop: only the right one still needs the frame.
        assert_eq!(r.tick().send_firmware_estop, [false, true]);
    }
}

#[test]
fn emergency_stopped_needs_reset_then_confirm_and_re_enables_with_the_reset_first() {
    let mut r = Rig::new();
    r.enter_running();
    r.op(OperatorCommand::Estop);
    for a in &mut r.input.arms {
        a.arm_status = 0x01;
    }
    let out = r.tick();
    assert_eq!((out.motion, out.send_firmware_estop), (Motion::Nothing, [false; 2]));
    let out = r.op(OperatorCommand::Start);
    assert_eq!(out.command_refused.unwrap().why, RefusalWhy::NotInThisState(State::EmergencyStopped));
    assert!(out.command_refused.unwrap().to_string().contains("confirm"));
    let out = r.op(OperatorCommand::Confirm);
    assert_eq!(out.command_refused.unwrap().why, RefusalWhy::NoResetPending);
    let out = r.op(OperatorCommand::Reset);
    assert_eq!(
        (out.state, out.awaiting_reset_confirmation, out.command_refused),
        (State::EmergencyStopped, true, None)
    );
    assert!(r.tick().awaiting_reset_confirmation, "still waiting");
    let out = r.op(OperatorCommand::Confirm);
    assert_eq!(
        transition(&out),
        (State::EmergencyStopped, State::Enabling, ArmTag::None, Reason::OperatorConfirm, None)
    );
    assert_eq!(out.motion, Motion::Enable { reset_first: true });
    // The arm still reports its e-stop until the reset frame lands: not an e-stop again.
    assert_eq!(r.tick().state, State::Enabling);
    for a in &mut r.input.arms {
        a.arm_status = 0x00;
    }
    r.input.enable = [EnableReport::Done; 2];
    assert_eq!(r.tick().state, State::Holding);

    // A second estop cancels a pending reset.
    let mut r = Rig::new();
    r.op(OperatorCommand::Estop);
    r.op(OperatorCommand::Reset);
    r.op(OperatorCommand::Estop);
    assert_eq!(r.op(OperatorCommand::Confirm).command_refused.unwrap().why, RefusalWhy::NoResetPending);
}

#[test]
fn operator_stop_decelerates_through_stopping_to_holding_and_start_resumes() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].qd_cmd_rad_s[3] = 0.8;
    let out = r.op(OperatorCommand::Stop);
    assert_eq!(
        transition(&out),
        (State::Running, State::Stopping, ArmTag::None, Reason::OperatorStop, Some(Action::ProtectiveStop))
    );
    let e = out.events.as_slice();
    assert_eq!((e[0].reason, e[0].action), (Reason::OperatorStop, Action::ProtectiveStop));
    assert!(out.freeze_gripper);
    // Not still yet (the stop is the daemon's Ruckig decelerating).
    r.input.arms[1].qd_cmd_rad_s[3] = 0.0011;
    assert_eq!(r.tick().state, State::Stopping);
    assert_eq!(r.op(OperatorCommand::Start).command_refused.unwrap().why, RefusalWhy::NotInThisState(State::Stopping));
    r.input.arms[1].qd_cmd_rad_s[3] = 0.0009;
    let out = r.tick();
    assert_eq!(transition(&out), (State::Stopping, State::Holding, ArmTag::None, Reason::Stopped, None));
    assert!(!out.freeze_gripper);
    assert_eq!(transition(&r.op(OperatorCommand::Start)).1, State::Running);
}

#[test]
fn faults_and_estops_during_stopping() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].qd_cmd_rad_s[0] = 0.5;
    r.op(OperatorCommand::Stop);
    r.input.arms[1].bus = BusHealth::BusOff;
    assert_eq!(
        transition(&r.tick()),
        (State::Stopping, State::Faulted, ArmTag::Right, Reason::BusOff, Some(Action::Fault))
    );
}

#[test]
fn shutdown_from_running_stops_parks_and_disables_at_the_park_pose() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].qd_cmd_rad_s[1] = 0.4;
    let out = r.op(OperatorCommand::Signal);
    assert_eq!(
        transition(&out),
        (State::Running, State::Stopping, ArmTag::None, Reason::Signal, Some(Action::ProtectiveStop))
    );
    assert_eq!(out.events.as_slice()[0].reason, Reason::Signal);
    r.input.arms[0].qd_cmd_rad_s[1] = 0.0;
    let out = r.tick();
    assert_eq!(transition(&out), (State::Stopping, State::Parking, ArmTag::None, Reason::Signal, None));
    assert_eq!((out.motion, out.exit), (Motion::Park, None));
    // The daemon's park planner moves the arms; 0.0201 rad away is not there yet.
    for a in &mut r.input.arms {
        a.q_meas_rad = [0.0201, 0.0, 0.0, -0.0199, 0.0, 0.0];
        a.q_cmd_rad = a.q_meas_rad;
    }
    assert_eq!(r.tick().state, State::Parking);
    for a in &mut r.input.arms {
        a.q_meas_rad = [0.0199, 0.0, 0.0, -0.0199, 0.0, 0.0];
        a.q_cmd_rad = a.q_meas_rad;
    }
    let out = r.tick();
    assert_eq!(transition(&out), (State::Parking, State::Disabled, ArmTag::None, Reason::Parked, None));
    assert_eq!((out.motion, out.exit), (Motion::Disable, Some(Exit { code: 0 })));
    // Disable is repeated until the daemon exits; the exit stays decided.
    let out = r.tick();
    assert_eq!((out.motion, out.exit), (Motion::Disable, Some(Exit { code: 0 })));
}

#[test]
fn shutdown_from_holding_parks_directly_and_a_transient_only_pauses_parking() {
    let mut r = Rig::new();
    r.enter_holding();
    let out = r.op(OperatorCommand::Park);
    assert_eq!(transition(&out), (State::Holding, State::Parking, ArmTag::None, Reason::OperatorPark, None));
    r.input.arms[1].joint_feedback_age_ns = Some(30 * MS);
    let out = r.tick();
    assert_eq!((out.state, out.motion), (State::Parking, Motion::Stop));
    let last = r.t_ns;
    r.input.arms[1].joint_feedback_age_ns = Some(2 * MS);
    assert_eq!(r.step_after(last + 499 * MS - r.t_ns).motion, Motion::Stop);
    assert_eq!(r.step_after(MS).motion, Motion::Park);
}

#[test]
fn a_lost_camera_or_a_panicked_thread_stops_the_policy_but_never_keeps_the_arms_from_parking() {
    type Set = fn(&mut Rig);
    let cases: [(Set, Reason); 2] = [
        (|r| r.input.camera_lost = true, Reason::CameraLost),
        (|r| r.input.thread_panicked = true, Reason::ThreadPanic),
    ];
    for (set, reason) in cases {
        let mut r = Rig::new();
        r.enter_running();
        set(&mut r);
        let out = r.tick();
        assert_eq!(transition(&out).3, reason, "the policy stops");
        assert_eq!(r.tick().state, State::Holding, "{reason}: the stop ends holding");
        // The condition stays (the camera thread is gone), yet a shutdown parks: parking needs neither.
        let out = r.op(OperatorCommand::Signal);
        assert_eq!(transition(&out), (State::Holding, State::Parking, ArmTag::None, Reason::Signal, None), "{reason}");
        for a in &mut r.input.arms {
            a.q_meas_rad = [0.0; 6];
            a.q_cmd_rad = a.q_meas_rad;
        }
        let out = r.tick();
        assert_eq!(transition(&out), (State::Parking, State::Disabled, ArmTag::None, Reason::Parked, None), "{reason}");
        assert_eq!(out.exit, Some(Exit { code: 0 }), "{reason}");
    }
}

#[test]
fn without_parking_a_shutdown_keeps_holding_and_exits_3() {
    let config = SupervisorConfig {
        shutdown: ShutdownConfig { park_enabled: false, ..ShutdownConfig::default() },
        ..SupervisorConfig::default()
    };
    let mut r = Rig::with(config.clone(), None);
    r.enter_holding();
    let out = r.op(OperatorCommand::Signal);
    assert_eq!((out.state, out.motion, out.exit), (State::Holding, Motion::Hold, Some(Exit { code: 3 })));
    assert!(out.exit.unwrap().to_string().contains("arms are still powered"));

    let mut r = Rig::with(config, None);
    r.enter_running();
    assert_eq!(r.op(OperatorCommand::Signal).exit, None, "decided once the stop has finished");
    let out = r.tick();
    assert_eq!((transition(&out).1, out.exit), (State::Holding, Some(Exit { code: 3 })));
}

#[test]
fn parking_fails_on_stop_a_second_signal_or_a_latched_stop_and_then_exits_3_holding() {
    type Fail = fn(&mut Rig) -> SupervisorOutput;
    let fails: [(Fail, Reason); 3] = [
        (|r| r.op(OperatorCommand::Stop), Reason::OperatorStop),
        (|r| r.op(OperatorCommand::Signal), Reason::Signal),
        (
            |r| {
                r.input.arms[0].sanity_rejected = true;
                r.tick()
            },
            Reason::SanityReject,
        ),
    ];
    for (fail, reason) in fails {
        let mut r = Rig::new();
        r.enter_holding();
        r.op(OperatorCommand::Signal);
        assert_eq!(r.state(), State::Parking);
        r.input.arms[0].qd_cmd_rad_s[0] = 0.2;
        let out = fail(&mut r);
        let tr = transition(&out);
        assert_eq!((tr.0, tr.1, tr.3, tr.4), (State::Parking, State::Stopping, reason, Some(Action::ProtectiveStop)));
        assert_eq!(out.exit, None);
        r.input.arms[0].qd_cmd_rad_s[0] = 0.0;
        r.input.arms[0].sanity_rejected = false;
        let out = r.tick();
        assert_eq!(
            (out.state, out.motion, out.exit),
            (State::Holding, Motion::Hold, Some(Exit { code: 3 })),
            "{reason}"
        );
    }
}

#[test]
fn a_fault_while_parking_or_running_exits_3_once_the_stop_has_finished_and_never_disables() {
    let mut r = Rig::new();
    r.enter_holding();
    r.op(OperatorCommand::Park);
    r.input.arms[0].qd_cmd_rad_s[2] = 0.3;
    r.input.arms[0].q_meas_rad[2] += 0.04;
    r.input.arms[1].comm_error_bits = 0b1;
    let out = r.tick();
    assert_eq!(transition(&out).1, State::Faulted);
    assert_eq!(out.exit, None, "still decelerating");
    r.input.arms[0].qd_cmd_rad_s[2] = 0.0;
    let out = r.tick();
    assert_eq!((out.state, out.motion, out.exit), (State::Faulted, Motion::Stop, Some(Exit { code: 3 })));
    // A reset is refused while shutting down.
    assert_eq!(r.op(OperatorCommand::Reset).command_refused.unwrap().why, RefusalWhy::ShuttingDown);

    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].bus = BusHealth::BusOff;
    r.tick();
    let out = r.op(OperatorCommand::Signal);
    assert_eq!((out.state, out.exit), (State::Faulted, Some(Exit { code: 3 })));
    assert_eq!(r.run_for(100 * MS).motion, Motion::Stop);
}

#[test]
fn from_emergency_stopped_a_shutdown_sends_nothing_and_exits_3() {
    let mut r = Rig::new();
    r.enter_running();
    r.op(OperatorCommand::Estop);
    for a in &mut r.input.arms {
        a.arm_status = 0x01;
    }
    // The right arm has not confirmed its e-stop: the frame is re-sent, until a shutdown (then nothing at all).
    r.input.arms[1].arm_status = 0x00;
    assert_eq!(r.tick().send_firmware_estop, [false, true]);
    let out = r.op(OperatorCommand::Signal);
    assert_eq!((out.state, out.motion, out.exit), (State::EmergencyStopped, Motion::Nothing, Some(Exit { code: 3 })));
    assert_eq!(out.send_firmware_estop, [false; 2]);
    assert_eq!(r.tick().send_firmware_estop, [false; 2]);
    assert!(out.events.as_slice().is_empty());
    assert_eq!(r.op(OperatorCommand::Reset).command_refused.unwrap().why, RefusalWhy::ShuttingDown);
}

#[test]
fn from_disabled_a_shutdown_exits_0_unless_a_joint_reports_enabled() {
    let mut r = Rig::new();
    for a in &mut r.input.arms {
        a.driver_status = [0; 6];
    }
    let out = r.op(OperatorCommand::Signal);
    assert_eq!((out.state, out.exit), (State::Disabled, Some(Exit { code: 0 })));
    assert_eq!(r.op(OperatorCommand::Start).command_refused.unwrap().why, RefusalWhy::ShuttingDown);

    let mut r = Rig::new();
    r.input.arms[1].driver_status = [0, 0, 0x40, 0, 0, 0];
    assert_eq!(r.op(OperatorCommand::Signal).exit, Some(Exit { code: 3 }));
}

#[test]
fn a_shutdown_while_enabling_parks_once_holding() {
    let mut r = Rig::new();
    r.op(OperatorCommand::Start);
    let out = r.op(OperatorCommand::Signal);
    assert_eq!((out.state, out.exit), (State::Enabling, None));
    r.input.enable = [EnableReport::Done; 2];
    assert_eq!(transition(&r.tick()).1, State::Holding);
    r.input.enable = [EnableReport::Pending; 2];
    assert_eq!(transition(&r.tick()), (State::Holding, State::Parking, ArmTag::None, Reason::Signal, None));
}

#[test]
fn commands_that_mean_nothing_are_refused_with_what_to_do() {
    let mut r = Rig::new();
    let out = r.op(OperatorCommand::Reset);
    assert_eq!(out.command_refused.unwrap().why, RefusalWhy::NotInThisState(State::Disabled));
    r.enter_running();
    let out = r.op(OperatorCommand::Start);
    assert_eq!(out.command_refused.unwrap().why, RefusalWhy::NotInThisState(State::Running));
    r.input.arms[0].bus = BusHealth::BusOff;
    r.tick();
    let refusal = r.op(OperatorCommand::Start).command_refused.unwrap();
    assert!(refusal.to_string().contains("reset"), "{refusal}");
}

#[test]
fn time_that_runs_backwards_counts_as_no_time() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.starved = true;
    r.tick();
    let t = r.t_ns;
    r.t_ns = t - 500 * MS;
    let out = r.step_now();
    assert_eq!(out.t_ns, t);
    assert_eq!(out.state, State::Running);
}
