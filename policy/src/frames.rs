//! The frame store (latest frame of every camera, with its stamp) and the observation builder: t_obs from the third-person frame, joint state and `base_T_ee` interpolated at t_obs, wrist mask from camera freshness.
//!
//! Who calls what:
//! - camera threads: [`FrameStore::publish`] (a short mutex per camera; never the control thread);
//! - the control thread: [`StateSampleSender::push`] once per tick with the joint state, the FK
//!   poses `base_T_ee` and the commanded grippers (an `rtrb` SPSC ring; no lock, no allocation);
//! - the runner thread: [`ObservationBuilder::build`] (through [`ObservationSource`]).
//!
//! A wrist camera whose newest frame is older than [`ObservationConfig::wrist_timeout_ns`] gets
//! mask bit 0 (the model supports missing views; the runner counts it). The third-person camera
//! older than [`ObservationConfig::high_timeout_ns`] is [`ObservationError::CameraLost`]
//! (`camera_lost`): the daemon turns it into a protective stop.

use core::fmt;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use nalgebra::{Isometry3, Translation3};

use crate::action::{arm_u_from_base, dual};
use crate::observation::{CameraFrame, CameraId, JointState, Observation};

/// Latest frame per camera. Cheap to read: a frame is an `Arc` of its pixels.
#[derive(Debug, Default)]
pub struct FrameStore {
    slots: [Mutex<Option<CameraFrame>>; 3],
}

impl FrameStore {
    pub fn new() -> Self {
        Self::default()
    }

    /// Stores a camera's newest frame (replacing the previous one). A frame older than the one
    /// stored is ignored, so a late delivery never moves t_obs backwards.
    pub fn publish(&self, frame: CameraFrame) {
        // A poisoned slot holds plain data that is still whole; keep using it.
        let mut slot = self.slots[frame.camera().index()].lock().unwrap_or_else(PoisonError::into_inner);
        if slot.as_ref().is_none_or(|old| old.t_capture_ns() <= frame.t_capture_ns()) {
            *slot = Some(frame);
        }
    }

    /// The newest frame of a camera, if any arrived.
    pub fn latest(&self, camera: CameraId) -> Option<CameraFrame> {
        self.slots[camera.index()].lock().unwrap_or_else(PoisonError::into_inner).clone()
    }

    /// Age of each camera's newest frame at `now_ns` (`None`: never a frame), in [`CameraId::ALL`] order.
    pub fn ages_ns(&self, now_ns: u64) -> [Option<u64>; 3] {
        CameraId::ALL.map(|c| self.latest(c).map(|f| now_ns.saturating_sub(f.t_capture_ns())))
    }
}

/// One control tick's state, handed to the observation builder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateSample {
    /// Time of the feedback this state comes from (daemon clock, ns).
    pub t_ns: u64,
    pub joints: JointState,
    /// FK of the TCP at those joints, in each arm's base frame, `[left, right]`.
    pub base_T_ee: [Isometry3<f64>; 2],
    /// The commanded binary gripper state `[left, right]` (1 open): the `g` of `u`.
    pub gripper_commanded: [f64; 2],
}

/// The control thread's end of the state ring.
///
/// **Real-time contract:** [`StateSampleSender::push`] never allocates, locks or blocks: a full
/// ring drops the sample and counts it.
pub struct StateSampleSender {
    producer: rtrb::Producer<StateSample>,
    dropped: u64,
}

impl fmt::Debug for StateSampleSender {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StateSampleSender").field("dropped", &self.dropped).finish_non_exhaustive()
    }
}

impl StateSampleSender {
    /// Queues a sample; `false` (and counted) when the ring is full.
    pub fn push(&mut self, sample: StateSample) -> bool {
        match self.producer.push(sample) {
            Ok(()) => true,
            Err(_) => {
                self.dropped += 1;
                false
            }
        }
    }

    /// Samples dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The observation builder's end of the state ring.
pub struct StateSampleReceiver {
    consumer: rtrb::Consumer<StateSample>,
}

impl fmt::Debug for StateSampleReceiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StateSampleReceiver").field("queued", &self.consumer.slots()).finish()
    }
}

/// A ring for state samples; `capacity` samples (at 200 Hz, 64 cover 0.32 s of runner stall).
pub fn state_sample_channel(capacity: usize) -> (StateSampleSender, StateSampleReceiver) {
    let (producer, consumer) = rtrb::RingBuffer::new(capacity.max(1));
    (StateSampleSender { producer, dropped: 0 }, StateSampleReceiver { consumer })
}

/// Timeouts and sizes of the observation builder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObservationConfig {
    /// A wrist camera whose newest frame is older than this is masked out.
    pub wrist_timeout_ns: u64,
    /// The third-person camera older than this is `camera_lost`.
    pub high_timeout_ns: u64,
    /// Two state samples further apart than this around t_obs are not interpolated.
    pub max_state_gap_ns: u64,
    /// t_obs may be this much newer than the newest state sample (the newest is then used).
    pub max_state_hold_ns: u64,
    /// State samples kept (at 200 Hz, 400 = 2 s: covers camera latency with room).
    pub history_len: usize,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        ObservationConfig {
            wrist_timeout_ns: 200_000_000,
            high_timeout_ns: 200_000_000,
            max_state_gap_ns: 50_000_000,
            max_state_hold_ns: 10_000_000,
            history_len: 400,
        }
    }
}

/// Why no observation could be built.
#[derive(Clone, Debug, PartialEq)]
pub enum ObservationError {
    /// The third-person camera delivered no frame within the timeout (`None`: never).
    CameraLost { camera: CameraId, last_frame_age_ns: Option<u64>, timeout_ns: u64 },
    /// No state sample covers t_obs.
    StateUnavailable { t_obs_ns: u64, oldest_ns: Option<u64>, newest_ns: Option<u64> },
    /// The samples around t_obs are too far apart to interpolate.
    StateGap { t_obs_ns: u64, before_ns: u64, after_ns: u64, max_gap_ns: u64 },
    /// The interpolated state is not finite.
    NonFiniteState { what: &'static str },
    /// Another source failed (for [`ObservationSource`] implementors outside this crate).
    Failed { message: String },
}

impl ObservationError {
    pub const fn reason(&self) -> &'static str {
        match self {
            ObservationError::CameraLost { .. } => "camera_lost",
            ObservationError::StateUnavailable { .. } => "state_unavailable",
            ObservationError::StateGap { .. } => "state_gap",
            ObservationError::NonFiniteState { .. } => "state_invalid",
            ObservationError::Failed { .. } => "observation_failed",
        }
    }
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

impl fmt::Display for ObservationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ObservationError::CameraLost { camera, last_frame_age_ns: Some(age), timeout_ns } => write!(
                f,
                "{camera} delivered no frame for {:.0} ms (timeout {:.0} ms): the policy cannot see; check the \
                 camera's cable and its V4L2 stream",
                ms(*age),
                ms(*timeout_ns)
            ),
            ObservationError::CameraLost { camera, last_frame_age_ns: None, .. } => {
                write!(f, "{camera} has delivered no frame yet: the policy cannot see; check that the camera is open")
            }
            ObservationError::StateUnavailable { t_obs_ns, oldest_ns, newest_ns } => write!(
                f,
                "no joint state covers t_obs = {t_obs_ns} ns (state history {oldest_ns:?} … {newest_ns:?} ns); \
                 is the control thread feeding state samples, and is [camera_latency_s] plausible?"
            ),
            ObservationError::StateGap { t_obs_ns, before_ns, after_ns, max_gap_ns } => write!(
                f,
                "joint state has a {:.1} ms gap around t_obs = {t_obs_ns} ns (limit {:.1} ms); feedback was \
                 interrupted",
                ms(after_ns - before_ns),
                ms(*max_gap_ns)
            ),
            ObservationError::NonFiniteState { what } => {
                write!(f, "the {what} at t_obs is not finite; check the feedback and the calibration")
            }
            ObservationError::Failed { message } => f.write_str(message),
        }
    }
}

impl std::error::Error for ObservationError {}

/// Where the runner gets observations from. The standard one is [`ObservationBuilder`].
pub trait ObservationSource: Send {
    /// The newest observation at `now_ns`.
    fn observe(&mut self, now_ns: u64) -> Result<Observation, ObservationError>;
}

/// Builds observations from the frame store and the state history.
#[derive(Debug)]
pub struct ObservationBuilder {
    store: Arc<FrameStore>,
    receiver: Option<StateSampleReceiver>,
    history: VecDeque<StateSample>,
    cam_T_base: [Isometry3<f64>; 2],
    config: ObservationConfig,
    prompt: Arc<str>,
    next_obs_id: u64,
    out_of_order_samples: u64,
}

impl ObservationBuilder {
    /// `cam_T_base` per arm `[left, right]` from the calibration
    /// ([`crate::action::CameraExtrinsics::cam_T_base_both`]); `receiver` is the ring the control
    /// thread feeds (or `None` to feed with [`ObservationBuilder::push_sample`]).
    pub fn new(
        store: Arc<FrameStore>,
        receiver: Option<StateSampleReceiver>,
        cam_T_base: [Isometry3<f64>; 2],
        config: ObservationConfig,
    ) -> Self {
        ObservationBuilder {
            store,
            receiver,
            history: VecDeque::with_capacity(config.history_len.max(2)),
            cam_T_base,
            config,
            prompt: Arc::from(""),
            next_obs_id: 1,
            out_of_order_samples: 0,
        }
    }

    /// The task instruction sent with every observation from now on.
    pub fn set_prompt(&mut self, prompt: &str) {
        self.prompt = Arc::from(prompt);
    }

    /// Adds a state sample directly. Samples must come in time order; an older or equal stamp is
    /// dropped and counted ([`ObservationBuilder::out_of_order_samples`]).
    pub fn push_sample(&mut self, sample: StateSample) {
        if self.history.back().is_some_and(|last| last.t_ns >= sample.t_ns) {
            self.out_of_order_samples += 1;
            return;
        }
        if self.history.len() >= self.config.history_len.max(2) {
            self.history.pop_front();
        }
        self.history.push_back(sample);
    }

    /// Samples dropped for arriving out of time order.
    pub fn out_of_order_samples(&self) -> u64 {
        self.out_of_order_samples
    }

    fn drain(&mut self) {
        if let Some(mut receiver) = self.receiver.take() {
            while let Ok(sample) = receiver.consumer.pop() {
                self.push_sample(sample);
            }
            self.receiver = Some(receiver);
        }
    }

    /// The state sample at `t_ns`: joints and positions linear, rotations slerped, grippers held
    /// from the sample at or before `t_ns`.
    pub fn state_at(&mut self, t_ns: u64) -> Result<StateSample, ObservationError> {
        self.drain();
        let unavailable = |h: &VecDeque<StateSample>| ObservationError::StateUnavailable {
            t_obs_ns: t_ns,
            oldest_ns: h.front().map(|s| s.t_ns),
            newest_ns: h.back().map(|s| s.t_ns),
        };
        let idx = self.history.partition_point(|s| s.t_ns <= t_ns);
        if idx == 0 {
            return Err(unavailable(&self.history));
        }
        let before = self.history[idx - 1];
        if before.t_ns == t_ns {
            return Ok(before);
        }
        if idx == self.history.len() {
            return if t_ns - before.t_ns <= self.config.max_state_hold_ns {
                Ok(StateSample { t_ns, ..before })
            } else {
                Err(unavailable(&self.history))
            };
        }
        let after = self.history[idx];
        let gap = after.t_ns - before.t_ns;
        if gap > self.config.max_state_gap_ns {
            return Err(ObservationError::StateGap {
                t_obs_ns: t_ns,
                before_ns: before.t_ns,
                after_ns: after.t_ns,
                max_gap_ns: self.config.max_state_gap_ns,
            });
        }
        let alpha = (t_ns - before.t_ns) as f64 / gap as f64;
        Ok(interpolate(&before, &after, alpha, t_ns))
    }

    /// Builds the observation at `now_ns`.
    pub fn build(&mut self, now_ns: u64) -> Result<Observation, ObservationError> {
        let age = |f: &CameraFrame| now_ns.saturating_sub(f.t_capture_ns());
        let cam_high = match self.store.latest(CameraId::High) {
            Some(f) if age(&f) <= self.config.high_timeout_ns => f,
            other => {
                return Err(ObservationError::CameraLost {
                    camera: CameraId::High,
                    last_frame_age_ns: other.as_ref().map(age),
                    timeout_ns: self.config.high_timeout_ns,
                });
            }
        };
        let wrist = CameraId::WRISTS.map(|c| self.store.latest(c).filter(|f| age(f) <= self.config.wrist_timeout_ns));
        let wrist_mask = [wrist[0].is_some(), wrist[1].is_some()];
        let t_obs_ns = cam_high.t_capture_ns();
        let state = self.state_at(t_obs_ns)?;
        if !state.joints.is_finite() {
            return Err(ObservationError::NonFiniteState { what: "joint state" });
        }
        let u = [0, 1]
            .map(|arm| arm_u_from_base(&self.cam_T_base[arm], &state.base_T_ee[arm], state.gripper_commanded[arm]));
        let state_cam = dual(&u[0], &u[1]);
        if state_cam.iter().any(|v| !v.is_finite()) {
            return Err(ObservationError::NonFiniteState { what: "camera-frame state" });
        }
        let obs_id = self.next_obs_id;
        self.next_obs_id += 1;
        Ok(Observation {
            obs_id,
            t_obs_ns,
            cam_high,
            wrist,
            wrist_mask,
            state_cam,
            joints: state.joints,
            base_T_ee: state.base_T_ee,
            prompt: Arc::clone(&self.prompt),
        })
    }
}

impl ObservationSource for ObservationBuilder {
    fn observe(&mut self, now_ns: u64) -> Result<Observation, ObservationError> {
        self.build(now_ns)
    }
}

fn lerp(a: f64, b: f64, alpha: f64) -> f64 {
    a + (b - a) * alpha
}

fn interpolate(a: &StateSample, b: &StateSample, alpha: f64, t_ns: u64) -> StateSample {
    let mut joints = a.joints;
    for arm in 0..2 {
        for j in 0..6 {
            joints.q_rad[arm][j] = lerp(a.joints.q_rad[arm][j], b.joints.q_rad[arm][j], alpha);
            joints.qd_rad_s[arm][j] = lerp(a.joints.qd_rad_s[arm][j], b.joints.qd_rad_s[arm][j], alpha);
        }
        joints.gripper_stroke_m[arm] = lerp(a.joints.gripper_stroke_m[arm], b.joints.gripper_stroke_m[arm], alpha);
    }
    let base_T_ee = [0, 1].map(|arm| {
        let pa = a.base_T_ee[arm].translation.vector;
        let pb = b.base_T_ee[arm].translation.vector;
        let ra = a.base_T_ee[arm].rotation;
        let rb = b.base_T_ee[arm].rotation;
        // Two samples 5 ms apart never differ by 180°; if they did, the nearer sample is the honest answer.
        let rotation = ra.try_slerp(&rb, alpha, 1e-9).unwrap_or(if alpha < 0.5 { ra } else { rb });
        Isometry3::from_parts(Translation3::from(pa + (pb - pa) * alpha), rotation)
    });
    StateSample { t_ns, joints, base_T_ee, gripper_commanded: a.gripper_commanded }
}
