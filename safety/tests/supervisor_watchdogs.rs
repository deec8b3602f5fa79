//! Every watchdog of SPEC §5 at its threshold: just under does nothing, just over takes the named action; the
//! firmware status tables code by code, bit by bit.

mod supervisor_support;

use hvla_safety::supervisor::{
    ARM_STATUS_RULES, Action, ArmTag, BusHealth, CommissioningProfile, DRIVER_STATUS_RULES, Detail,
    GRIPPER_STATUS_RULES, Motion, OperatorCommand, PreflightNote, Reason, RefusalWhy, State, SupervisorConfig,
    SupervisorOutput, arm_status_rule,
};
use supervisor_support::{MS, POSE_RAD, Rig, reasons};

fn only_event(out: &SupervisorOutput) -> (ArmTag, Reason, Action) {
    let e = out.events.as_slice();
    assert_eq!(e.len(), 1, "expected one event, got {e:?}");
    (e[0].arm, e[0].reason, e[0].action)
}

fn assert_quiet(out: &SupervisorOutput, state: State) {
    assert_eq!(out.state, state);
    assert!(out.events.as_slice().is_empty(), "unexpected events {:?}", out.events.as_slice());
    assert!(out.transition.is_none(), "unexpected transition {:?}", out.transition);
}

fn assert_transient(out: &SupervisorOutput, arm: ArmTag, reason: Reason) {
    assert_eq!(out.state, State::Running);
    let ps = out.protective_stop.expect("a protective stop");
    assert_eq!((ps.arm, ps.reason, ps.latched), (arm, reason, false));
    assert_eq!(out.motion, Motion::Stop);
    assert!(out.freeze_gripper, "the gripper command freezes during a protective stop");
}

fn assert_latched(out: &SupervisorOutput, arm: ArmTag, reason: Reason) {
    let tr = out.transition.expect("a transition");
    assert_eq!(
        (tr.from, tr.to, tr.arm, tr.reason, tr.action),
        (State::Running, State::Stopping, arm, reason, Some(Action::ProtectiveStop))
    );
    assert_eq!(out.motion, Motion::Stop);
    assert!(out.protective_stop.unwrap().latched);
}

fn assert_fault(out: &SupervisorOutput, arm: ArmTag, reason: Reason) {
    let tr = out.transition.expect("a transition");
    assert_eq!((tr.to, tr.arm, tr.reason, tr.action), (State::Faulted, arm, reason, Some(Action::Fault)));
    assert_eq!(out.motion, Motion::Stop, "Faulted decelerates and keeps holding");
    assert!(out.write_flight_recorder);
    assert_eq!(out.send_firmware_estop, [false; 2], "Faulted never e-stops by itself");
}

/// A transient stop ends exactly `resume_after_s` after its cause was last seen.
fn assert_resumes_after_half_a_second(r: &mut Rig, last_active_t_ns: u64) {
    let out = r.step_after(last_active_t_ns + 499 * MS - r.t_ns);
    assert!(out.protective_stop.is_some(), "still stopped 499 ms after the cause cleared");
    let out = r.step_after(MS);
    assert_eq!(out.protective_stop, None, "resumed 500 ms after the cause cleared");
    assert_eq!((out.state, out.motion), (State::Running, Motion::Track));
}

#[test]
fn feedback_stale_past_25_ms_is_a_transient_stop_that_resumes_after_half_a_second() {
    let mut r = Rig::new();
    r.enter_running();
    for age in [24_900_000, 25_000_000] {
        r.input.arms[0].joint_feedback_age_ns = Some(age);
        let out = r.tick();
        assert_quiet(&out, State::Running);
        assert_eq!(out.motion, Motion::Track);
    }
    r.input.arms[0].joint_feedback_age_ns = Some(25_100_000);
    let out = r.tick();
    assert_transient(&out, ArmTag::Left, Reason::FeedbackStale);
    assert_eq!(only_event(&out), (ArmTag::Left, Reason::FeedbackStale, Action::ProtectiveStop));
    assert!(matches!(out.events.as_slice()[0].detail, Detail::Age { age_ns: Some(25_100_000), limit_ns: 25_000_000 }));
    // Still stale: no second event, still stopped.
    let out = r.tick();
    assert!(out.events.as_slice().is_empty());
    assert!(out.protective_stop.is_some());
    let last_active = r.t_ns;
    r.input.arms[0].joint_feedback_age_ns = Some(2 * MS);
    assert_resumes_after_half_a_second(&mut r, last_active);
}

#[test]
fn feedback_lost_past_100_ms_faults_and_keeps_holding() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].joint_feedback_age_ns = Some(99_900_000);
    let out = r.tick();
    assert_transient(&out, ArmTag::Right, Reason::FeedbackStale);
    r.input.arms[1].joint_feedback_age_ns = Some(100_100_000);
    let out = r.tick();
    assert_fault(&out, ArmTag::Right, Reason::FeedbackLost);
    assert_eq!(only_event(&out), (ArmTag::Right, Reason::FeedbackLost, Action::Fault));
    assert_eq!(out.protective_stop.unwrap().reason, Reason::FeedbackLost);
    // Never heard from at all counts as lost.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].joint_feedback_age_ns = None;
    assert_fault(&r.tick(), ArmTag::Left, Reason::FeedbackLost);
}

#[test]
fn feedback_loss_e_stops_only_when_configured_and_tx_is_healthy() {
    let config = SupervisorConfig { estop_on_feedback_loss: true, ..SupervisorConfig::default() };
    let mut r = Rig::with(config.clone(), None);
    r.enter_running();
    r.input.arms[0].joint_feedback_age_ns = Some(100_100_000);
    let out = r.tick();
    let tr = out.transition.unwrap();
    assert_eq!((tr.to, tr.reason, tr.action), (State::EmergencyStopped, Reason::FeedbackLost, Some(Action::Estop)));
    assert_eq!(out.send_firmware_estop, [true, true]);
    assert_eq!(out.motion, Motion::Nothing);

    // A drop in the last second: TX is not healthy, so Faulted (holding) instead.
    let mut r = Rig::with(config.clone(), None);
    r.enter_running();
    r.input.arms[0].tx_dropped_total = 1;
    r.input.arms[0].joint_feedback_age_ns = Some(100_100_000);
    assert_fault(&r.tick(), ArmTag::Left, Reason::FeedbackLost);

    // Error-passive still sends: healthy. Bus-off: not (and bus-off itself faults first).
    let mut r = Rig::with(config, None);
    r.enter_running();
    r.input.arms[0].bus = BusHealth::ErrorPassive;
    r.input.arms[0].joint_feedback_age_ns = Some(100_100_000);
    assert_eq!(r.tick().state, State::EmergencyStopped);
}

#[test]
fn tracking_error_beyond_base_plus_lag_times_speed_faults() {
    // Still command: 0.05 rad.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].q_meas_rad[1] = POSE_RAD[1] - 0.0499;
    assert_quiet(&r.tick(), State::Running);
    r.input.arms[0].q_meas_rad[1] = POSE_RAD[1] - 0.0501;
    let out = r.tick();
    assert_fault(&out, ArmTag::Left, Reason::TrackingError);
    match out.events.as_slice()[0].detail {
        Detail::Joint { joint, value, limit } => {
            assert_eq!(joint, 2);
            assert!((value - 0.0501).abs() < 1e-12 && (limit - 0.05).abs() < 1e-12);
        }
        d => panic!("{d:?}"),
    }
    // Moving at 1 rad/s: 0.05 + 0.05·1 = 0.1 rad.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].qd_cmd_rad_s[2] = -1.0;
    r.input.arms[1].q_meas_rad[2] = POSE_RAD[2] + 0.0999;
    assert_quiet(&r.tick(), State::Running);
    r.input.arms[1].q_meas_rad[2] = POSE_RAD[2] + 0.1001;
    assert_fault(&r.tick(), ArmTag::Right, Reason::TrackingError);
}

#[test]
fn tracking_is_not_judged_on_stale_feedback() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].joint_feedback_age_ns = Some(30 * MS);
    r.input.arms[0].q_meas_rad[0] += 0.5;
    let out = r.tick();
    assert_eq!(reasons(&out), [(ArmTag::Left, Reason::FeedbackStale)]);
    assert_eq!(out.state, State::Running);
}

#[test]
fn frozen_feedback_for_more_than_100_ms_while_moving_faults() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].qd_cmd_rad_s[4] = 0.06;
    let out = r.tick();
    assert_quiet(&out, State::Running);
    let moving_since = r.t_ns;
    let out = r.step_after(moving_since + 100 * MS - r.t_ns);
    assert_quiet(&out, State::Running);
    let out = r.step_after(MS);
    assert_fault(&out, ArmTag::Right, Reason::FrozenFeedback);
    assert!(matches!(out.events.as_slice()[0].detail, Detail::Frozen { elapsed_ns: 101_000_000 }));

    // At exactly 0.05 rad/s the command counts as still: identical values are expected then.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].qd_cmd_rad_s[4] = 0.05;
    assert_quiet(&r.run_for(1_000 * MS), State::Running);

    // Moving with changing values: never frozen.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].qd_cmd_rad_s[4] = 0.5;
    for k in 0..100 {
        r.input.arms[1].q_meas_rad[4] = POSE_RAD[4] + if k % 2 == 0 { 1e-5 } else { -1e-5 };
        assert_quiet(&r.tick(), State::Running);
    }
}

#[test]
fn silent_drift_with_a_profile_past_0_03_rad_is_a_latched_stop() {
    let offset = [0.01, -0.02, 0.0, 0.05, 0.0, 0.0];
    let profile = CommissioningProfile { joint_minus_motor_rad: offset };
    let mut r = Rig::with(SupervisorConfig::default(), Some(profile));
    assert!(r.sup.has_profile() && r.sup.preflight_notes().is_empty());
    for a in &mut r.input.arms {
        for j in 0..6 {
            a.motor_position_rad[j] = a.q_meas_rad[j] - offset[j];
        }
    }
    r.enter_running();
    r.input.arms[0].motor_position_rad[3] = POSE_RAD[3] - offset[3] - 0.0299;
    assert_quiet(&r.tick(), State::Running);
    r.input.arms[0].motor_position_rad[3] = POSE_RAD[3] - offset[3] + 0.0301;
    let out = r.tick();
    assert_latched(&out, ArmTag::Left, Reason::SilentDrift);
    assert_eq!(only_event(&out), (ArmTag::Left, Reason::SilentDrift, Action::ProtectiveStop));
    // The stop ends in Holding once the command is still (it already is).
    let out = r.tick();
    assert_eq!(out.transition.unwrap().reason, Reason::Stopped);
    assert_eq!((out.state, out.motion), (State::Holding, Motion::Hold));
    // And `start` is refused while the drift is there.
    let out = r.op(OperatorCommand::Start);
    assert_eq!(
        out.command_refused.unwrap().why,
        RefusalWhy::ConditionActive { arm: ArmTag::Left, reason: Reason::SilentDrift }
    );
}

#[test]
fn without_a_profile_the_drift_checks_are_off_and_the_preflight_list_says_so() {
    let mut r = Rig::new();
    assert!(!r.sup.has_profile());
    assert_eq!(r.sup.preflight_notes(), [PreflightNote::NoCommissioningProfile]);
    let note = r.sup.preflight_notes()[0].to_string();
    assert!(note.contains("OFF") && note.contains("hvla commission"), "{note}");
    r.enter_running();
    r.input.arms[0].motor_position_rad[3] += 1.0;
    assert_quiet(&r.run_for(200 * MS), State::Running);
}

#[test]
fn a_high_current_for_more_than_half_a_second_while_still_is_a_suspected_drift() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].current_a[1] = -2.1; // |current| counts; the default holding_current_a is 2 A
    assert_quiet(&r.tick(), State::Running);
    let since = r.t_ns;
    assert_quiet(&r.step_after(since + 500 * MS - r.t_ns), State::Running);
    let out = r.step_after(MS);
    assert_latched(&out, ArmTag::Right, Reason::SilentDriftSuspected);

    // A current at the threshold, or a moving command, is not suspicious.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].current_a[1] = 2.0;
    assert_quiet(&r.run_for(1_000 * MS), State::Running);
    r.input.arms[1].current_a[1] = 5.0;
    r.input.arms[1].qd_cmd_rad_s[1] = 0.01;
    assert_quiet(&r.run_for(1_000 * MS), State::Running);
}

/// The action of every 0x2A1 code, written down independently of the table in the crate.
const EXPECTED_ARM_STATUS: [Option<Action>; 16] = [
    None,                         // 0x00 normal
    Some(Action::Estop),          // 0x01 e-stop
    Some(Action::Warn),           // 0x02 no IK solution
    Some(Action::Warn),           // 0x03 singularity
    Some(Action::ProtectiveStop), // 0x04 target angle exceeds limit
    Some(Action::Fault),          // 0x05 joint communication error
    Some(Action::Fault),          // 0x06 brake not released
    Some(Action::ProtectiveStop), // 0x07 collision
    Some(Action::Fault),          // 0x08 over-speed in drag-teach
    Some(Action::Fault),          // 0x09 joint state abnormal
    Some(Action::Fault),          // 0x0A other error
    Some(Action::Fault),          // 0x0B teach recording
    Some(Action::Fault),          // 0x0C teach executing
    Some(Action::Fault),          // 0x0D teach paused
    Some(Action::ProtectiveStop), // 0x0E main-board over-temperature
    Some(Action::ProtectiveStop), // 0x0F bleeder over-temperature
];

fn expect_action(out: &SupervisorOutput, arm: ArmTag, reason: Reason, action: Option<Action>, what: &str) {
    match action {
        None => assert_quiet(out, State::Running),
        Some(Action::Warn) => {
            assert_eq!(only_event(out), (arm, reason, Action::Warn), "{what}");
            assert_eq!(out.state, State::Running, "{what}");
            assert!(out.protective_stop.is_none(), "{what}");
        }
        Some(Action::ProtectiveStop) => {
            assert_eq!(only_event(out), (arm, reason, Action::ProtectiveStop), "{what}");
            assert_latched(out, arm, reason);
        }
        Some(Action::Fault) => {
            assert_eq!(only_event(out), (arm, reason, Action::Fault), "{what}");
            assert_fault(out, arm, reason);
        }
        Some(Action::Estop) => {
            assert_eq!(only_event(out), (arm, reason, Action::Estop), "{what}");
            let tr = out.transition.unwrap();
            assert_eq!(
                (tr.to, tr.arm, tr.reason, tr.action),
                (State::EmergencyStopped, arm, reason, Some(Action::Estop))
            );
            assert_eq!(out.send_firmware_estop, [true, true], "any arm's e-stop stops both");
        }
        Some(other) => panic!("{what}: no table entry should say {other}"),
    }
}

#[test]
fn every_arm_status_code_has_its_action() {
    for code in 0..=0x0Fu8 {
        let rule = ARM_STATUS_RULES[usize::from(code)];
        assert_eq!((rule.code, rule.action), (code, EXPECTED_ARM_STATUS[usize::from(code)]), "table entry {code:#04x}");
        assert!(!rule.why.is_empty() && !rule.name.is_empty());
    }
    let codes = (0..=0x0Fu8).chain([0x10, 0x7F, 0xFF]);
    for code in codes {
        let expected = EXPECTED_ARM_STATUS.get(usize::from(code)).copied().unwrap_or(Some(Action::Fault));
        assert_eq!(arm_status_rule(code).action, expected);
        let mut r = Rig::new();
        r.enter_running();
        r.input.arms[1].arm_status = code;
        let out = r.tick();
        let reason = if code == 0x01 { Reason::EstopButton } else { Reason::FirmwareStatus };
        expect_action(&out, ArmTag::Right, reason, expected, &format!("0x2A1 status {code:#04x}"));
        if expected == Some(Action::Warn) {
            // Reported once, again when the code changes.
            assert!(r.tick().events.as_slice().is_empty());
            r.input.arms[1].arm_status = if code == 0x02 { 0x03 } else { 0x02 };
            assert_eq!(r.tick().events.as_slice().len(), 1);
        }
    }
}

#[test]
fn every_driver_status_bit_has_its_action() {
    // (action, acts when set); bit 6 is "driver enabled" and acts when clear.
    let expected = [
        (Action::Fault, true),          // 0 supply under-voltage
        (Action::ProtectiveStop, true), // 1 motor over-temperature
        (Action::Fault, true),          // 2 driver over-current
        (Action::ProtectiveStop, true), // 3 driver over-temperature
        (Action::ProtectiveStop, true), // 4 collision protection
        (Action::Fault, true),          // 5 driver error
        (Action::Fault, false),         // 6 driver enabled (clear: the joint went limp)
        (Action::Fault, true),          // 7 stall protection
    ];
    for (bit, &(action, when_set)) in expected.iter().enumerate() {
        let rule = DRIVER_STATUS_RULES[bit];
        assert_eq!((rule.bit as usize, rule.action, rule.acts_when_set), (bit, Some(action), when_set));
        for joint in 0..6 {
            let mut r = Rig::new();
            r.enter_running();
            let status = if when_set { 0x40 | (1 << bit) } else { 0x40 & !(1u8 << bit) };
            r.input.arms[0].driver_status[joint] = status;
            let out = r.tick();
            expect_action(&out, ArmTag::Left, Reason::DriverFault, Some(action), &format!("J{} bit {bit}", joint + 1));
            assert!(matches!(
                out.events.as_slice()[0].detail,
                Detail::JointBit { joint: j, bit: b, .. } if usize::from(j) == joint + 1 && usize::from(b) == bit
            ));
        }
    }
}

#[test]
fn every_gripper_status_bit_has_its_action() {
    let expected = [
        (Action::ProtectiveStop, true), // 0 supply under-voltage
        (Action::ProtectiveStop, true), // 1 motor over-temperature
        (Action::ProtectiveStop, true), // 2 driver over-current
        (Action::ProtectiveStop, true), // 3 driver over-temperature
        (Action::Fault, true),          // 4 sensor fault
        (Action::Fault, true),          // 5 driver error
        (Action::Warn, false),          // 6 driver enabled
        (Action::Warn, false),          // 7 homed
    ];
    for (bit, &(action, when_set)) in expected.iter().enumerate() {
        let rule = GRIPPER_STATUS_RULES[bit];
        assert_eq!((rule.bit as usize, rule.action, rule.acts_when_set), (bit, Some(action), when_set));
        let mut r = Rig::new();
        r.enter_running();
        r.input.arms[1].gripper_status = if when_set { 0xC0 | (1 << bit) } else { 0xC0 & !(1u8 << bit) };
        let out = r.tick();
        expect_action(&out, ArmTag::Right, Reason::GripperFault, Some(action), &format!("gripper bit {bit}"));
    }
}

#[test]
fn control_mode_and_per_joint_0x2a1_bits() {
    for mode in [0x00, 0x02, 0x03, 0x06, 0x07] {
        let mut r = Rig::new();
        r.enter_running();
        r.input.arms[0].control_mode = mode;
        let out = r.tick();
        expect_action(&out, ArmTag::Left, Reason::FirmwareStatus, Some(Action::Fault), &format!("mode {mode:#04x}"));
    }
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].angle_limit_bits = 1 << 2;
    expect_action(&r.tick(), ArmTag::Left, Reason::FirmwareStatus, Some(Action::Warn), "angle over limit J3");
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].comm_error_bits = 1 << 5;
    expect_action(&r.tick(), ArmTag::Right, Reason::FirmwareStatus, Some(Action::Fault), "comm error J6");
}

#[test]
fn bus_error_passive_warns_and_bus_off_faults_with_null_stop_latencies() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].bus = BusHealth::ErrorPassive;
    let out = r.tick();
    assert_eq!(only_event(&out), (ArmTag::Left, Reason::BusErrorPassive, Action::Warn));
    assert!(out.events.as_slice()[0].stop_latency_applies());
    assert_eq!((out.state, out.motion), (State::Running, Motion::Track));
    for state in [BusHealth::BusOff, BusHealth::Down] {
        let mut r = Rig::new();
        r.enter_running();
        r.input.arms[1].bus = state;
        let out = r.tick();
        assert_fault(&out, ArmTag::Right, Reason::BusOff);
        assert!(!out.events.as_slice()[0].stop_latency_applies(), "nothing can be sent: stop latencies are null");
    }
}

#[test]
fn three_deadline_misses_in_a_row_are_a_transient_stop() {
    let mut r = Rig::new();
    r.enter_running();
    // Two in a row, twice, with a good tick between: nothing.
    for missed in [true, true, false, true, true, false] {
        r.input.deadline_missed = missed;
        assert_quiet(&r.tick(), State::Running);
    }
    r.input.deadline_missed = true;
    r.tick();
    r.tick();
    let out = r.tick();
    assert_transient(&out, ArmTag::None, Reason::DeadlineMisses);
    assert!(matches!(out.events.as_slice()[0].detail, Detail::Count { count: 3, limit: 3 }));
    let last_active = r.t_ns;
    r.input.deadline_missed = false;
    assert_resumes_after_half_a_second(&mut r, last_active);
}

#[test]
fn more_than_ten_tx_drops_within_a_second_fault() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].tx_dropped_total = 10;
    assert_quiet(&r.tick(), State::Running);
    let first = r.t_ns;
    r.input.arms[0].tx_dropped_total = 11;
    let out = r.step_after(first + 995 * MS - r.t_ns);
    assert_fault(&out, ArmTag::Left, Reason::TxDropped);

    // The eleventh a full second after the first ten: not within one second.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].tx_dropped_total = 10;
    r.tick();
    let first = r.t_ns;
    r.input.arms[0].tx_dropped_total = 11;
    assert_quiet(&r.step_after(first + 1_000 * MS - r.t_ns), State::Running);

    // Eleven at once.
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].tx_dropped_total = 11;
    assert_fault(&r.tick(), ArmTag::Right, Reason::TxDropped);
}

#[test]
fn starvation_is_a_transient_stop_and_after_two_seconds_ends_in_holding() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.starved = true;
    let out = r.tick();
    assert_transient(&out, ArmTag::None, Reason::Starvation);
    let since = r.t_ns;
    for _ in 0..20 {
        r.tick();
    }
    let last_active = r.t_ns;
    r.input.starved = false;
    assert_resumes_after_half_a_second(&mut r, last_active);
    assert!(last_active - since < 2_000 * MS);

    let mut r = Rig::new();
    r.enter_running();
    r.input.starved = true;
    r.tick();
    let since = r.t_ns;
    let out = r.step_after(since + 1_995 * MS - r.t_ns);
    assert_eq!(out.state, State::Running);
    let out = r.step_after(5 * MS);
    assert_latched(&out, ArmTag::None, Reason::Starvation);
    let out = r.tick();
    assert_eq!((out.state, out.transition.unwrap().reason), (State::Holding, Reason::Stopped));
    // Holding expects no reference: starvation is not judged there.
    assert_quiet(&r.run_for(100 * MS), State::Holding);
}

#[test]
fn measured_distance_is_transient_and_sanity_qp_camera_and_panic_are_latched() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].measured_distance_violation = true;
    assert_transient(&r.tick(), ArmTag::Right, Reason::MeasuredDistance);
    let last = r.t_ns;
    r.input.arms[1].measured_distance_violation = false;
    assert_resumes_after_half_a_second(&mut r, last);

    type Set = fn(&mut Rig);
    let cases: [(Set, ArmTag, Reason); 4] = [
        (|r| r.input.arms[0].sanity_rejected = true, ArmTag::Left, Reason::SanityReject),
        (|r| r.input.solver_failed = true, ArmTag::None, Reason::QpInfeasible),
        (|r| r.input.camera_lost = true, ArmTag::None, Reason::CameraLost),
        (|r| r.input.thread_panicked = true, ArmTag::None, Reason::ThreadPanic),
    ];
    for (set, arm, reason) in cases {
        let mut r = Rig::new();
        r.enter_running();
        set(&mut r);
        let out = r.tick();
        assert_latched(&out, arm, reason);
        assert_eq!(out.write_flight_recorder, reason == Reason::ThreadPanic, "{reason}");
    }
}

#[test]
fn one_arms_fault_stops_the_pair_and_a_reset_needs_the_cause_gone_and_the_stop_finished() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[1].q_meas_rad[0] += 0.2;
    r.input.arms[0].qd_cmd_rad_s[0] = 0.3; // the left arm was moving: the pair decelerates
    r.input.arms[0].q_meas_rad[0] += 0.01;
    assert_fault(&r.tick(), ArmTag::Right, Reason::TrackingError);
    let out = r.op(OperatorCommand::Reset);
    assert_eq!(
        out.command_refused.unwrap().why,
        RefusalWhy::ConditionActive { arm: ArmTag::Right, reason: Reason::TrackingError }
    );
    r.input.arms[1].q_meas_rad = POSE_RAD;
    let out = r.op(OperatorCommand::Reset);
    assert_eq!(out.command_refused.unwrap().why, RefusalWhy::StillStopping);
    r.input.arms[0].qd_cmd_rad_s = [0.0; 6];
    let out = r.op(OperatorCommand::Reset);
    assert_eq!(out.command_refused, None);
    let tr = out.transition.unwrap();
    assert_eq!((tr.from, tr.to, tr.reason, tr.action), (State::Faulted, State::Holding, Reason::OperatorReset, None));
    assert!(out.gripper_clear_error, "clear-error (0x03) only on operator reset");
    assert!(!r.tick().gripper_clear_error);
}

#[test]
fn a_limp_joint_faults_and_a_reset_then_goes_to_disabled() {
    let mut r = Rig::new();
    r.enter_running();
    r.input.arms[0].driver_status[4] = 0x00;
    assert_fault(&r.tick(), ArmTag::Left, Reason::DriverFault);
    let out = r.op(OperatorCommand::Reset);
    assert_eq!(out.command_refused, None);
    assert_eq!((out.state, out.motion), (State::Disabled, Motion::Nothing));
    assert_eq!(r.op(OperatorCommand::Start).state, State::Enabling);
}

#[test]
fn conditions_in_holding_are_reported_and_block_start() {
    let mut r = Rig::new();
    r.enter_holding();
    r.input.arms[0].arm_status = 0x07;
    let out = r.tick();
    assert_eq!(only_event(&out), (ArmTag::Left, Reason::FirmwareStatus, Action::ProtectiveStop));
    assert_eq!((out.state, out.motion), (State::Holding, Motion::Hold));
    let out = r.op(OperatorCommand::Start);
    assert_eq!(out.state, State::Holding);
    let refusal = out.command_refused.unwrap();
    assert!(refusal.to_string().contains("firmware_status on left"), "{refusal}");
    r.input.arms[0].arm_status = 0x00;
    assert_eq!(r.op(OperatorCommand::Start).state, State::Running);
}

#[test]
fn nothing_is_judged_before_enabling_except_the_estop_button() {
    let mut r = Rig::new();
    r.input.arms[0].joint_feedback_age_ns = None;
    r.input.arms[1].bus = BusHealth::BusOff;
    r.input.arms[0].driver_status = [0; 6];
    r.input.arms[1].arm_status = 0x07;
    assert_quiet(&r.run_for(500 * MS), State::Disabled);
    r.input.arms[1].arm_status = 0x01;
    let out = r.tick();
    assert_eq!(only_event(&out), (ArmTag::Right, Reason::EstopButton, Action::Estop));
    assert_eq!(out.state, State::EmergencyStopped);
}
