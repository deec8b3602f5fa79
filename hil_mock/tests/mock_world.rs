//! hvla's arm driver against the simulated world: start-up, queries, e-stop, reset, every fault kind, rates, determinism.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use hvla_drivers::arm::commands::{emergency_stop, reset_drops_arm};
use hvla_drivers::arm::*;
use hvla_drivers::bus::{Bus, BusState, MemEndpoint, SendError};
use hvla_drivers::leader::{LeaderReader, LeaderReaderConfig};
use hvla_drivers::protocol::*;
use hvla_drivers::time::{Clock, MonoTime, SimClock};
use hvla_hil_mock::faults::{ArmName, FaultKind, FaultSchedule, FaultSpec};
use hvla_hil_mock::firmware::PIPER_LIMITS_RAD;
use hvla_hil_mock::leader::{LeaderConfig, LeaderScript};
use hvla_hil_mock::world::{World, WorldConfig};

const DT: Duration = Duration::from_millis(5);

fn fault(t_s: f64, arm: ArmName, kind: FaultKind) -> FaultSpec {
    FaultSpec {
        t_s,
        arm: Some(arm),
        joint: None,
        kind,
        value: None,
        duration_s: None,
        direction: None,
        motor_pos_follows: None,
        camera: None,
        thread: None,
    }
}

struct Rig {
    clock: Arc<SimClock>,
    world: World,
    left: MemEndpoint,
    left_leader: MemEndpoint,
    fb: FollowerFeedback,
    leader: LeaderReader,
    errors: u64,
    profile: FirmwareProfile,
}

impl Rig {
    fn new(config: WorldConfig, faults: Vec<FaultSpec>) -> Rig {
        let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
        let world = World::new(config, clock.clone(), FaultSchedule::new(faults).unwrap());
        let left = world.network().take("left").unwrap();
        let left_leader = world.network().take("left_leader").unwrap();
        Rig {
            clock,
            world,
            left,
            left_leader,
            fb: FollowerFeedback::default(),
            leader: LeaderReader::new(LeaderReaderConfig::default()),
            errors: 0,
            profile: FirmwareProfile::SDK_DEFAULT,
        }
    }

    fn tick(&mut self, batch: &TxBatch) {
        let _ = batch.send_all(&mut self.left);
        self.clock.advance(DT);
        self.world.step();
        while let Some(rx) = self.left.try_recv() {
            if self.fb.ingest(&rx, &self.profile).is_err() {
                self.errors += 1;
            }
        }
        while let Some(rx) = self.left_leader.try_recv() {
            let _ = self.leader.ingest(&rx, &self.profile);
        }
    }

    fn run(&mut self, seconds: f64) {
        let empty = TxBatch::new();
        for _ in 0..(seconds / DT.as_secs_f64()).round() as usize {
            self.tick(&empty);
        }
    }

    fn t_s(&self) -> f64 {
        self.world.t_s()
    }

    fn enable(&mut self) -> Holding {
        let mut q = StartupQueries::new(QueryConfig::default());
        let mut batch = TxBatch::new();
        self.tick(&batch);
        let results = loop {
            batch.clear();
            match q.step(self.clock.now(), &self.fb, &mut batch).unwrap() {
                Step::Pending => self.tick(&batch),
                Step::Done(r) => break r,
                Step::Failed(e) => panic!("{e}"),
            }
        };
        let asset = PIPER_LIMITS_RAD;
        let limits = hard_limits(&results.limits, &asset, 1f64.to_radians()).unwrap();
        let mut seq = EnableSequence::new(EnableConfig::default(), limits);
        loop {
            batch.clear();
            match seq.step(self.clock.now(), &self.fb, &NoGate, &self.profile, &mut batch) {
                Step::Pending => self.tick(&batch),
                Step::Done(h) => {
                    self.tick(&batch);
                    return h;
                }
                Step::Failed(e) => panic!("{e}"),
            }
        }
    }

    /// Streams `q` at 200 Hz for `seconds`.
    fn stream(&mut self, q: [f64; 6], seconds: f64) {
        let cmd = FollowerCommand {
            q_rad: q,
            gripper_stroke_m: 0.0,
            gripper_effort_n_m: 1.0,
            gripper_code: GripperCode::Enable,
            speed_pct: 100,
        };
        let mut batch = TxBatch::new();
        for _ in 0..(seconds / DT.as_secs_f64()).round() as usize {
            batch.clear();
            push_tick_commands(&mut batch, &cmd, &self.profile).unwrap();
            self.tick(&batch);
        }
    }

    fn q(&self) -> [f64; 6] {
        self.fb.joint_state().unwrap().q_rad
    }
}

#[test]
fn start_up_from_the_rest_pose_and_a_move() {
    let mut rig = Rig::new(WorldConfig::default(), vec![]);
    let hold = rig.enable();
    assert_eq!(hold.hold_q_rad, [0.0; 6]);
    assert_eq!(rig.fb.firmware_version(), Some(FirmwareVersion::S_V1_8_6));
    assert!(rig.fb.all_joints_enabled_since(MonoTime::ZERO));
    // A move through MOVE J reaches its target.
    let target = [0.3, 0.8, -0.6, 0.2, 0.3, -0.4];
    rig.stream(target, 2.0);
    let q = rig.q();
    for i in 0..6 {
        assert!((q[i] - target[i]).abs() < 1e-3, "J{} at {} not {}", i + 1, q[i], target[i]);
    }
    // The end pose comes from the DH table: at q = 0 it was the SDK's zero pose.
    let pose = rig.fb.end_pose().unwrap();
    assert!(pose.xyz_m[2] > 0.1);
}

#[test]
fn a_stale_firmware_target_never_runs_during_start_up() {
    let mut spec = fault(0.0, ArmName::Left, FaultKind::StaleFirmwareTarget);
    spec.value = Some(0.5);
    let mut rig = Rig::new(WorldConfig::default(), vec![spec]);
    rig.run(0.05);
    let stale = rig.world.follower(ArmName::Left).unwrap().target_rad;
    assert!((stale[0] - 0.5).abs() < 1e-9, "the stale target is in place");
    rig.enable();
    rig.run(1.0);
    let q = rig.world.follower(ArmName::Left).unwrap().q_rad;
    assert!(q.iter().all(|v| v.abs() < 1e-6), "the arm stayed at rest: {q:?}");

    // Without hvla's sequence (MOVE J straight away) the same stale target does run: the test can fail.
    let mut spec = fault(0.0, ArmName::Left, FaultKind::StaleFirmwareTarget);
    spec.value = Some(0.5);
    let mut rig = Rig::new(WorldConfig::default(), vec![spec]);
    let mut batch = TxBatch::new();
    batch.push(hvla_drivers::arm::commands::enable_all()).unwrap();
    batch.push(hvla_drivers::arm::commands::mode_move_j(100).encode(&rig.profile).unwrap()).unwrap();
    rig.run(0.05);
    rig.tick(&batch);
    rig.run(1.0);
    let q = rig.world.follower(ArmName::Left).unwrap().q_rad;
    assert!(q[0] > 0.4, "a naive start-up executes the stale target: {q:?}");
}

#[test]
fn e_stop_sags_and_reset_drops_then_re_enables() {
    let mut rig = Rig::new(WorldConfig::default(), vec![]);
    rig.enable();
    rig.stream([0.0, 1.0, -1.0, 0.0, 0.0, 0.0], 1.5);
    let mut batch = TxBatch::new();
    batch.push(emergency_stop()).unwrap();
    rig.tick(&batch);
    rig.run(0.5);
    assert_eq!(rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::EmergencyStop);
    let q = rig.q();
    assert!(q[1] < 1.0 - 0.01 && q[1] > 0.9, "J2 sinks slowly under damping: {}", q[1]);
    // Reset: power cut, the links fall to rest, the drivers report disabled.
    batch.clear();
    batch.push(reset_drops_arm()).unwrap();
    rig.tick(&batch);
    rig.run(1.0);
    let q = rig.q();
    assert!(q[1].abs() < 1e-3 && q[2].abs() < 1e-3, "J2/J3 dropped to rest: {q:?}");
    assert_eq!(rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::Normal);
    let now = rig.clock.now();
    assert_eq!(rig.fb.joints_not_enabled_since(now - Duration::from_millis(30)), 0x3F);
}

#[test]
fn feedback_rates_over_ten_simulated_seconds() {
    let mut rig = Rig::new(WorldConfig { log_frames: true, ..Default::default() }, vec![]);
    rig.run(10.0);
    let log = rig.world.frame_log().unwrap();
    let left_bus = rig.world.bus_names().iter().position(|n| *n == "left").unwrap() as u8;
    let mut counts: HashMap<u16, u64> = HashMap::new();
    for f in log.iter().filter(|f| f.bus == left_bus) {
        *counts.entry(f.frame.id()).or_default() += 1;
    }
    for id in (0x2A1..=0x2A8).chain(0x251..=0x256) {
        let hz = counts[&id] as f64 / 10.0;
        assert!((hz - 200.0).abs() <= 2.0, "0x{id:03X} at {hz} Hz");
    }
    for id in 0x261..=0x266 {
        let hz = counts[&id] as f64 / 10.0;
        assert!((hz - 40.0).abs() <= 0.4, "0x{id:03X} at {hz} Hz");
    }
    let total: u64 = counts.values().sum();
    assert!(
        (total as f64 / 10.0 - 3040.0).abs() < 30.4,
        "one arm emits about 3040 frames/s, got {}",
        total as f64 / 10.0
    );
    // The leader: 5 frames per cycle at 200 Hz.
    let rate = rig.leader.emission_rate_hz().unwrap();
    assert!((rate - 200.0).abs() < 2.0, "leader at {rate} Hz");
}

fn run_logged(seed: u64) -> Vec<u8> {
    let mut drop = fault(0.5, ArmName::Left, FaultKind::FrameDropRate);
    drop.value = Some(0.2);
    let mut jitter = fault(1.0, ArmName::Left, FaultKind::JitterS);
    jitter.value = Some(0.004);
    let config = WorldConfig {
        seed,
        log_frames: true,
        left_leader: Some(LeaderConfig {
            script: LeaderScript::Sine {
                center_rad: [0.0, 0.5, -0.5, 0.0, 0.0, 0.0],
                amplitude_rad: [0.2; 6],
                period_s: 2.0,
                stroke_max_m: 0.05,
            },
            emit_hz: 200.0,
            ..LeaderConfig::default()
        }),
        ..Default::default()
    };
    let mut rig = Rig::new(config, vec![drop, jitter]);
    rig.enable();
    rig.stream([0.2, 0.5, -0.4, 0.0, 0.1, 0.0], 1.0);
    rig.world.frame_log_bytes()
}

#[test]
fn same_seed_and_script_give_byte_identical_frame_logs() {
    let a = run_logged(7);
    let b = run_logged(7);
    assert!(a.len() > 100_000);
    assert!(a == b, "two runs with seed 7 differ");
    assert!(run_logged(8) != a, "another seed drops other frames");
}

struct Probe {
    rig: Rig,
}

impl Probe {
    fn with(specs: Vec<FaultSpec>) -> Probe {
        let mut rig = Rig::new(WorldConfig::default(), specs);
        rig.enable();
        Probe { rig }
    }
}

#[test]
fn every_fault_kind_is_visible_to_the_driver_as_the_real_fault_would_be() {
    // feedback_stop: nothing arrives; the joint state goes stale.
    let mut p = Probe::with(vec![]);
    let t = p.rig.t_s();
    let mut spec = fault(t + 0.1, ArmName::Left, FaultKind::FeedbackStop);
    spec.duration_s = Some(0.2);
    let mut p2 = Probe::with(vec![spec]);
    p2.rig.run(0.2);
    let now = p2.rig.clock.now();
    assert!(p2.rig.fb.joints_fresh(now, Duration::from_millis(25)).is_none(), "feedback_stop: stale");
    p2.rig.run(0.2);
    assert!(p2.rig.fb.joints_fresh(p2.rig.clock.now(), Duration::from_millis(25)).is_some(), "and back after it");
    p.rig.run(0.01);

    // Every fault below starts just after start-up ends (the same time in every run: simulated).
    let enabled_at = Probe::with(vec![]).rig.t_s();
    // feedback_frozen_values: frames keep coming, angles bit-identical while the arm moves.
    let t0 = enabled_at + 0.05;
    let mut p = Probe::with(vec![fault(t0, ArmName::Left, FaultKind::FeedbackFrozenValues)]);
    p.rig.stream([0.5, 0.5, -0.5, 0.0, 0.0, 0.0], 0.1);
    assert!(p.rig.t_s() > t0 + 0.02);
    let before = p.rig.q();
    p.rig.stream([0.5, 0.5, -0.5, 0.0, 0.0, 0.0], 0.4);
    assert_eq!(p.rig.q(), before, "frozen: bit-identical");
    assert!(p.rig.world.follower(ArmName::Left).unwrap().q_rad[0] > 0.1, "while the arm really moved");

    // bus_off and bus_error_passive: the bus state; nothing can be sent when off.
    let p = Probe::with(vec![fault(0.0, ArmName::Left, FaultKind::BusErrorPassive)]);
    assert_eq!(p.rig.left.state(), BusState::ErrorPassive);
    let t = p.rig.t_s();
    let mut p = Probe::with(vec![fault(t + 0.05, ArmName::Left, FaultKind::BusOff)]);
    p.rig.run(0.1);
    assert_eq!(p.rig.left.state(), BusState::BusOff);
    assert_eq!(p.rig.left.send(&emergency_stop()), Err(SendError::NotSending(BusState::BusOff)));

    // tx_queue_full: hvla's sends are refused and counted.
    let mut p = Probe::with(vec![fault(enabled_at + 0.05, ArmName::Left, FaultKind::TxQueueFull)]);
    p.rig.run(0.5);
    assert_eq!(p.rig.left.send(&emergency_stop()), Err(SendError::QueueFull));
    assert!(p.rig.left.counters().tx_dropped >= 1);

    // frame_drop_rate 0.2 (rx): about a fifth of the feedback is missing.
    let mut spec = fault(0.0, ArmName::Left, FaultKind::FrameDropRate);
    spec.value = Some(0.2);
    spec.direction = Some(hvla_hil_mock::faults::Direction::Rx);
    let mut rig = Rig::new(WorldConfig::default(), vec![spec]);
    rig.run(2.0);
    let got = rig.left.counters().rx_frames as f64 / 2.0;
    assert!((got / 3040.0 - 0.8).abs() < 0.03, "{got} frames/s with 20 % dropped");

    // delay_s 0.02 (rx): frames arrive 20 ms after they were sent.
    let mut spec = fault(0.0, ArmName::Left, FaultKind::DelayS);
    spec.value = Some(0.02);
    spec.direction = Some(hvla_hil_mock::faults::Direction::Rx);
    let mut rig = Rig::new(WorldConfig::default(), vec![spec]);
    rig.run(0.015);
    assert!(rig.fb.joint_state().is_none(), "nothing has arrived 15 ms in");
    rig.run(0.01);
    assert!(rig.fb.joint_state().is_some(), "the first frames arrive after 20 ms");

    // corrupt_frames and wrong_length: the decoder sees garbage or refuses it, counted.
    let mut rig = Rig::new(WorldConfig::default(), vec![fault(0.0, ArmName::Left, FaultKind::WrongLength)]);
    rig.run(0.1);
    assert!(rig.errors > 100 && rig.fb.joint_state().is_none(), "wrong_length: every frame refused");
    let mut rig = Rig::new(WorldConfig::default(), vec![fault(0.0, ArmName::Left, FaultKind::CorruptFrames)]);
    rig.run(0.1);
    let q = rig.fb.joint_state().unwrap().q_rad;
    assert!(q.iter().any(|v| v.abs() > 0.01), "corrupt_frames: the values are garbage: {q:?}");

    // motor_disable J3: its enable bit drops and the link falls.
    let mut spec = fault(enabled_at + 0.05, ArmName::Left, FaultKind::MotorDisable);
    spec.joint = Some(3);
    let mut p = Probe::with(vec![spec]);
    p.rig.stream([0.0, 0.5, -0.5, 0.0, 0.0, 0.0], 1.0);
    let low = p.rig.fb.low_speed[2].unwrap().value.status;
    assert!(!low.driver_enabled() && p.rig.fb.low_speed[1].unwrap().value.status.driver_enabled());

    // temperature_bit J5, comm_error_bit J2, arm_status 0x09, gripper_status_bit 2.
    let mut temp = fault(0.0, ArmName::Left, FaultKind::TemperatureBit);
    temp.joint = Some(5);
    let mut comm = fault(0.0, ArmName::Left, FaultKind::CommErrorBit);
    comm.joint = Some(2);
    let mut grip = fault(0.0, ArmName::Left, FaultKind::GripperStatusBit);
    grip.value = Some(2.0);
    let mut rig = Rig::new(WorldConfig::default(), vec![temp, comm, grip]);
    rig.run(0.1);
    assert!(rig.fb.low_speed[4].unwrap().value.status.motor_over_temperature());
    let st = rig.fb.arm_status.unwrap().value;
    assert!(st.communication_error.j2() && st.arm_status == ArmStatusCode::JointCommunicationError);
    assert!(rig.fb.gripper.unwrap().value.status.driver_over_current());
    let mut code = fault(0.0, ArmName::Left, FaultKind::ArmStatus);
    code.value = Some(9.0);
    let mut rig = Rig::new(WorldConfig::default(), vec![code]);
    rig.run(0.05);
    assert_eq!(rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::JointStateAbnormal);

    // corrupt_limits: 0x473 reports min = max = −0.1°, so hvla refuses the limits.
    let mut rig = Rig::new(WorldConfig::default(), vec![fault(0.0, ArmName::Left, FaultKind::CorruptLimits)]);
    let mut q = StartupQueries::new(QueryConfig::default());
    let mut batch = TxBatch::new();
    let results = loop {
        batch.clear();
        match q.step(rig.clock.now(), &rig.fb, &mut batch).unwrap() {
            Step::Pending => rig.tick(&batch),
            Step::Done(r) => break r,
            Step::Failed(e) => panic!("{e}"),
        }
    };
    assert!(matches!(
        hard_limits(&results.limits, &PIPER_LIMITS_RAD, 1f64.to_radians()),
        Err(LimitsError::Inverted { .. })
    ));

    // silent_drift J5 0.1 rad: the angle feedback does not move; the motor position does only if it follows.
    for follows in [true, false] {
        let mut spec = fault(enabled_at + 0.05, ArmName::Left, FaultKind::SilentDrift);
        spec.joint = Some(5);
        spec.value = Some(0.1);
        spec.motor_pos_follows = Some(follows);
        let mut p = Probe::with(vec![spec]);
        p.rig.stream([0.0; 6], 0.5);
        let angle = p.rig.q()[4];
        let motor = p.rig.fb.high_speed[4].unwrap().value.position_rad;
        assert!(angle.abs() < 1e-3, "angle feedback still says the target");
        if follows {
            assert!((motor - angle - 0.1).abs() < 2e-3, "motor position shows the drift: {motor}");
        } else {
            assert!((motor - angle).abs() < 2e-3, "motor position hides the drift too");
        }
    }

    // estop_button: status 0x01, the arm damps.
    let mut p = Probe::with(vec![fault(enabled_at + 0.05, ArmName::Left, FaultKind::EstopButton)]);
    p.rig.run(0.3);
    assert_eq!(p.rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::EmergencyStop);

    // leader_emit_hz 0 (silent leader) and leader_jump_rad.
    let mut silent = fault(0.5, ArmName::LeftLeader, FaultKind::LeaderEmitHz);
    silent.value = Some(0.0);
    let mut rig = Rig::new(WorldConfig::default(), vec![silent]);
    rig.run(1.0);
    let now = rig.clock.now();
    assert!(rig.leader.state(now, Duration::from_millis(50)).is_none(), "a silent leader goes stale");
    let mut jump = fault(0.5, ArmName::LeftLeader, FaultKind::LeaderJumpRad);
    jump.value = Some(0.3);
    jump.joint = Some(1);
    let mut rig = Rig::new(WorldConfig::default(), vec![jump]);
    rig.run(0.4);
    let mut max_jump: f64 = 0.0;
    for _ in 0..40 {
        rig.run(0.005);
        max_jump = max_jump.max(rig.leader.latest().unwrap().jump_rad);
    }
    assert!((max_jump - 0.3).abs() < 1e-3, "jump {max_jump}");

    // Daemon-side faults are handed to the daemon.
    let cam = FaultSpec {
        camera: Some("cam_left_wrist".into()),
        arm: None,
        ..fault(0.0, ArmName::Left, FaultKind::CameraStop)
    };
    let solver = FaultSpec { arm: None, ..fault(0.0, ArmName::Left, FaultKind::SolverFail) };
    let panic =
        FaultSpec { arm: None, thread: Some("policy".into()), ..fault(0.0, ArmName::Left, FaultKind::ThreadPanic) };
    let mut overrun = fault(0.0, ArmName::Left, FaultKind::TickOverrunS);
    overrun.arm = None;
    overrun.value = Some(0.004);
    let mut rig = Rig::new(WorldConfig::default(), vec![cam, solver, panic, overrun]);
    rig.run(0.01);
    let d = rig.world.daemon_faults();
    assert_eq!(d.cameras_stopped, vec!["cam_left_wrist"]);
    assert!(
        d.solver_fail && d.threads_panicking == vec!["policy".to_string()] && (d.tick_overrun_s - 0.004).abs() < 1e-12
    );
}

#[test]
fn bad_fault_entries_name_the_key() {
    let cases: Vec<(&str, &str)> = vec![
        ("t_s = 1.0\nkind = \"motor_disable\"\narm = \"left\"", "`joint`"),
        ("t_s = 1.0\nkind = \"frame_drop_rate\"\narm = \"left\"\nvalue = 1.5", "`value`"),
        ("t_s = 1.0\nkind = \"feedback_stop\"", "`arm`"),
        ("t_s = 1.0\nkind = \"camera_stop\"\ncamera = \"cam_top\"", "`camera`"),
        ("t_s = -1.0\nkind = \"bus_off\"\narm = \"left\"", "`t_s`"),
        ("t_s = 1.0\nkind = \"leader_emit_hz\"\narm = \"left\"\nvalue = 0.0", "`arm`"),
        ("t_s = 1.0\nkind = \"bus_off\"\narm = \"left\"\ndirection = \"rx\"", "`direction`"),
    ];
    for (text, key) in cases {
        let spec: FaultSpec = toml::from_str(text).unwrap();
        let err = FaultSchedule::new(vec![spec]).unwrap_err();
        assert!(err.to_string().contains(key), "{text}: {err}");
    }
    // Unknown keys and kinds are refused by the parser, naming them.
    let err = toml::from_str::<FaultSpec>("t_s = 1.0\nkind = \"bus_off\"\narm = \"left\"\nvalu = 1").unwrap_err();
    assert!(err.to_string().contains("valu"), "{err}");
    let err = toml::from_str::<FaultSpec>("t_s = 1.0\nkind = \"gremlins\"\narm = \"left\"").unwrap_err();
    assert!(err.to_string().contains("gremlins"), "{err}");
}

#[test]
fn shared_bus_firmware_teleop_is_seen_passively() {
    use hvla_hil_mock::world::Topology;
    let config = WorldConfig {
        topology: Topology::SharedLeaderFollowerBus,
        left_leader: Some(LeaderConfig {
            script: LeaderScript::Hold { q_rad: [0.2, 0.4, -0.3, 0.0, 0.0, 0.0], stroke_m: 0.03 },
            emit_hz: 200.0,
            ..LeaderConfig::default()
        }),
        ..Default::default()
    };
    let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
    let mut world = World::new(config, clock.clone(), FaultSchedule::default());
    assert!(world.network().take("left_leader").is_none(), "no separate leader bus in this wiring");
    let mut host = world.network().take("left").unwrap();
    let p = FirmwareProfile::SDK_DEFAULT;
    // The follower is enabled (as an operator would before teleop); then its leader drives it.
    host.send(&hvla_drivers::arm::commands::enable_all()).unwrap();
    let mut fb = FollowerFeedback::default();
    let mut leader = LeaderReader::new(LeaderReaderConfig::default());
    for _ in 0..400 {
        clock.advance(DT);
        world.step();
        while let Some(rx) = host.try_recv() {
            let _ = fb.ingest(&rx, &p);
            let _ = leader.ingest(&rx, &p);
        }
    }
    // hvla hears both sides on one bus: the leader's commands and the follower's feedback.
    let l = leader.latest().unwrap();
    assert!((l.q_rad[0] - 0.2).abs() < 1e-5);
    let q = fb.joint_state().unwrap().q_rad;
    assert!((q[0] - 0.2).abs() < 1e-3 && (q[1] - 0.4).abs() < 1e-3, "the follower followed its leader: {q:?}");
    assert!(fb.counters.foreign_commands > 0, "the leader's commands are foreign to the follower aggregator");
}

#[test]
fn contact_between_the_followers_and_with_the_table_is_reported_like_the_firmware_and_counted() {
    use hvla_hil_mock::contact::{CapsuleContact, ContactConfig};
    use hvla_hil_mock::firmware::FollowerConfig;
    use std::f64::consts::FRAC_PI_2;
    let contact = CapsuleContact::new(&ContactConfig::default()).expect("the bundled URDF loads");
    // The right arm stands stretched toward the left one (bases 0.6 m apart on y).
    let right = FollowerConfig { initial_q_rad: [FRAC_PI_2, 1.0, -1.0, 0.0, 0.0, 0.0], ..Default::default() };
    let config = WorldConfig { contact: Some(Box::new(contact)), right, ..Default::default() };
    let mut rig = Rig::new(config, vec![]);
    rig.enable();
    assert_eq!(rig.world.contact_events(), [0, 0], "no contact at rest");
    // The left arm reaches toward the right one until they touch.
    rig.stream([-FRAC_PI_2, 1.0, -1.0, 0.0, 0.0, 0.0], 3.0);
    assert_eq!(rig.world.contact_events(), [1, 1], "one contact began, seen by both arms");
    assert_eq!(rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::Collision);
    assert!(rig.fb.low_speed[0].unwrap().value.status.collision_protection_triggered());
    // Back away: the status clears.
    rig.stream([0.0, 0.5, -0.5, 0.0, 0.0, 0.0], 3.0);
    assert_eq!(rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::Normal);
    // Down into the table: a second contact, the left arm's alone.
    rig.stream([0.0, 1.8, -0.5, 0.0, 0.0, 0.0], 3.0);
    assert_eq!(rig.world.contact_events(), [2, 1]);
    assert_eq!(rig.fb.arm_status.unwrap().value.arm_status, ArmStatusCode::Collision);
}

#[test]
fn a_leader_goes_home_on_0x191_and_the_hand_takes_over_again_after_restore_drag() {
    let config = WorldConfig {
        left_leader: Some(LeaderConfig {
            script: LeaderScript::Hold { q_rad: [0.4, 0.8, -0.6, 0.0, 0.3, 0.0], stroke_m: 0.03 },
            ..LeaderConfig::default()
        }),
        ..Default::default()
    };
    let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
    let mut world = World::new(config, clock.clone(), FaultSchedule::default());
    let mut host = world.network().take("left_leader").unwrap();
    let p = FirmwareProfile::SDK_DEFAULT;
    let mut reader = LeaderReader::new(LeaderReaderConfig::default());
    let run = |world: &mut World, host: &mut MemEndpoint, reader: &mut LeaderReader, seconds: f64| {
        for _ in 0..(seconds / DT.as_secs_f64()).round() as usize {
            clock.advance(DT);
            world.step();
            while let Some(rx) = host.try_recv() {
                let _ = reader.ingest(&rx, &p);
            }
        }
    };
    run(&mut world, &mut host, &mut reader, 0.5);
    assert!((reader.latest().unwrap().q_rad[1] - 0.8).abs() < 1e-5);
    let home = Message::LeaderHomeRequest(LeaderHomeRequest::new(LeaderHomeMode::LeaderHome)).encode(&p).unwrap();
    host.send(&home).unwrap();
    // 0.8 rad at 0.5 rad/s: home after 1.6 s; its emitted angles never jump on the way.
    let mut max_jump = 0.0f64;
    for _ in 0..(2.0 / DT.as_secs_f64()) as usize {
        run(&mut world, &mut host, &mut reader, DT.as_secs_f64());
        max_jump = max_jump.max(reader.latest().unwrap().jump_rad);
    }
    let q = reader.latest().unwrap().q_rad;
    assert!(q.iter().all(|v| v.abs() < 1e-5), "home: {q:?}");
    assert!(max_jump < 0.01, "homing moves smoothly: {max_jump}");
    assert_eq!(world.leader(ArmName::LeftLeader).unwrap().home_requests, 1);
    let drag = Message::LeaderHomeRequest(LeaderHomeRequest::new(LeaderHomeMode::RestoreDrag)).encode(&p).unwrap();
    host.send(&drag).unwrap();
    run(&mut world, &mut host, &mut reader, 3.0);
    let q = reader.latest().unwrap().q_rad;
    assert!((q[1] - 0.8).abs() < 1e-5, "the script's pose again after the blend: {q:?}");
}
