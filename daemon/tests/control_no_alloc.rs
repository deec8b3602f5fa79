//! The control loop allocates nothing per tick: thousands of ticks of the full loop (enable, hold, chunks with
//! switches and blends, projected ticks, a protective stop, parking, disable) under a counting allocator. clarabel's
//! own allocations inside the projection are attributed by its thread-local flag and must stay ≤ 1 per solve.

use hvla_daemon::config::Config;
use hvla_daemon::control::JOINTS;
use hvla_daemon::control::sim::{SimRig, joint_chunk};
use hvla_drivers::time::MonoTime;
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::WorldConfig;
use hvla_safety::supervisor::{OperatorCommand, State};

mod counting_alloc;

use counting_alloc::{CountingAllocator, counts};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn thousands_of_ticks_of_the_full_loop_allocate_nothing_of_ours() {
    let config = Config::default_in_process();
    let mut world = WorldConfig::default();
    // A stretched pose so fast J1 motion meets the TCP cap (projected ticks, clarabel solves).
    let reach = [0.0, 1.6, -0.6, 0.0, 0.0, 0.0];
    world.left.initial_q_rad = reach;
    world.right.initial_q_rad = reach;
    let mut rig = SimRig::new(&config, world, FaultSchedule::default()).expect("rig");
    let period = rig.period_ns();
    let mut deadline = rig.now_ns();
    let mut ours = 0usize;
    let mut solver = 0usize;
    let mut solves = 0usize;
    let mut ticks = 0usize;
    let mut max_ours_tick = (0usize, 0usize);
    let mut tick = |rig: &mut SimRig, op: Option<OperatorCommand>| {
        deadline += period;
        let now = MonoTime::from_nanos(deadline);
        use hvla_daemon::control::pacer::Pacer;
        let now = rig.pacer.wait_until(now);
        let (o0, s0) = counts();
        let rec = *rig.ctl.tick(now, op, false);
        let (o1, s1) = counts();
        ours += o1 - o0;
        solver += s1 - s0;
        solves += usize::from(rig.ctl.projection().solver.solves) * usize::from(rec.flags.projected);
        ticks += 1;
        if o1 - o0 > 0 && max_ours_tick.1 == 0 {
            max_ours_tick = (ticks, o1 - o0);
        }
        rec
    };
    tick(&mut rig, Some(OperatorCommand::Start));
    for _ in 0..1500 {
        if tick(&mut rig, None).state == State::Holding {
            break;
        }
    }
    assert_eq!(rig.ctl.state(), State::Holding);
    tick(&mut rig, Some(OperatorCommand::Start));
    assert_eq!(rig.ctl.state(), State::Running);
    // Chunks: a slow one, then fast overlapping ones that meet the TCP cap, a switch every 0.3 s.
    for n in 0..8u64 {
        let t_obs = rig.now_ns() - 20_000_000;
        let speed = if n < 2 { 0.2 } else { 1.4 };
        let t0 = t_obs as f64 * 1e-9;
        let base = *rig.ctl.q_sent_rad();
        let chunk = joint_chunk(t_obs, 30.0, if n % 2 == 0 { 1.0 } else { 0.0 }, move |t| {
            let mut q: [f64; JOINTS] = base;
            let s = (t - t0).max(0.0);
            q[0] += speed * s * if n % 4 < 2 { 1.0 } else { -1.0 };
            q[6] -= speed * s * if n % 4 < 2 { 1.0 } else { -1.0 };
            q
        });
        rig.publish(&chunk);
        for _ in 0..60 {
            tick(&mut rig, None);
        }
    }
    // An operator stop (protective stop → Holding), start again, then park and disable.
    tick(&mut rig, Some(OperatorCommand::Stop));
    for _ in 0..400 {
        tick(&mut rig, None);
    }
    tick(&mut rig, Some(OperatorCommand::Park));
    for _ in 0..3000 {
        let rec = tick(&mut rig, None);
        if rec.state == State::Disabled && rig.ctl.supervisor_output().exit.is_some() {
            break;
        }
    }
    for _ in 0..20 {
        tick(&mut rig, None);
    }
    assert!(ticks > 2000, "only {ticks} ticks");
    assert!(rig.ctl.counters().projected_ticks > 0, "no projected tick: clarabel never ran");
    assert!(rig.ctl.counters().chunks_received >= 8);
    assert_eq!(ours, 0, "hvla code allocated {ours} times over {ticks} ticks (first at tick {:?})", max_ours_tick);
    assert!(solver <= solves, "clarabel allocated {solver} times in {solves} solves");
    eprintln!(
        "{ticks} ticks: 0 allocations of ours; clarabel {solver} in {solves} solves; state {:?}",
        rig.ctl.state()
    );
}

#[test]
fn teleop_ticks_allocate_nothing_of_ours_either() {
    use hvla_daemon::teleop::TeleopCommand;
    use hvla_hil_mock::faults::{ArmName, FaultKind, FaultSpec};
    use hvla_hil_mock::leader::{LeaderConfig, LeaderScript};
    let config = Config::default_in_process();
    let pose = [0.0, 0.8, -0.8, 0.0, 0.4, 0.0];
    let leader = |sign: f64| LeaderConfig {
        // Away from the follower (align), then swinging, J1 toward the other arm (projected ticks).
        script: LeaderScript::Sine {
            center_rad: [0.3 * sign, 0.8, -0.8, 0.0, 0.4, 0.0],
            amplitude_rad: [0.9 * sign, 0.1, 0.0, 0.2, 0.0, 0.3],
            period_s: 3.0,
            stroke_max_m: 0.05,
        },
        ..LeaderConfig::default()
    };
    let mut world =
        WorldConfig { left_leader: Some(leader(-1.0)), right_leader: Some(leader(1.0)), ..Default::default() };
    world.left.initial_q_rad = pose;
    world.right.initial_q_rad = pose;
    // A jump on the left leader and a silent right leader on the way (disengage paths).
    let fault = |t_s: f64, arm, kind, value| FaultSpec {
        t_s,
        arm: Some(arm),
        joint: None,
        kind,
        value: Some(value),
        duration_s: Some(0.5),
        direction: None,
        motor_pos_follows: None,
        camera: None,
        thread: None,
    };
    let faults = FaultSchedule::new(vec![
        fault(9.0, ArmName::LeftLeader, FaultKind::LeaderJumpRad, 0.3),
        fault(10.0, ArmName::RightLeader, FaultKind::LeaderEmitHz, 0.0),
    ])
    .expect("faults");
    let mut rig = SimRig::teleop(&config, world, faults).expect("rig");
    let (mut ours, mut ticks, mut engaged_ticks) = (0usize, 0usize, 0usize);
    let mut tick = |rig: &mut SimRig, op: Option<OperatorCommand>| {
        use hvla_daemon::control::pacer::Pacer;
        let deadline = rig.now_ns() + rig.period_ns();
        let now = rig.pacer.wait_until(MonoTime::from_nanos(deadline));
        let (o0, _) = counts();
        let rec = *rig.ctl.tick(now, op, false);
        let (o1, _) = counts();
        ours += o1 - o0;
        ticks += 1;
        engaged_ticks += usize::from(rig.ctl.teleop_engaged(0) || rig.ctl.teleop_engaged(1));
        rec
    };
    tick(&mut rig, Some(OperatorCommand::Start));
    for _ in 0..1500 {
        if tick(&mut rig, None).state == State::Holding {
            break;
        }
    }
    tick(&mut rig, Some(OperatorCommand::Start));
    assert_eq!(rig.ctl.state(), State::Running);
    // Commands go through the same per-tick path as the operator's (no allocation either).
    rig.ctl.teleop_command(TeleopCommand::Align, None);
    for _ in 0..2000 {
        tick(&mut rig, None);
    }
    rig.ctl.request_leader_home();
    for _ in 0..400 {
        tick(&mut rig, None);
    }
    rig.ctl.teleop_command(TeleopCommand::Engage, None);
    for _ in 0..400 {
        tick(&mut rig, None);
    }
    let counters = rig.ctl.teleop_counters().expect("teleop");
    assert!(engaged_ticks > 500, "engaged only {engaged_ticks} ticks");
    assert!(counters.disengaged_jump >= 1 && counters.disengaged_stale >= 1, "{counters:?}");
    assert_eq!(counters.home_requests, 1);
    assert_eq!(ours, 0, "teleop ticks allocated {ours} times over {ticks} ticks");
    eprintln!("{ticks} teleop ticks ({engaged_ticks} engaged): 0 allocations of ours; {counters:?}");
}
