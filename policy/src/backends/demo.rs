//! The `demo` backend: a scripted policy that emits real key-actions and 16×14 delta chunks. Each arm reaches toward its object, closes its gripper, lifts, returns to where it started and opens.
//!
//! It is closed-loop: every query starts from the observation's camera-frame state (the chunk's
//! anchor) and a phase ends when the observed state has reached its target (pose within
//! [`DemoConfig::arrive_tol_m`] / [`DemoConfig::arrive_tol_rad`], or the commanded gripper has
//! switched). The arms run their scripts independently, so their key-actions change at different
//! queries. Steps stay within [`DemoConfig::speed_m_per_step`] and
//! [`DemoConfig::rot_speed_rad_per_step`], which must not exceed [max_step_m = 0.03] and
//! [max_step_rot_rad = 0.1].
//!
//! The key-action it emits follows the label rule: the pose at the next gripper transition (the
//! grasp pose with g = 0 while reaching, the start pose with g = 1 after the grasp).
//!
//! It refuses real buses unless the caller explicitly allows it (`--allow-demo-on-hardware`):
//! a script that moves toward guessed object positions must not surprise anyone on a real robot.

use core::fmt;

use crate::action::{arm_part, dual, pose_from_arm_u, wrap_angle_rad};
use crate::chunk::{ActionSpace, BackendError, PolicyBackend, RawChunk};
use crate::observation::Observation;
use crate::{ARM_DIM, Arm, ArmVector, CHUNK_STEPS};

/// SPEC's `max_step_m`: the demo's position step must stay at or under it.
pub const MAX_STEP_M: f64 = 0.03;
/// SPEC's `max_step_rot_rad`: the demo's rotation step must stay at or under it.
pub const MAX_STEP_ROT_RAD: f64 = 0.1;

/// What the daemon says about the buses it will drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusKind {
    /// hil_mock, in-process or over socketcand.
    Simulated,
    /// Real CAN interfaces (real arms).
    Real,
}

/// The demo's script parameters (camera frame, OpenCV axes: x right, y down, z forward).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DemoConfig {
    /// Rate of the chunks (the contract's action_hz).
    pub action_hz: f64,
    /// Each arm's object relative to its position at the first observation (m), `[left, right]`.
    pub reach_offset_cam_m: [[f64; 3]; 2],
    /// Absolute object positions in the camera frame (m); overrides the offsets when set.
    pub object_cam_m: Option<[[f64; 3]; 2]>,
    /// The lift after grasping (m); camera "up" is −y.
    pub lift_cam_m: [f64; 3],
    /// Where "return" ends, relative to the start position (m; zero = the start itself). A start at the rest
    /// pose sits on the J2/J3 limits with the wrist singular (J4 ∥ J6), where holding the orientation down to the
    /// last millimetre is beyond the IK's residual bound; a return a little above it leaves the rest to parking.
    pub return_offset_cam_m: [f64; 3],
    /// Position step per chunk step (m).
    pub speed_m_per_step: f64,
    /// Rotation step per chunk step (rad, sum of the Euler components: bounds the geodesic step).
    pub rot_speed_rad_per_step: f64,
    pub arrive_tol_m: f64,
    pub arrive_tol_rad: f64,
}

impl Default for DemoConfig {
    fn default() -> Self {
        DemoConfig {
            action_hz: 30.0,
            // Unequal distances so the arms grasp at different times.
            reach_offset_cam_m: [[0.03, 0.06, 0.02], [-0.05, 0.10, 0.05]],
            object_cam_m: None,
            lift_cam_m: [0.0, -0.06, 0.0],
            return_offset_cam_m: [0.0; 3],
            speed_m_per_step: 0.008,
            rot_speed_rad_per_step: 0.03,
            arrive_tol_m: 0.004,
            arrive_tol_rad: 0.02,
        }
    }
}

/// Why the demo cannot start.
#[derive(Clone, Debug, PartialEq)]
pub enum DemoError {
    RealBusesRefused,
    BadConfig { what: &'static str, value: f64, limit: f64 },
}

impl fmt::Display for DemoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DemoError::RealBusesRefused => write!(
                f,
                "the demo policy moves the arms by script toward guessed object positions; refusing to drive real \
                 buses. Use hil_mock, or pass --allow-demo-on-hardware if you mean it"
            ),
            DemoError::BadConfig { what, value, limit } => {
                write!(f, "demo {what} = {value} must be positive and at most {limit}")
            }
        }
    }
}

impl std::error::Error for DemoError {}

/// One arm's phase of the script.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DemoPhase {
    Reach,
    Close,
    Lift,
    Return,
    Release,
    Done,
}

#[derive(Clone, Copy, Debug)]
struct ArmScript {
    phase: DemoPhase,
    /// Position and orientation at the first observation.
    start: ArmVector,
    object_m: [f64; 3],
}

/// The scripted policy.
#[derive(Clone, Debug)]
pub struct DemoBackend {
    config: DemoConfig,
    arms: Option<[ArmScript; 2]>,
}

impl DemoBackend {
    /// Refuses `BusKind::Real` unless `allow_on_hardware`.
    pub fn new(config: DemoConfig, buses: BusKind, allow_on_hardware: bool) -> Result<Self, DemoError> {
        if buses == BusKind::Real && !allow_on_hardware {
            return Err(DemoError::RealBusesRefused);
        }
        let checks = [
            ("speed_m_per_step", config.speed_m_per_step, MAX_STEP_M),
            ("rot_speed_rad_per_step", config.rot_speed_rad_per_step, MAX_STEP_ROT_RAD),
            ("action_hz", config.action_hz, f64::MAX),
            ("arrive_tol_m", config.arrive_tol_m, f64::MAX),
            ("arrive_tol_rad", config.arrive_tol_rad, f64::MAX),
        ];
        for (what, value, limit) in checks {
            if !(value.is_finite() && value > 0.0 && value <= limit) {
                return Err(DemoError::BadConfig { what, value, limit });
            }
        }
        Ok(DemoBackend { config, arms: None })
    }

    /// Each arm's phase, `[left, right]` (`None` before the first observation).
    pub fn phases(&self) -> Option<[DemoPhase; 2]> {
        self.arms.map(|a| [a[0].phase, a[1].phase])
    }

    fn target(&self, script: &ArmScript) -> (ArmVector, ArmVector) {
        let mut at = script.start;
        let set_pos = |u: &mut ArmVector, p: [f64; 3]| u[..3].copy_from_slice(&p);
        let lifted = [0, 1, 2].map(|i| script.object_m[i] + self.config.lift_cam_m[i]);
        let home = [0, 1, 2].map(|i| script.start[i] + self.config.return_offset_cam_m[i]);
        let mut key = script.start;
        set_pos(&mut key, home);
        // (target pose and gripper of this phase, key-action = pose at the next gripper transition)
        match script.phase {
            DemoPhase::Reach | DemoPhase::Close => {
                set_pos(&mut at, script.object_m);
                at[6] = if script.phase == DemoPhase::Reach { 1.0 } else { 0.0 };
                set_pos(&mut key, script.object_m);
                key[6] = 0.0;
            }
            DemoPhase::Lift => {
                set_pos(&mut at, lifted);
                at[6] = 0.0;
                key[6] = 1.0;
            }
            DemoPhase::Return => {
                set_pos(&mut at, home);
                at[6] = 0.0;
                key[6] = 1.0;
            }
            DemoPhase::Release | DemoPhase::Done => {
                set_pos(&mut at, home);
                at[6] = 1.0;
                key[6] = 1.0;
            }
        }
        (at, key)
    }

    fn arrived(&self, anchor: &ArmVector, target: &ArmVector) -> bool {
        let d_m = (0..3).map(|i| (anchor[i] - target[i]).powi(2)).sum::<f64>().sqrt();
        let d_rad = pose_from_arm_u(anchor).rotation.angle_to(&pose_from_arm_u(target).rotation);
        d_m <= self.config.arrive_tol_m && d_rad <= self.config.arrive_tol_rad
    }

    fn advance(&self, script: &mut ArmScript, anchor: &ArmVector) {
        // A phase whose end is already met is left in the same query (e.g. Close when the gripper
        // was already commanded closed); six phases bound the loop.
        for _ in 0..6 {
            let (target, _) = self.target(script);
            let next = match script.phase {
                DemoPhase::Reach if self.arrived(anchor, &target) => DemoPhase::Close,
                DemoPhase::Close if anchor[6] < 0.5 => DemoPhase::Lift,
                DemoPhase::Lift if self.arrived(anchor, &target) => DemoPhase::Return,
                DemoPhase::Return if self.arrived(anchor, &target) => DemoPhase::Release,
                DemoPhase::Release if anchor[6] >= 0.5 => DemoPhase::Done,
                _ => return,
            };
            script.phase = next;
        }
    }

    /// 16 deltas from `anchor` toward `target`, speed-limited; the gripper is `target[6]` throughout.
    fn steps(&self, anchor: &ArmVector, target: &ArmVector) -> [ArmVector; CHUNK_STEPS] {
        let mut out = [[0.0; ARM_DIM]; CHUNK_STEPS];
        let mut current = *anchor;
        for row in out.iter_mut() {
            let dp = [0, 1, 2].map(|i| target[i] - current[i]);
            let dist = (dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]).sqrt();
            let sp = if dist > self.config.speed_m_per_step { self.config.speed_m_per_step / dist } else { 1.0 };
            let dr = [3, 4, 5].map(|i| wrap_angle_rad(target[i] - current[i]));
            let total = dr.iter().map(|d| d.abs()).sum::<f64>();
            let sr = if total > self.config.rot_speed_rad_per_step {
                self.config.rot_speed_rad_per_step / total
            } else {
                1.0
            };
            for i in 0..3 {
                row[i] = dp[i] * sp;
                row[i + 3] = dr[i] * sr;
                current[i] += row[i];
                current[i + 3] += row[i + 3];
            }
            row[6] = target[6];
        }
        out
    }
}

impl PolicyBackend for DemoBackend {
    fn name(&self) -> &str {
        "demo"
    }

    fn infer(&mut self, observation: &Observation) -> Result<RawChunk, BackendError> {
        if let Some(c) = observation.state_cam.iter().position(|v| !v.is_finite()) {
            return Err(BackendError::Failed {
                backend: "demo".into(),
                message: format!("state_cam[{c}] is not finite; the demo needs a valid state to script from"),
            });
        }
        let anchors = [arm_part(&observation.state_cam, Arm::Left), arm_part(&observation.state_cam, Arm::Right)];
        let mut arms = match self.arms {
            Some(a) => a,
            None => {
                let make = |arm: usize| {
                    let start = anchors[arm];
                    let object_m = match self.config.object_cam_m {
                        Some(o) => o[arm],
                        None => [0, 1, 2].map(|i| start[i] + self.config.reach_offset_cam_m[arm][i]),
                    };
                    ArmScript { phase: DemoPhase::Reach, start, object_m }
                };
                [make(0), make(1)]
            }
        };
        let mut rows = [[[0.0; ARM_DIM]; CHUNK_STEPS]; 2];
        let mut keys = [[0.0; ARM_DIM]; 2];
        for arm in 0..2 {
            self.advance(&mut arms[arm], &anchors[arm]);
            let (target, key) = self.target(&arms[arm]);
            rows[arm] = self.steps(&anchors[arm], &target);
            keys[arm] = key;
        }
        self.arms = Some(arms);
        let actions = (0..CHUNK_STEPS).map(|j| dual(&rows[0][j], &rows[1][j]).to_vec()).collect();
        Ok(RawChunk {
            obs_id: observation.obs_id,
            action_space: ActionSpace::CamDelta,
            action_hz: self.config.action_hz,
            actions,
            key_action: Some(dual(&keys[0], &keys[1]).to_vec()),
        })
    }
}
