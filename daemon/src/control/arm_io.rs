//! One follower's I/O on the control thread: its bus, the latest feedback, the tick's TX batch, and the plain values the supervisor reads.

use hvla_drivers::arm::{FollowerFeedback, TxBatch};
use hvla_drivers::bus::{Bus, BusState};
use hvla_drivers::protocol::FirmwareProfile;
use hvla_drivers::time::MonoTime;
use hvla_safety::supervisor::{ArmInput, BusHealth};

/// A follower's bus, feedback and outgoing frames.
pub struct ArmIo {
    /// The bus (non-blocking `send` and `try_recv` only on the control thread).
    pub bus: Box<dyn Bus>,
    /// Everything the arm reported, newest per message.
    pub feedback: FollowerFeedback,
    /// This tick's frames, sent in one go at the end of the tick.
    pub batch: TxBatch,
    /// The codec units of this arm's firmware.
    pub profile: FirmwareProfile,
    /// Frames that did not decode (also counted in the feedback's counters).
    pub decode_errors: u64,
}

impl std::fmt::Debug for ArmIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmIo").field("bus", &self.bus.name()).field("decode_errors", &self.decode_errors).finish()
    }
}

impl ArmIo {
    /// A follower on `bus` speaking `profile`.
    pub fn new(bus: Box<dyn Bus>, profile: FirmwareProfile) -> ArmIo {
        ArmIo { bus, feedback: FollowerFeedback::default(), batch: TxBatch::new(), profile, decode_errors: 0 }
    }

    /// Takes every frame waiting on the bus into the feedback state. Never blocks; returns the frame count.
    pub fn drain(&mut self) -> usize {
        let mut n = 0;
        while let Some(rx) = self.bus.try_recv() {
            n += 1;
            if self.feedback.ingest(&rx, &self.profile).is_err() {
                self.decode_errors += 1;
            }
        }
        n
    }

    /// Sends this tick's batch and clears it. A refused frame is counted by the bus as a TX drop (the supervisor
    /// reads the counter); nothing here waits.
    pub fn flush(&mut self) {
        let _ = self.batch.send_all(self.bus.as_mut());
        self.batch.clear();
    }

    /// Measured joint velocities from 0x251–0x256 (0 for a joint that never reported), rad/s.
    pub fn measured_velocity_rad_s(&self) -> [f64; 6] {
        std::array::from_fn(|i| self.feedback.high_speed[i].map_or(0.0, |s| s.value.speed_rad_s))
    }

    /// Fills the supervisor's view of this arm at `now` (the command fields are the caller's).
    pub fn fill_arm_input(&self, now: MonoTime, input: &mut ArmInput) {
        let fb = &self.feedback;
        let age = |t: MonoTime| now.saturating_since(t).as_nanos() as u64;
        match fb.joint_state() {
            Some(j) => {
                input.joint_feedback_age_ns = Some(age(j.t_oldest));
                input.q_meas_rad = j.q_rad;
            }
            None => input.joint_feedback_age_ns = None,
        }
        let mut oldest_motor: Option<MonoTime> = None;
        let mut all_motors = true;
        for i in 0..6 {
            match fb.high_speed[i] {
                Some(s) => {
                    input.motor_position_rad[i] = s.value.position_rad;
                    input.current_a[i] = s.value.current_a;
                    oldest_motor = Some(oldest_motor.map_or(s.t, |t| t.min(s.t)));
                }
                None => all_motors = false,
            }
            if let Some(s) = fb.low_speed[i] {
                input.driver_status[i] = hvla_drivers::protocol::StatusBits::raw(s.value.status);
            }
        }
        input.motor_feedback_age_ns = if all_motors { oldest_motor.map(age) } else { None };
        if let Some(s) = fb.arm_status {
            use hvla_drivers::protocol::{ProtocolEnum, StatusBits};
            input.control_mode = ProtocolEnum::raw(s.value.control_mode);
            input.arm_status = ProtocolEnum::raw(s.value.arm_status);
            input.angle_limit_bits = StatusBits::raw(s.value.angle_limit_exceeded);
            input.comm_error_bits = StatusBits::raw(s.value.communication_error);
        }
        if let Some(g) = fb.gripper {
            input.gripper_status = hvla_drivers::protocol::StatusBits::raw(g.value.status);
        }
        input.bus = bus_health(self.bus.state());
        input.tx_dropped_total = self.bus.counters().tx_dropped;
    }
}

/// The supervisor's view of a bus state.
pub fn bus_health(state: BusState) -> BusHealth {
    match state {
        BusState::ErrorActive => BusHealth::ErrorActive,
        BusState::ErrorPassive => BusHealth::ErrorPassive,
        BusState::BusOff => BusHealth::BusOff,
        _ => BusHealth::Down,
    }
}
