//! The fixed frame grid of SPEC section 8: `t_k = t_start + k / fps`, the state linearly interpolated onto it from
//! the 200 Hz records, and per camera the nearest frame within ±0.5/fps, else the previous frame again (counted).
//!
//! Both resamplers work online, as records and frames arrive, so an episode never holds more than a few frames per
//! camera in memory (raw 640×480 frames are 27 MB/s per camera; a minute of them would not fit). A grid slot is
//! decided as soon as nothing that can still arrive could change the decision: for the state, once a record at or
//! after `t_k` is there; for a camera, once a frame at or after `t_k` is there (frames arrive in stamp order, so
//! every later frame is farther from `t_k`), or when the episode ends.

use std::collections::VecDeque;

use super::records::StateRecord;

/// `t_k` in nanoseconds: `t_start + k · 10⁹ / fps`, rounded to the nearest nanosecond (exact for the usual fps).
pub fn grid_time_ns(t_start_ns: u64, fps: u32, k: u64) -> u64 {
    let fps = u128::from(fps.max(1));
    let offset = (u128::from(k) * 1_000_000_000 + fps / 2) / fps;
    t_start_ns.saturating_add(u64::try_from(offset).unwrap_or(u64::MAX))
}

/// Half the grid period in nanoseconds: the window in which a camera frame counts for a slot.
pub fn half_period_ns(fps: u32) -> u64 {
    500_000_000 / u64::from(fps.max(1))
}

fn lerp(a: f64, b: f64, w: f64) -> f64 {
    a + (b - a) * w
}

/// Interpolates an angle along the shorter way round, so a yaw crossing ±π does not sweep through 0; the result is
/// wrapped to (−π, π].
fn lerp_angle_rad(a: f64, b: f64, w: f64) -> f64 {
    let d = hvla_policy::action::wrap_angle_rad(b - a);
    hvla_policy::action::wrap_angle_rad(a + d * w)
}

fn lerp_array<const N: usize>(a: &[f64; N], b: &[f64; N], w: f64) -> [f64; N] {
    std::array::from_fn(|i| lerp(a[i], b[i], w))
}

/// The state at `t_ns` between records `a` (at or before) and `b` (at or after). Continuous quantities are linear
/// in time, Euler angles along the shorter arc; the binary ones (`projected`, the commanded gripper state in `u`)
/// come from the nearer record, because a half-open gripper was never commanded.
pub fn interpolate(a: &StateRecord, b: &StateRecord, t_ns: u64) -> StateRecord {
    let span_ns = b.t_ns.saturating_sub(a.t_ns);
    let w = if span_ns == 0 { 0.0 } else { (t_ns.saturating_sub(a.t_ns)) as f64 / span_ns as f64 }.clamp(0.0, 1.0);
    let nearer = if w <= 0.5 { a } else { b };
    let mut pose = [[0.0; 6]; 2];
    let mut cam_u = [0.0; 14];
    for arm in 0..2 {
        for i in 0..6 {
            pose[arm][i] = if i < 3 {
                lerp(a.tcp_pose_base[arm][i], b.tcp_pose_base[arm][i], w)
            } else {
                lerp_angle_rad(a.tcp_pose_base[arm][i], b.tcp_pose_base[arm][i], w)
            };
            let j = arm * 7 + i;
            cam_u[j] = if i < 3 { lerp(a.cam_u[j], b.cam_u[j], w) } else { lerp_angle_rad(a.cam_u[j], b.cam_u[j], w) };
        }
        cam_u[arm * 7 + 6] = nearer.cam_u[arm * 7 + 6];
    }
    StateRecord {
        t_ns,
        follower_q_rad: lerp_array(&a.follower_q_rad, &b.follower_q_rad, w),
        follower_qd_rad_s: lerp_array(&a.follower_qd_rad_s, &b.follower_qd_rad_s, w),
        follower_gripper_stroke_m: lerp_array(&a.follower_gripper_stroke_m, &b.follower_gripper_stroke_m, w),
        leader_q_rad: lerp_array(&a.leader_q_rad, &b.leader_q_rad, w),
        leader_gripper_stroke_m: lerp_array(&a.leader_gripper_stroke_m, &b.leader_gripper_stroke_m, w),
        sent_q_rad: lerp_array(&a.sent_q_rad, &b.sent_q_rad, w),
        sent_gripper_stroke_m: lerp_array(&a.sent_gripper_stroke_m, &b.sent_gripper_stroke_m, w),
        projected: nearer.projected,
        tcp_pose_base: pose,
        cam_u,
    }
}

/// The state side of the grid: records in, one interpolated [`StateRecord`] per grid slot out.
#[derive(Debug, Clone)]
pub struct StateGrid {
    t_start_ns: u64,
    fps: u32,
    next_k: u64,
    prev: Option<StateRecord>,
    /// Records that went back in time (ignored).
    pub out_of_order: u64,
}

impl StateGrid {
    /// A grid starting at `t_start_ns` (normally the first record's time, so slot 0 is that record).
    pub fn new(t_start_ns: u64, fps: u32) -> StateGrid {
        StateGrid { t_start_ns, fps, next_k: 0, prev: None, out_of_order: 0 }
    }

    /// Slots emitted so far (the episode's length if it ended now).
    pub fn len(&self) -> u64 {
        self.next_k
    }

    /// Whether no slot was emitted yet.
    pub fn is_empty(&self) -> bool {
        self.next_k == 0
    }

    /// Takes one record (in time order) and emits every slot it completes as `(k, state at t_k)`.
    pub fn push(&mut self, record: &StateRecord, mut emit: impl FnMut(u64, &StateRecord)) {
        if let Some(prev) = &self.prev
            && record.t_ns < prev.t_ns
        {
            self.out_of_order += 1;
            return;
        }
        loop {
            let t_k = grid_time_ns(self.t_start_ns, self.fps, self.next_k);
            if t_k > record.t_ns {
                break;
            }
            let state = match &self.prev {
                Some(prev) if prev.t_ns <= t_k => interpolate(prev, record, t_k),
                // Slots before the first record: the first record stands for them (only slot 0 when the grid
                // starts at the first record).
                _ => StateRecord { t_ns: t_k, ..*record },
            };
            emit(self.next_k, &state);
            self.next_k += 1;
        }
        self.prev = Some(*record);
    }
}

/// What a camera puts in one grid slot.
#[derive(Debug, PartialEq)]
pub enum Slot<F> {
    /// A frame not used before.
    Frame(F),
    /// The previous slot's frame again.
    Repeat,
}

/// Something with a capture time (a boxed camera frame; a bare stamp in tests).
pub trait Stamped {
    fn stamp_ns(&self) -> u64;
    /// The camera's frame counter, for counting frames the camera itself lost (None: not known).
    fn sequence(&self) -> Option<u64> {
        None
    }
}

impl Stamped for u64 {
    fn stamp_ns(&self) -> u64 {
        *self
    }
}

impl Stamped for Box<hvla_drivers::camera::CameraFrame> {
    fn stamp_ns(&self) -> u64 {
        self.stamp.as_nanos()
    }
    fn sequence(&self) -> Option<u64> {
        Some(self.sequence)
    }
}

enum Pending<F> {
    Fresh(F),
    /// Emitted already; kept because it may be the nearest for the next slot too.
    Used(u64),
}

impl<F: Stamped> Pending<F> {
    fn stamp_ns(&self) -> u64 {
        match self {
            Pending::Fresh(f) => f.stamp_ns(),
            Pending::Used(s) => *s,
        }
    }
}

/// One camera's side of the grid: frames in (stamp order), one [`Slot`] per grid slot out.
pub struct FramePicker<F> {
    t_start_ns: u64,
    fps: u32,
    half_ns: u64,
    next_k: u64,
    pending: VecDeque<Pending<F>>,
    emitted_any: bool,
    last_sequence: Option<u64>,
    /// Slots filled with the previous frame again because no frame was within ±0.5/fps.
    pub dup_frames: u64,
    /// Frames the camera delivered (or lost: sequence gaps) in the episode that no slot used.
    pub dropped_frames: u64,
    /// Frames that went back in time or came before the episode (ignored, not counted as dropped).
    pub ignored_frames: u64,
}

impl<F> std::fmt::Debug for FramePicker<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramePicker")
            .field("next_k", &self.next_k)
            .field("pending", &self.pending.len())
            .field("dup_frames", &self.dup_frames)
            .field("dropped_frames", &self.dropped_frames)
            .finish()
    }
}

impl<F: Stamped> FramePicker<F> {
    pub fn new(t_start_ns: u64, fps: u32) -> FramePicker<F> {
        FramePicker {
            t_start_ns,
            fps,
            half_ns: half_period_ns(fps),
            next_k: 0,
            pending: VecDeque::new(),
            emitted_any: false,
            last_sequence: None,
            dup_frames: 0,
            dropped_frames: 0,
            ignored_frames: 0,
        }
    }

    /// Slots emitted so far.
    pub fn len(&self) -> u64 {
        self.next_k
    }

    /// Whether no slot was emitted yet.
    pub fn is_empty(&self) -> bool {
        self.next_k == 0
    }

    /// Takes one frame. Frames from before the episode's first window, or older than the newest one held, are
    /// ignored.
    pub fn push(&mut self, frame: F) {
        let stamp = frame.stamp_ns();
        let too_early = stamp.saturating_add(self.half_ns) < self.t_start_ns;
        let backwards = self.pending.back().is_some_and(|p| stamp < p.stamp_ns());
        if too_early || backwards {
            self.ignored_frames += 1;
            return;
        }
        if let Some(seq) = frame.sequence() {
            if let Some(last) = self.last_sequence
                && seq > last + 1
            {
                self.dropped_frames += seq - last - 1;
            }
            self.last_sequence = Some(seq);
        }
        self.pending.push_back(Pending::Fresh(frame));
    }

    /// Emits the slots `next_k..until_k` that can be decided now; with `finishing` (the episode ended) every one of
    /// them. Returns false when a slot cannot be filled at all because the camera sent no frame in the episode
    /// (only with `finishing`).
    pub fn advance(&mut self, until_k: u64, finishing: bool, mut emit: impl FnMut(u64, Slot<F>)) -> bool {
        while self.next_k < until_k {
            let t = grid_time_ns(self.t_start_ns, self.fps, self.next_k);
            // Frames wholly superseded: the next one is at or before t, so at least as near.
            while self.pending.len() >= 2 && self.pending[1].stamp_ns() <= t {
                if let Some(Pending::Fresh(_)) = self.pending.pop_front() {
                    self.dropped_frames += 1;
                }
            }
            let decidable = finishing || self.pending.back().is_some_and(|p| p.stamp_ns() >= t);
            if !decidable {
                return true;
            }
            // The nearest of the (at most two) candidates around t; a tie goes to the earlier frame.
            let mut best: Option<(usize, u64)> = None;
            for (i, p) in self.pending.iter().enumerate().take(2) {
                let d = p.stamp_ns().abs_diff(t);
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((i, d));
                }
            }
            let slot = match best {
                Some((i, d)) if d <= self.half_ns || !self.emitted_any => {
                    if d > self.half_ns {
                        // Nothing to repeat yet: the first frame stands in for the slots before it.
                        self.dup_frames += 1;
                    }
                    self.take(i)
                }
                _ if self.emitted_any => {
                    self.dup_frames += 1;
                    Slot::Repeat
                }
                _ => return false,
            };
            self.emitted_any = true;
            emit(self.next_k, slot);
            self.next_k += 1;
        }
        true
    }

    /// Emits pending slot `i`'s frame (or a repeat if it was emitted already) and drops the frames before it.
    fn take(&mut self, i: usize) -> Slot<F> {
        for _ in 0..i {
            if let Some(Pending::Fresh(_)) = self.pending.pop_front() {
                self.dropped_frames += 1;
            }
        }
        let Some(front) = self.pending.front_mut() else {
            return Slot::Repeat; // not reached: i indexes pending
        };
        let stamp = front.stamp_ns();
        match std::mem::replace(front, Pending::Used(stamp)) {
            Pending::Fresh(f) => Slot::Frame(f),
            Pending::Used(_) => Slot::Repeat,
        }
    }

    /// After the last slot: frames never used that fell inside the episode count as dropped.
    pub fn finish(&mut self, len: u64) {
        let end = grid_time_ns(self.t_start_ns, self.fps, len.saturating_sub(1)).saturating_add(self.half_ns);
        for p in self.pending.drain(..) {
            if let Pending::Fresh(f) = p
                && f.stamp_ns() <= end
            {
                self.dropped_frames += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FPS: u32 = 30;

    fn t(k: u64) -> u64 {
        grid_time_ns(1_000_000_000, FPS, k)
    }

    fn run(frames: &[u64], slots: u64) -> (Vec<Option<u64>>, u64, u64) {
        let mut picker = FramePicker::<u64>::new(t(0), FPS);
        let mut out = Vec::new();
        for &f in frames {
            picker.push(f);
            picker.advance(slots, false, |_, s| out.push(s));
        }
        assert!(picker.advance(slots, true, |_, s| out.push(s)));
        picker.finish(slots);
        let chosen = out
            .into_iter()
            .map(|s| match s {
                Slot::Frame(f) => Some(f),
                Slot::Repeat => None,
            })
            .collect();
        (chosen, picker.dup_frames, picker.dropped_frames)
    }

    #[test]
    fn grid_times_are_exact_multiples() {
        assert_eq!(grid_time_ns(0, 30, 30), 1_000_000_000);
        assert_eq!(grid_time_ns(0, 30, 1), 33_333_333);
        assert_eq!(grid_time_ns(5, 25, 2), 80_000_005);
    }

    #[test]
    fn on_time_frames_are_used_one_each() {
        let frames: Vec<u64> = (0..5).map(|k| t(k) + 2_000_000).collect();
        let (chosen, dup, dropped) = run(&frames, 5);
        assert_eq!(chosen, frames.iter().map(|&f| Some(f)).collect::<Vec<_>>());
        assert_eq!((dup, dropped), (0, 0));
    }

    #[test]
    fn a_missing_frame_repeats_the_previous_and_is_counted() {
        // Frame for slot 2 lost: slot 2 repeats slot 1.
        let frames = [t(0), t(1) + 1_000_000, t(3) - 1_000_000, t(4)];
        let (chosen, dup, dropped) = run(&frames, 5);
        assert_eq!(chosen, vec![Some(frames[0]), Some(frames[1]), None, Some(frames[2]), Some(frames[3])]);
        assert_eq!((dup, dropped), (1, 0));
    }

    #[test]
    fn the_nearest_of_two_frames_wins_and_the_other_is_dropped() {
        // A 60 fps camera: two frames per slot, the nearer is used.
        let frames: Vec<u64> = (0..6).map(|i| t(0) + i * 16_666_667 + 3_000_000).collect();
        let (chosen, dup, dropped) = run(&frames, 3);
        assert_eq!(chosen, vec![Some(frames[0]), Some(frames[2]), Some(frames[4])]);
        assert_eq!(dup, 0);
        // frames 1 and 3 unused inside the episode; frame 5 is past the last slot's window.
        assert_eq!(dropped, 2);
    }

    #[test]
    fn a_late_first_frame_stands_in_for_the_slots_before_it() {
        let frames = [t(2), t(3)];
        let (chosen, dup, _) = run(&frames, 4);
        assert_eq!(chosen, vec![Some(t(2)), None, None, Some(t(3))]);
        // Slots 0 and 1 had no frame in their window; slot 2 re-uses its own frame (in its window).
        assert_eq!(dup, 2);
    }

    #[test]
    fn a_camera_that_stops_repeats_to_the_end() {
        let frames = [t(0), t(1)];
        let (chosen, dup, _) = run(&frames, 4);
        assert_eq!(chosen, vec![Some(t(0)), Some(t(1)), None, None]);
        assert_eq!(dup, 2);
    }

    #[test]
    fn no_frame_at_all_cannot_finish() {
        let mut picker = FramePicker::<u64>::new(t(0), FPS);
        assert!(!picker.advance(3, true, |_, _| {}));
    }

    #[test]
    fn undecided_slots_wait_for_a_later_frame() {
        let mut picker = FramePicker::<u64>::new(t(0), FPS);
        let mut n = 0;
        picker.push(t(0) - 1_000_000);
        picker.advance(10, false, |_, _| n += 1);
        assert_eq!(n, 0, "a frame just before t_0 may be beaten by one just after");
        picker.push(t(0) + 5_000_000);
        picker.advance(10, false, |_, _| n += 1);
        assert_eq!(n, 1);
    }

    fn record(t_ns: u64, x: f64) -> StateRecord {
        let mut r = StateRecord::zeroed(t_ns);
        r.follower_q_rad = [x; 12];
        r.leader_q_rad = [2.0 * x; 12];
        r.tcp_pose_base[0][5] = if x < 0.5 { 3.1 } else { -3.1 };
        r.cam_u[6] = if x < 0.7 { 1.0 } else { 0.0 };
        r
    }

    #[test]
    fn state_is_interpolated_linearly_at_grid_times() {
        let t0 = 1_000_000_000;
        let mut grid = StateGrid::new(t0, FPS);
        let mut out = Vec::new();
        // 200 Hz records of x = seconds since t0.
        for i in 0..=40u64 {
            let t_ns = t0 + i * 5_000_000;
            grid.push(&record(t_ns, (t_ns - t0) as f64 * 1e-9), |k, s| out.push((k, *s)));
        }
        assert_eq!(grid.len(), 7); // 0.2 s at 30 fps: slots 0..=6
        for (k, s) in &out {
            let want_s = (grid_time_ns(t0, FPS, *k) - t0) as f64 * 1e-9;
            assert!((s.follower_q_rad[3] - want_s).abs() < 1e-9, "slot {k}");
            assert!((s.leader_q_rad[11] - 2.0 * want_s).abs() < 1e-9);
        }
    }

    #[test]
    fn angles_take_the_short_way_and_binaries_the_nearer_record() {
        let a = record(0, 0.0);
        let b = record(10, 1.0);
        let mid = interpolate(&a, &b, 5);
        // 3.1 → −3.1 through π, not through 0.
        assert!(mid.tcp_pose_base[0][5].abs() > 3.1);
        assert_eq!(interpolate(&a, &b, 4).cam_u[6], 1.0);
        assert_eq!(interpolate(&a, &b, 6).cam_u[6], 0.0);
    }
}
