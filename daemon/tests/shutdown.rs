//! SPEC §5 "Shutdown" through the whole loop in simulated time: a signal with raised arms parks and disables (exit
//! 0); a signal while Faulted exits 3 with the arms enabled and holding; after an e-stop nothing more is sent.

use hvla_daemon::config::Config;
use hvla_daemon::control::sim::SimRig;
use hvla_hil_mock::faults::{ArmName, FaultKind, FaultSchedule, FaultSpec};
use hvla_hil_mock::world::WorldConfig;
use hvla_safety::supervisor::{Motion, OperatorCommand, State};

const RAISED: [f64; 6] = [0.3, 1.0, -0.8, 0.2, 0.4, -0.3];

fn rig(faults: Vec<FaultSpec>) -> SimRig {
    let mut world = WorldConfig::default();
    world.left.initial_q_rad = RAISED;
    world.right.initial_q_rad = RAISED.map(|q| -q * 0.5 + 0.0);
    world.right.initial_q_rad[1] = 0.9;
    world.right.initial_q_rad[2] = -0.7;
    let faults = FaultSchedule::new(faults).expect("valid faults");
    SimRig::new(&Config::default_in_process(), world, faults).expect("rig")
}

fn arm_q(rig: &SimRig, arm: ArmName) -> [f64; 6] {
    rig.pacer.world().follower(arm).expect("follower").q_rad
}

fn enabled(rig: &SimRig, arm: ArmName) -> bool {
    rig.pacer.world().follower(arm).expect("follower").enabled.iter().all(|e| *e)
}

#[test]
fn a_signal_with_raised_arms_parks_then_disables_and_exits_0() {
    let mut rig = rig(Vec::new());
    rig.enable_and_run().expect("running");
    assert!(enabled(&rig, ArmName::Left) && enabled(&rig, ArmName::Right));
    rig.tick(Some(OperatorCommand::Signal));
    let mut max_speed: f64 = 0.0;
    let mut parking_seen = false;
    let mut ticks = 0;
    while rig.ctl.supervisor_output().exit.is_none() || rig.ctl.record().motion != Motion::Disable {
        let r = rig.tick(None);
        ticks += 1;
        assert!(ticks < 4000, "no exit after 20 s: {:?}", rig.ctl.state());
        if r.state == State::Parking {
            parking_seen = true;
            max_speed = max_speed.max(r.qd_cmd_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs())));
        }
    }
    for _ in 0..20 {
        rig.tick(None);
    }
    assert!(parking_seen);
    assert_eq!(rig.ctl.supervisor_output().exit.map(|e| e.code), Some(0));
    // At the park pose (the rest pose, the rest-side limits kept at park_margin_rad = 0.005) within 0.02 rad.
    for arm in [ArmName::Left, ArmName::Right] {
        let q = arm_q(&rig, arm);
        let worst = q.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(worst <= 0.02, "{arm:?} parked at {q:?}");
        assert!(!enabled(&rig, arm), "{arm:?} still enabled after parking");
    }
    // SPEC: park_speed_rad_s = 0.3 (the velocity rows and Ruckig both bound it).
    assert!(max_speed <= 0.3 + 1e-6, "parked at {max_speed} rad/s");
}

#[test]
fn a_signal_while_faulted_exits_3_with_the_arms_enabled_and_holding() {
    // The left arm's feedback stops for good 3 s in: feedback_lost → Faulted.
    let fault = FaultSpec {
        t_s: 3.0,
        arm: Some(ArmName::Left),
        joint: None,
        kind: FaultKind::FeedbackStop,
        value: None,
        duration_s: None,
        direction: None,
        motor_pos_follows: None,
        camera: None,
        thread: None,
    };
    let mut rig = rig(vec![fault]);
    rig.enable_and_run().expect("running");
    assert!(rig.run_until(1500, |r| r.state == State::Faulted), "never Faulted: {:?}", rig.ctl.state());
    let hold = *rig.ctl.q_sent_rad();
    rig.tick(Some(OperatorCommand::Signal));
    for _ in 0..100 {
        rig.tick(None);
    }
    assert_eq!(rig.ctl.supervisor_output().exit.map(|e| e.code), Some(3));
    assert!(rig.ctl.supervisor_output().exit.is_some_and(|e| e.arms_still_powered()));
    assert_eq!(rig.ctl.state(), State::Faulted);
    assert!(enabled(&rig, ArmName::Left) && enabled(&rig, ArmName::Right), "a fault never disables by itself");
    // Still streaming the hold target: the command does not move.
    let moved = (0..12).map(|k| (rig.ctl.q_sent_rad()[k] - hold[k]).abs()).fold(0.0, f64::max);
    assert!(moved < 1e-3, "the hold target moved {moved} rad");
    // The stop trajectory, finished, or the hold: either way the same target is streamed.
    assert!(matches!(rig.ctl.record().motion, Motion::Hold | Motion::Stop), "{:?}", rig.ctl.record().motion);
}

#[test]
fn after_an_e_stop_a_signal_sends_nothing_and_exits_3() {
    let mut rig = rig(Vec::new());
    rig.enable_and_run().expect("running");
    rig.tick(Some(OperatorCommand::Estop));
    assert!(rig.run_until(100, |r| r.state == State::EmergencyStopped));
    rig.tick(Some(OperatorCommand::Signal));
    for _ in 0..50 {
        let r = rig.tick(None);
        assert_eq!(r.motion, Motion::Nothing, "{r:?}");
    }
    assert_eq!(rig.ctl.supervisor_output().exit.map(|e| e.code), Some(3));
}
