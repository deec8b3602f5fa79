//! The runner survives backends that panic, hang and return garbage, and preparers that reject or panic; each is reported by name and the next good reply is handed off.
//!
//! Timeouts are short and passed in; nothing here asserts a duration (the waits are generous
//! upper bounds so a loaded machine cannot fail a test, only slow it down).

mod common;

use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use hvla_policy::chunk::{ActionSpace, BackendError, PolicyBackend, RawChunk};
use hvla_policy::observation::Observation;
use hvla_policy::prepare::{
    ChunkInvalid, ChunkPreparer, JointWaypoints, PrepareRejection, PrepareRequest, ValidationLimits,
};
use hvla_policy::runner::{InstantClock, MonoClock, RunnerConfig, RunnerError, RunnerEvent, RunnerParts, spawn_runner};
use hvla_policy::{Arm, CHUNK_STEPS};

const WAIT: Duration = Duration::from_secs(20);

enum Behaviour {
    Good,
    Panic,
    /// Blocks until the sender is used or dropped.
    Hang(Receiver<()>),
    Nan,
    Rows(usize),
    WrongObsId,
    WrongRate,
    Fail,
}

/// Plays behaviours in order; `Good` once they run out.
struct Scripted(Arc<Mutex<VecDeque<Behaviour>>>);

impl PolicyBackend for Scripted {
    fn name(&self) -> &str {
        "scripted"
    }
    fn infer(&mut self, obs: &Observation) -> Result<RawChunk, BackendError> {
        let next = self.0.lock().expect("test mutex").pop_front().unwrap_or(Behaviour::Good);
        let mut chunk = RawChunk {
            obs_id: obs.obs_id,
            action_space: ActionSpace::CamDelta,
            action_hz: 30.0,
            actions: common::still_rows(),
            key_action: Some(obs.state_cam.to_vec()),
        };
        match next {
            Behaviour::Good => {}
            Behaviour::Panic => panic!("scripted backend panic"),
            Behaviour::Hang(rx) => {
                let _ = rx.recv();
            }
            Behaviour::Nan => chunk.actions[3][2] = f64::NAN,
            Behaviour::Rows(n) => chunk.actions.truncate(n),
            Behaviour::WrongObsId => chunk.obs_id += 1000,
            Behaviour::WrongRate => chunk.action_hz = 15.0,
            Behaviour::Fail => {
                return Err(BackendError::Failed { backend: "scripted".into(), message: "server said no".into() });
            }
        }
        Ok(chunk)
    }
}

fn start(
    behaviours: Vec<Behaviour>,
    preparer: Box<dyn ChunkPreparer>,
    timeout: Duration,
) -> (RunnerParts, common::TestSource) {
    let mut config = RunnerConfig::new(ValidationLimits::new(30.0), common::extrinsics().cam_T_base_both());
    config.backend_timeout = timeout;
    let source = common::TestSource::default();
    let parts = spawn_runner(
        config,
        Box::new(Scripted(Arc::new(Mutex::new(behaviours.into())))),
        preparer,
        Box::new(source.clone()),
        Arc::new(InstantClock::new()),
    )
    .expect("threads start");
    (parts, source)
}

/// Triggers once and waits for that trigger's event.
fn ask(parts: &RunnerParts) -> RunnerEvent {
    parts.trigger.request(0);
    parts.handle.events().recv_timeout(WAIT).expect("the runner answers every trigger")
}

fn reason(e: &RunnerEvent) -> &'static str {
    match &e.outcome {
        Ok(_) => "ok",
        Err(err) => err.reason(),
    }
}

#[test]
fn survives_a_panicking_backend() {
    let (mut parts, _) =
        start(vec![Behaviour::Panic, Behaviour::Panic], Box::new(common::SeedPreparer::default()), WAIT);
    let e = ask(&parts);
    match &e.outcome {
        Err(RunnerError::BackendPanicked { backend, message }) => {
            assert_eq!(backend, "scripted");
            assert!(message.contains("scripted backend panic"));
        }
        other => panic!("expected a caught panic, got {other:?}"),
    }
    assert_eq!(reason(&ask(&parts)), "backend_panic");
    assert!(parts.consumer.poll().is_none(), "nothing handed off");
    let e = ask(&parts);
    let Ok(h) = e.outcome else { panic!("the backend works again: {:?}", e.outcome) };
    let chunk = parts.consumer.poll().expect("handed off");
    assert_eq!(chunk.obs_id, h.obs_id);
    assert_eq!(chunk.q_rad[0][15], common::joints().q_rad[0]);
    let stats = parts.handle.shutdown();
    assert_eq!(stats.errors_of("backend_panic"), 2);
    assert_eq!(stats.chunks_handed_off, 1);
}

#[test]
fn times_out_a_hung_backend_and_keeps_answering() {
    let (release, hang) = mpsc::channel();
    let (mut parts, _) =
        start(vec![Behaviour::Hang(hang)], Box::new(common::SeedPreparer::default()), Duration::from_millis(50));
    let first = ask(&parts);
    assert!(matches!(first.outcome, Err(RunnerError::BackendTimeout { obs_id: 1, .. })), "{:?}", first.outcome);
    // Still stuck: answered at once with a named error, not queued behind the hung call.
    let second = ask(&parts);
    assert!(matches!(second.outcome, Err(RunnerError::BackendHung { obs_id: 1, .. })), "{:?}", second.outcome);
    assert!(second.outcome.as_ref().unwrap_err().to_string().contains("still busy with obs 1"));
    release.send(()).expect("backend waits");
    // Once the late reply is in (and discarded), the next trigger is served normally.
    let mut served = None;
    for _ in 0..400 {
        let e = ask(&parts);
        match e.outcome {
            Ok(h) => {
                served = Some(h);
                break;
            }
            Err(RunnerError::BackendHung { .. }) => std::thread::sleep(Duration::from_millis(5)),
            Err(other) => panic!("unexpected {other:?}"),
        }
    }
    let h = served.expect("the runner recovers after the hung call returns");
    assert_eq!(parts.consumer.poll().map(|c| c.obs_id), Some(h.obs_id));
    let stats = parts.handle.shutdown();
    assert_eq!(stats.errors_of("backend_timeout"), 1);
    assert!(stats.errors_of("backend_hung") >= 1);
    assert_eq!(stats.late_replies, 1);
}

#[test]
fn shutdown_does_not_wait_for_a_hung_backend() {
    let (_release, hang) = mpsc::channel::<()>();
    let (parts, _) =
        start(vec![Behaviour::Hang(hang)], Box::new(common::SeedPreparer::default()), Duration::from_millis(20));
    assert_eq!(reason(&ask(&parts)), "backend_timeout");
    // The worker is still blocked (the sender is alive); shutdown returns anyway.
    let stats = parts.handle.shutdown();
    assert_eq!(stats.triggers_served, 1);
}

#[test]
fn garbage_is_rejected_with_a_reason() {
    let behaviours =
        vec![Behaviour::Nan, Behaviour::Rows(15), Behaviour::WrongObsId, Behaviour::WrongRate, Behaviour::Fail];
    let (mut parts, _) = start(behaviours, Box::new(common::SeedPreparer::default()), WAIT);
    let mut got = Vec::new();
    for _ in 0..5 {
        got.push(ask(&parts).outcome);
    }
    assert!(matches!(got[0], Err(RunnerError::ChunkInvalid(ChunkInvalid::NonFinite { row: Some(3), col: 2, .. }))));
    assert!(matches!(got[1], Err(RunnerError::ChunkInvalid(ChunkInvalid::RowCount { got: 15 }))));
    assert!(matches!(got[2], Err(RunnerError::ChunkInvalid(ChunkInvalid::ObsIdMismatch { .. }))));
    assert!(matches!(got[3], Err(RunnerError::ChunkInvalid(ChunkInvalid::ActionHz { .. }))));
    assert!(matches!(&got[4], Err(RunnerError::BackendFailed { .. })));
    assert_eq!(got[4].as_ref().unwrap_err().reason(), "backend_error");
    assert!(parts.consumer.poll().is_none(), "no garbage reaches the control thread");
    assert_eq!(reason(&ask(&parts)), "ok");
    let stats = parts.handle.shutdown();
    assert_eq!(stats.errors_of("chunk_invalid"), 4);
}

/// Rejects the first call as unreachable, panics on the second, returns NaN on the third, then
/// answers with the seed.
struct MoodyPreparer(u32);

impl ChunkPreparer for MoodyPreparer {
    fn prepare(&mut self, request: &PrepareRequest<'_>) -> Result<JointWaypoints, PrepareRejection> {
        self.0 += 1;
        let q = request.observation.joints.q_rad;
        let mut w = JointWaypoints { q_rad: [[q[0]; CHUNK_STEPS], [q[1]; CHUNK_STEPS]], near_singular: [false, true] };
        match self.0 {
            1 => {
                Err(PrepareRejection::IkUnreachable { arm: Arm::Right, step: 9, residual_m: 0.004, residual_rad: 0.0 })
            }
            2 => panic!("ik blew up"),
            3 => {
                w.q_rad[1][4][2] = f64::NAN;
                Ok(w)
            }
            _ => Ok(w),
        }
    }
}

#[test]
fn preparer_rejections_and_panics_are_reported() {
    let (mut parts, _) = start(vec![], Box::new(MoodyPreparer(0)), WAIT);
    let e = ask(&parts);
    assert_eq!(reason(&e), "ik_unreachable");
    assert!(e.outcome.unwrap_err().to_string().contains("right arm step 9 is out of reach"));
    assert_eq!(reason(&ask(&parts)), "preparer_panic");
    let e = ask(&parts);
    assert!(matches!(e.outcome, Err(RunnerError::PreparerInvalid { arm: Arm::Right, step: 5, joint: 2 })));
    assert_eq!(reason(&ask(&parts)), "ok");
    let chunk = *parts.consumer.poll().expect("handed off");
    assert_eq!(chunk.near_singular, [false, true]);
    let stats = parts.handle.shutdown();
    assert_eq!(stats.near_singular_chunks, 1);
    assert_eq!(stats.errors_of("ik_unreachable"), 1);
}

#[test]
fn camera_loss_is_reported_and_survived() {
    let (parts, source) = start(vec![], Box::new(common::SeedPreparer::default()), WAIT);
    source.camera_lost.store(true, Ordering::Relaxed);
    let e = ask(&parts);
    assert_eq!(reason(&e), "camera_lost");
    assert!(e.outcome.unwrap_err().to_string().contains("cam_high"));
    source.camera_lost.store(false, Ordering::Relaxed);
    assert_eq!(reason(&ask(&parts)), "ok");
    assert_eq!(parts.handle.shutdown().errors_of("camera_lost"), 1);
}

#[test]
fn latency_window_excludes_the_cold_start() {
    let (mut parts, _) = start(vec![], Box::new(common::SeedPreparer::default()), WAIT);
    let clock = InstantClock::new();
    assert!(parts.trigger.latency_p95_ns().is_none());
    parts.trigger.request(clock.now_ns());
    parts.handle.events().recv_timeout(WAIT).expect("answered");
    assert!(parts.trigger.latency_p95_ns().is_none(), "the first query is the cold start");
    let first = *parts.consumer.poll().expect("handed off");
    assert_eq!(first.latency_p95_ns, None);
    for _ in 0..4 {
        assert_eq!(reason(&ask(&parts)), "ok");
    }
    let last = *parts.consumer.poll().expect("newest");
    assert!(last.seq > first.seq);
    assert!(last.latency_p95_ns.is_some());
    assert!(parts.trigger.latency_p95_ns().is_some());
    let stats = parts.handle.shutdown();
    assert_eq!(stats.latency_samples, 4);
    assert!(stats.latency_p50_ns <= stats.latency_p95_ns);
}

#[test]
fn the_prepared_chunk_carries_the_chunk() {
    let preparer = common::SeedPreparer::default();
    let seen = Arc::clone(&preparer.last_targets);
    let (mut parts, _) = start(vec![], Box::new(preparer), WAIT);
    let e = ask(&parts);
    let h = e.outcome.expect("served");
    let c = *parts.consumer.poll().expect("handed off");
    assert_eq!((c.obs_id, c.seq), (h.obs_id, h.seq));
    assert_eq!(c.action_hz, 30.0);
    assert_eq!(c.anchor_u, common::state_cam());
    assert_eq!(c.key_action, Some(common::state_cam()));
    assert_eq!(c.gripper, [[1.0; CHUNK_STEPS]; 2]);
    assert_eq!(c.joints_at_obs, common::joints());
    assert!(c.t_handoff_ns >= c.t_trigger_ns);
    assert!(c.step_due_ns(16) > c.t_obs_ns);
    assert!(seen.lock().expect("test mutex").is_some(), "the preparer saw pose targets");
    assert_eq!(h.wrist_mask, [true, true]);
    drop(parts);
}
