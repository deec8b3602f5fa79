//! A counting allocator proves a supervisor tick allocates nothing, through every state, with events, refusals and
//! transitions (SPEC §5 allocation rule); the start-up check allocates nothing either.

mod counting_alloc;
mod supervisor_support;

use std::hint::black_box;

use hvla_safety::kinematics::{ArmModel, KinematicsConfig, ZeroVariant, bundled_urdf_path};
use hvla_safety::supervisor::{
    BusHealth, CommissioningProfile, EnableCheckInput, EnableReport, OperatorCommand, Reason, StartupConfig,
    StartupGate, State, SupervisorConfig,
};
use supervisor_support::{MS, Rig};

#[global_allocator]
static GLOBAL: counting_alloc::CountingAllocator = counting_alloc::CountingAllocator;

use counting_alloc::allocations_in;

#[test]
fn a_tick_allocates_nothing_in_any_state() {
    let profile = CommissioningProfile { joint_minus_motor_rad: [0.0; 6] };
    let mut r = Rig::with(SupervisorConfig::default(), Some(profile));
    let mut states = [false; 8];
    let n = allocations_in(|| {
        let mut mark = |r: &mut Rig| states[r.state() as usize] = true;
        // Disabled → Enabling → Holding → Running with every kind of event on the way.
        r.op(OperatorCommand::Start);
        mark(&mut r);
        r.input.enable = [EnableReport::Done; 2];
        r.tick();
        r.input.enable = [EnableReport::Pending; 2];
        mark(&mut r);
        r.op(OperatorCommand::Start);
        mark(&mut r);
        r.input.arms[0].joint_feedback_age_ns = Some(30 * MS);
        r.input.arms[1].bus = BusHealth::ErrorPassive;
        r.input.arms[1].arm_status = 0x02;
        r.input.deadline_missed = true;
        r.run_for(600 * MS);
        r.input.arms[0].joint_feedback_age_ns = Some(2 * MS);
        r.input.deadline_missed = false;
        r.input.starved = true;
        r.run_for(2_100 * MS); // starvation → Stopping → Holding
        mark(&mut r);
        r.input.starved = false;
        r.op(OperatorCommand::Start);
        r.input.arms[0].qd_cmd_rad_s[0] = 0.4;
        r.op(OperatorCommand::Stop);
        mark(&mut r);
        r.input.arms[0].qd_cmd_rad_s[0] = 0.0;
        r.tick();
        // Many simultaneous events: more than fit, counted, not allocated.
        for a in &mut r.input.arms {
            a.driver_status = [0x3F; 6];
            a.gripper_status = 0x3F;
            a.comm_error_bits = 0x3F;
            a.angle_limit_bits = 0x3F;
            a.q_meas_rad[0] += 0.3;
        }
        let out = r.tick();
        black_box(out.events.dropped());
        mark(&mut r);
        r.op(OperatorCommand::Reset); // refused
        r.input = supervisor_support::healthy_input();
        r.op(OperatorCommand::Reset);
        r.op(OperatorCommand::Estop);
        mark(&mut r);
        r.op(OperatorCommand::Reset);
        r.op(OperatorCommand::Confirm);
        r.input.enable = [EnableReport::Refused(Reason::ZeroVariantMismatch), EnableReport::Pending];
        r.tick();
        r.input.enable = [EnableReport::Pending; 2];
        r.enter_holding();
        r.op(OperatorCommand::Signal);
        mark(&mut r);
        for a in &mut r.input.arms {
            a.q_meas_rad = [0.0; 6];
            a.q_cmd_rad = [0.0; 6];
            a.motor_position_rad = [0.0; 6];
        }
        r.run_for(100 * MS);
        mark(&mut r);
    });
    assert_eq!(n, 0, "supervisor ticks allocated {n} times");
    assert_eq!(r.state(), State::Disabled);
    let missed: Vec<_> = State::ALL.iter().filter(|s| !states[**s as usize]).collect();
    assert!(missed.is_empty(), "states not visited: {missed:?}");
}

#[test]
fn the_start_up_check_allocates_nothing() {
    let load = |v| ArmModel::from_urdf_file(bundled_urdf_path(), v, &KinematicsConfig::default()).unwrap();
    let gate = StartupGate::new(
        StartupConfig::default(),
        load(ZeroVariant::Shifted2Deg),
        load(ZeroVariant::UrdfOriginal),
        Some(CommissioningProfile { joint_minus_motor_rad: [0.0; 6] }),
    )
    .unwrap();
    let l = gate.model().limits();
    let limits = std::array::from_fn(|i| (l.lower_rad[i], l.upper_rad[i]));
    let input = EnableCheckInput {
        joint_feedback_age_ns: Some(MS),
        end_pose_age_ns: Some(MS),
        motor_feedback_age_ns: Some(MS),
        end_pose_xyz_m: [0.05, 0.0, 0.2],
        firmware_limits_rad: limits,
        asset_limits_rad: limits,
        gripper_max_stroke_m: 0.07,
        ..EnableCheckInput::default()
    };
    let n = allocations_in(|| {
        for k in 0..100 {
            let mut i = input;
            i.end_pose_xyz_m[0] += f64::from(k) * 1e-4;
            black_box(gate.check(&i).is_ok());
        }
    });
    assert_eq!(n, 0);
}
