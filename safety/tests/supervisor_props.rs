//! Property tests: random input sequences never produce a transition the diagram does not allow, every output
//! is self-consistent, every action an event names is carried out, and every protective stop ends in a resume
//! (transient, exactly `resume_after_s` after its causes cleared) or in Holding (latched).

mod supervisor_support;

use hvla_safety::supervisor::{
    ALLOWED_TRANSITIONS, Action, BusHealth, CommissioningProfile, EnableReport, Motion, OperatorCommand, Reason, State,
    Supervisor, SupervisorConfig, SupervisorInput, SupervisorOutput,
};
use proptest::prelude::*;
use supervisor_support::{MS, POSE_RAD, TICK_NS, healthy_input};

const STEP_BYTES: usize = 10;

fn allowed(from: State, to: State) -> bool {
    ALLOWED_TRANSITIONS.contains(&(from, to))
}

/// The random part of one tick, decoded from bytes so that most ticks are healthy and faults come one kind at a
/// time, each lasting a random number of ticks (a burst of deadline misses, stale feedback for 100 ms, ...).
struct Decoded {
    dt_ns: u64,
    input: SupervisorInput,
}

/// One perturbation in progress: its kind, the arm, a value byte, and how many more ticks it lasts.
#[derive(Clone, Copy)]
struct Burst {
    kind: u8,
    arm: usize,
    value: u8,
    ticks_left: u8,
}

#[derive(Default)]
struct Generator {
    burst: Option<Burst>,
    tx_totals: [u64; 2],
    k: usize,
}

const KINDS: u8 = 20;

impl Generator {
    fn decode(&mut self, b: &[u8]) -> Decoded {
        self.k += 1;
        let dt_ns = match b[0] {
            0..200 => TICK_NS,
            200..215 => 0,
            215..230 => 50 * MS,
            230..245 => 600 * MS,
            _ => 2_100 * MS,
        };
        let mut input = healthy_input();
        input.operator = match b[1] {
            0..215 => None,
            215..229 => Some(OperatorCommand::Start),
            229..233 => Some(OperatorCommand::Stop),
            233..235 => Some(OperatorCommand::Estop),
            235..245 => Some(OperatorCommand::Reset),
            245..254 => Some(OperatorCommand::Confirm),
            // A shutdown is sticky, so it is rare (about one run in twenty): most of a run should be spent running.
            _ if b[3] >= 8 => None,
            254 => Some(OperatorCommand::Park),
            _ => Some(OperatorCommand::Signal),
        };
        for (i, report) in input.enable.iter_mut().enumerate() {
            *report = match (b[2] >> (3 * i)) & 7 {
                0..6 => EnableReport::Done,
                6 => EnableReport::Pending,
                _ if b[3] & 1 == 0 => EnableReport::Refused(Reason::ZeroVariantMismatch),
                _ => EnableReport::Failed(Reason::EnableTimeout),
            };
        }
        // The left arm moves in about a third of the ticks (values changing, so not frozen).
        if b[5] < 80 {
            input.arms[0].qd_cmd_rad_s[0] = 0.5;
            input.arms[0].q_meas_rad[0] += if self.k & 1 == 0 { 1e-5 } else { -1e-5 };
        }
        if self.burst.is_none() && b[4] >= 246 {
            self.burst =
                Some(Burst { kind: b[6] % KINDS, arm: usize::from(b[7] % 2), value: b[8], ticks_left: b[9] % 40 });
        }
        if let Some(burst) = self.burst.as_mut() {
            apply(burst, &mut input, &mut self.tx_totals);
            burst.ticks_left = burst.ticks_left.saturating_sub(1);
            if burst.ticks_left == 0 {
                self.burst = None;
            }
        }
        for (a, total) in input.arms.iter_mut().zip(self.tx_totals) {
            a.tx_dropped_total = total;
        }
        Decoded { dt_ns, input }
    }
}

fn apply(burst: &Burst, input: &mut SupervisorInput, tx_totals: &mut [u64; 2]) {
    let v = burst.value;
    let a = &mut input.arms[burst.arm];
    match burst.kind {
        0 => a.joint_feedback_age_ns = Some(26 * MS),
        1 => a.joint_feedback_age_ns = Some(24 * MS),
        2 => a.joint_feedback_age_ns = Some(150 * MS),
        3 => a.joint_feedback_age_ns = None,
        4 => input.deadline_missed = true,
        5 => input.starved = true,
        6 => a.measured_distance_violation = true,
        7 => a.q_meas_rad[1] += 0.2,
        8 => a.qd_cmd_rad_s[4] = 0.5, // moving with identical values: frozen once it lasts
        9 => a.arm_status = v % 20,
        10 => a.control_mode = [0x00, 0x02, 0x03][usize::from(v % 3)],
        11 => a.driver_status[usize::from(v % 6)] = v,
        12 => a.gripper_status = v,
        13 => a.bus = [BusHealth::ErrorPassive, BusHealth::BusOff, BusHealth::Down][usize::from(v % 3)],
        14 => tx_totals[burst.arm] += u64::from(v % 4),
        15 => a.current_a[1] = 5.0,
        16 => a.sanity_rejected = true,
        17 => match v % 3 {
            0 => input.solver_failed = true,
            1 => input.camera_lost = true,
            _ => input.thread_panicked = true,
        },
        18 => a.motor_position_rad[3] = POSE_RAD[3] + 0.1,
        _ => {
            for a in &mut input.arms {
                a.joint_feedback_age_ns = Some(24 * MS);
            }
        }
    }
}

fn both_still(input: &SupervisorInput) -> bool {
    input.arms.iter().all(|a| a.qd_cmd_rad_s.iter().all(|v| v.abs() < 1e-3))
}

/// What the test itself knows about transient causes in its inputs (to check resume timing from outside).
fn transient_input(input: &SupervisorInput, deadline_run: u32, state: State) -> bool {
    let stale = input.arms.iter().any(|a| a.joint_feedback_age_ns.is_none_or(|age| age > 25 * MS));
    let distance = input.arms.iter().any(|a| a.measured_distance_violation);
    stale || distance || deadline_run >= 3 || (input.starved && state == State::Running)
}

/// Checks one step; returns a description of the first violation.
fn check_step(
    before: State,
    out: &SupervisorOutput,
    input: &SupervisorInput,
    prev_exit: Option<hvla_safety::supervisor::Exit>,
) -> Result<(), String> {
    let after = out.state;
    match out.transition {
        Some(t) => {
            if (t.from, t.to) != (before, after) {
                return Err(format!("transition {t} does not match {before} → {after}"));
            }
            if !allowed(t.from, t.to) {
                return Err(format!("{t} is not in the diagram"));
            }
            if t.action.is_some() && !t.reason.is_event_reason() {
                return Err(format!("{t}: a safety action with a non-SPEC reason"));
            }
        }
        None if before != after => return Err(format!("{before} → {after} without a transition record")),
        None => {}
    }
    for e in out.events.as_slice() {
        if !e.reason.is_event_reason() {
            return Err(format!("event {e} has a transition-only reason"));
        }
    }
    // The output is self-consistent.
    let ps = out.protective_stop;
    if ps.is_some() != (out.motion == Motion::Stop) || out.freeze_gripper != ps.is_some() {
        return Err(format!("protective stop {ps:?} vs motion {:?}", out.motion));
    }
    let motion_ok = match after {
        State::Disabled => matches!(out.motion, Motion::Nothing | Motion::Disable),
        State::Enabling => matches!(out.motion, Motion::Enable { .. }),
        State::Holding => out.motion == Motion::Hold,
        State::Running => matches!(out.motion, Motion::Track | Motion::Stop) && ps.is_none_or(|p| !p.latched),
        State::Parking => matches!(out.motion, Motion::Park | Motion::Stop) && ps.is_none_or(|p| !p.latched),
        State::Stopping | State::Faulted => ps.is_some_and(|p| p.latched),
        State::EmergencyStopped => out.motion == Motion::Nothing,
    };
    if !motion_ok {
        return Err(format!("state {after} with motion {:?} and stop {ps:?}", out.motion));
    }
    if prev_exit.is_some() && out.exit != prev_exit {
        return Err(format!("exit changed from {prev_exit:?} to {:?}", out.exit));
    }
    // Every action an event names is carried out.
    let powered = matches!(before, State::Holding | State::Running | State::Stopping | State::Parking);
    for e in out.events.as_slice() {
        let bad = match e.action {
            Action::Fault if powered || before == State::Enabling => {
                !matches!(after, State::Faulted | State::EmergencyStopped)
            }
            Action::Estop if before != State::EmergencyStopped => after != State::EmergencyStopped,
            Action::ProtectiveStop if matches!(e.reason, Reason::Signal | Reason::OperatorStop) => false,
            Action::ProtectiveStop
                if matches!(before, State::Running | State::Parking) && !e.reason.is_transient_stop() =>
            {
                !matches!(after, State::Stopping | State::Faulted | State::EmergencyStopped)
            }
            Action::ProtectiveStop if before == State::Running => {
                let stopped_in_running = after == State::Running && ps.is_some();
                let escalated = matches!(after, State::Stopping | State::Faulted | State::EmergencyStopped);
                !stopped_in_running && !escalated
            }
            Action::RefuseEnable => after != State::Disabled,
            _ => false,
        };
        if bad {
            return Err(format!("event {e} in {before} left the pair in {after}"));
        }
    }
    // A latched stop ends in Holding (or Parking, shutting down) as soon as the command is still.
    if before == State::Stopping
        && both_still(input)
        && !matches!(after, State::Faulted | State::EmergencyStopped)
        && !matches!(after, State::Holding | State::Parking)
    {
        return Err(format!("Stopping with a still command stayed {after}"));
    }
    Ok(())
}

/// What the random runs reached, so a test can check the generator explores the diagram.
#[derive(Default, Debug)]
struct Stats {
    ticks_in: [usize; 8],
    transient_resumes: usize,
    latched_to_holding: usize,
    transitions: std::collections::BTreeSet<(State, State)>,
}

fn run(steps: &[Vec<u8>], profile: bool, stats: &mut Stats) -> Result<(), String> {
    let profile = profile.then_some(CommissioningProfile { joint_minus_motor_rad: [0.0; 6] });
    let mut sup = Supervisor::new(SupervisorConfig::default(), profile).unwrap();
    let mut t = 1_000_000_000u64;
    let mut generator = Generator::default();
    let mut deadline_run = 0u32;
    let mut last_transient_t = 0u64;
    let mut prev: Option<SupervisorOutput> = None;
    let mut check = |sup: &mut Supervisor, input: &mut SupervisorInput, t: u64, deadline_run: &mut u32| {
        input.t_ns = t;
        let before = sup.state();
        *deadline_run = if input.deadline_missed { *deadline_run + 1 } else { 0 };
        if transient_input(input, *deadline_run, before) {
            last_transient_t = t;
        }
        let out = *sup.step(input);
        check_step(before, &out, input, prev.and_then(|p| p.exit))?;
        stats.ticks_in[out.state as usize] += 1;
        if let Some(tr) = out.transition {
            stats.transitions.insert((tr.from, tr.to));
            if (tr.from, tr.to) == (State::Stopping, State::Holding) {
                stats.latched_to_holding += 1;
            }
        }
        // A transient stop resumes no earlier than resume_after_s after its causes were last seen.
        if let Some(p) = prev {
            let resumed = p.state == State::Running && out.state == State::Running;
            if resumed && p.protective_stop.is_some() && out.protective_stop.is_none() {
                stats.transient_resumes += 1;
                if t - last_transient_t < 500 * MS {
                    return Err(format!("resumed {} ms after a transient cause", (t - last_transient_t) / MS));
                }
            }
        }
        prev = Some(out);
        Ok::<SupervisorOutput, String>(out)
    };
    for (k, bytes) in steps.iter().enumerate() {
        let Decoded { dt_ns, mut input } = generator.decode(bytes);
        t += dt_ns;
        check(&mut sup, &mut input, t, &mut deadline_run).map_err(|e| format!("step {k}: {e}"))?;
    }
    // A clean tail: healthy input, no commands. Every protective stop must end.
    let prefix_end = t;
    let mut last = None;
    for k in 0..240 {
        let mut input = healthy_input();
        for (a, total) in input.arms.iter_mut().zip(generator.tx_totals) {
            a.tx_dropped_total = total;
        }
        t += TICK_NS;
        let out = check(&mut sup, &mut input, t, &mut deadline_run).map_err(|e| format!("tail step {k}: {e}"))?;
        for e in out.events.as_slice() {
            if e.reason != Reason::TxDropped {
                return Err(format!("tail step {k}: event {e} from healthy input"));
            }
        }
        if out.state == State::Running && t >= prefix_end + 500 * MS && out.protective_stop.is_some() {
            return Err(format!("tail step {k}: a transient stop outlived its causes by more than 0.5 s"));
        }
        last = Some(out);
    }
    let out = last.unwrap();
    if out.state == State::Stopping || (out.protective_stop.is_some() && out.state != State::Faulted) {
        return Err(format!("after a clean second: state {} with stop {:?}", out.state, out.protective_stop));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn random_inputs_follow_the_diagram_and_every_stop_ends(
        steps in prop::collection::vec(prop::collection::vec(any::<u8>(), STEP_BYTES), 1..400),
        profile in any::<bool>(),
    ) {
        if let Err(e) = run(&steps, profile, &mut Stats::default()) {
            prop_assert!(false, "{}", e);
        }
    }
}

/// The generator above must actually explore: over a fixed set of runs every state is visited, transient stops
/// resume, latched stops reach Holding, and most of the diagram's transitions appear.
#[test]
fn the_random_runs_explore_the_diagram() {
    use proptest::strategy::{Strategy, ValueTree};
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let strategy = prop::collection::vec(prop::collection::vec(any::<u8>(), STEP_BYTES), 300..400);
    let mut stats = Stats::default();
    for case in 0..64 {
        let steps = strategy.new_tree(&mut runner).unwrap().current();
        run(&steps, case % 2 == 0, &mut stats).unwrap();
    }
    for &s in State::ALL {
        assert!(stats.ticks_in[s as usize] > 0, "{s} never visited: {stats:?}");
    }
    assert!(stats.ticks_in[State::Running as usize] > 1_000, "{stats:?}");
    assert!(stats.transient_resumes >= 10 && stats.latched_to_holding >= 10, "{stats:?}");
    assert!(stats.transitions.len() >= ALLOWED_TRANSITIONS.len() * 2 / 3, "{stats:?}");
}

/// The random runs above rarely chain many operator commands; this walks the whole diagram on purpose so every
/// allowed transition is seen at least once and nothing else appears.
#[test]
fn a_scripted_walk_visits_every_allowed_transition() {
    use supervisor_support::Rig;
    let mut seen = std::collections::BTreeSet::new();
    let mut record = |out: &SupervisorOutput| {
        if let Some(t) = out.transition {
            assert!(allowed(t.from, t.to), "{t}");
            seen.insert((t.from, t.to));
        }
    };
    type Script = fn(&mut Rig, &mut dyn FnMut(&SupervisorOutput));
    let scripts: [Script; 8] = [
        |r, rec| {
            // Disabled → Enabling → Holding → Running → Stopping → Holding → Parking → Disabled.
            rec(&r.op(OperatorCommand::Start));
            r.input.enable = [EnableReport::Done; 2];
            rec(&r.tick());
            r.input.enable = [EnableReport::Pending; 2];
            rec(&r.op(OperatorCommand::Start));
            rec(&r.op(OperatorCommand::Stop));
            rec(&r.tick());
            rec(&r.op(OperatorCommand::Park));
            for a in &mut r.input.arms {
                a.q_meas_rad = [0.0; 6];
                a.q_cmd_rad = [0.0; 6];
            }
            rec(&r.tick());
        },
        |r, rec| {
            // Enabling → Disabled; Disabled → EmergencyStopped → Enabling → Faulted → Disabled.
            rec(&r.op(OperatorCommand::Start));
            r.input.enable = [EnableReport::Refused(Reason::LimitsInvalid), EnableReport::Pending];
            rec(&r.tick());
            r.input.enable = [EnableReport::Pending; 2];
            rec(&r.op(OperatorCommand::Estop));
            rec(&r.op(OperatorCommand::Reset));
            rec(&r.op(OperatorCommand::Confirm));
            r.input.enable = [EnableReport::Failed(Reason::EnableTimeout), EnableReport::Pending];
            rec(&r.tick());
            r.input.enable = [EnableReport::Pending; 2];
            r.input.arms[0].driver_status = [0; 6];
            rec(&r.op(OperatorCommand::Reset));
        },
        |r, rec| {
            // Enabling → EmergencyStopped; Enabling → Faulted (bus); Faulted → EmergencyStopped.
            rec(&r.op(OperatorCommand::Start));
            rec(&r.op(OperatorCommand::Estop));
            rec(&r.op(OperatorCommand::Reset));
            rec(&r.op(OperatorCommand::Confirm));
            r.input.arms[1].bus = BusHealth::BusOff;
            rec(&r.tick());
            rec(&r.op(OperatorCommand::Estop));
        },
        |r, rec| {
            // Holding → Faulted → Holding → EmergencyStopped.
            r.enter_holding();
            r.input.arms[0].comm_error_bits = 1;
            rec(&r.tick());
            r.input.arms[0].comm_error_bits = 0;
            rec(&r.op(OperatorCommand::Reset));
            rec(&r.op(OperatorCommand::Estop));
        },
        |r, rec| {
            // Running → Faulted; Running → EmergencyStopped.
            r.enter_running();
            r.input.arms[0].bus = BusHealth::Down;
            rec(&r.tick());
            let mut r2 = Rig::new();
            r2.enter_running();
            rec(&r2.op(OperatorCommand::Estop));
        },
        |r, rec| {
            // Stopping → Faulted, Stopping → EmergencyStopped, Stopping → Parking.
            r.enter_running();
            r.input.arms[0].qd_cmd_rad_s[0] = 0.4;
            r.op(OperatorCommand::Stop);
            r.input.arms[0].bus = BusHealth::BusOff;
            rec(&r.tick());
            let mut r2 = Rig::new();
            r2.enter_running();
            r2.input.arms[0].qd_cmd_rad_s[0] = 0.4;
            r2.op(OperatorCommand::Stop);
            rec(&r2.op(OperatorCommand::Estop));
            let mut r3 = Rig::new();
            r3.enter_running();
            rec(&r3.op(OperatorCommand::Signal));
            rec(&r3.tick());
        },
        |r, rec| {
            // Parking → Stopping, Parking → Faulted, Parking → EmergencyStopped.
            r.enter_holding();
            rec(&r.op(OperatorCommand::Park));
            rec(&r.op(OperatorCommand::Stop));
            let mut r2 = Rig::new();
            r2.enter_holding();
            r2.op(OperatorCommand::Park);
            r2.input.arms[1].bus = BusHealth::BusOff;
            rec(&r2.tick());
            let mut r3 = Rig::new();
            r3.enter_holding();
            r3.op(OperatorCommand::Park);
            rec(&r3.op(OperatorCommand::Estop));
        },
        |r, rec| {
            // Disabled → EmergencyStopped by the button.
            r.input.arms[0].arm_status = 0x01;
            rec(&r.tick());
        },
    ];
    for script in scripts {
        let mut r = Rig::new();
        script(&mut r, &mut record);
    }
    let missing: Vec<_> = ALLOWED_TRANSITIONS.iter().filter(|t| !seen.contains(t)).collect();
    assert!(missing.is_empty(), "never exercised: {missing:?}");
}
