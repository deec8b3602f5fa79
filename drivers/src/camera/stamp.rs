//! V4L2 buffer stamps to `MonoTime`, and the driver's sequence numbers to hvla's with gaps (dropped frames) counted.
//!
//! **Stamps.** A V4L2 buffer carries a `timeval` and flags. When the flags say
//! `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC` the stamp is CLOCK_MONOTONIC, hvla's clock, and is used as it
//! is (uvcvideo sets it; it maps the camera's own clock to the host's and means start of exposure,
//! or the USB arrival of the frame's first packet when the camera's clock data are poor). Any other
//! timestamp type (`UNKNOWN`, `COPY`: another clock or none) gives the receive time, taken right after
//! `DQBUF`. So does a monotonic stamp that cannot be right: zero, after the receive time, or more
//! than [`MAX_DEVICE_STAMP_AGE`] before it (a frame is dequeued within a few frame periods unless the
//! stamp is broken). Either way the per-camera `camera_latency_s` of the calibration is subtracted
//! later, by the frame store's user (SPEC section 2); this module does not know the camera's latency.
//!
//! **Sequence numbers.** The driver numbers the frames it captured (`v4l2_buffer.sequence`, 32 bits,
//! from 0 at `STREAMON`) including those it dropped for want of a free buffer, so a jump of `n`
//! means `n − 1` dropped frames. hvla's [`crate::camera::CameraFrame::sequence`] keeps those gaps, is
//! 64 bits (no wrap) and keeps counting across a stream restart, where the driver starts at 0 again.

use std::time::Duration;

use crate::time::MonoTime;

/// `V4L2_BUF_FLAG_TIMESTAMP_MASK` (videodev2.h): which clock the buffer stamp is on.
pub const V4L2_BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
/// `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`: the stamp is CLOCK_MONOTONIC.
pub const V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
/// `V4L2_BUF_FLAG_ERROR`: the driver says the frame's data are corrupted (a USB error mid-frame).
pub const V4L2_BUF_FLAG_ERROR: u32 = 0x0000_0040;

/// A device stamp older than this at dequeue is taken as broken (receive time instead). 1 s is 30 frame
/// periods: no driver queue holds frames that long, so only a wrong clock mapping gets there.
pub const MAX_DEVICE_STAMP_AGE: Duration = Duration::from_secs(1);

/// Which time a frame's stamp is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampSource {
    /// The driver's CLOCK_MONOTONIC buffer stamp.
    Device,
    /// The receive time: the driver's stamp is on another clock, missing, or implausible.
    Receive,
}

/// The stamp of a frame whose buffer says `sec`, `usec` and `flags`, dequeued at `received`.
pub fn frame_stamp(sec: i64, usec: i64, flags: u32, received: MonoTime) -> (MonoTime, StampSource) {
    let monotonic = flags & V4L2_BUF_FLAG_TIMESTAMP_MASK == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
    if !monotonic || sec < 0 || !(0..1_000_000).contains(&usec) || (sec == 0 && usec == 0) {
        return (received, StampSource::Receive);
    }
    let Some(ns) = (sec as u64).checked_mul(1_000_000_000).and_then(|ns| ns.checked_add(usec as u64 * 1_000)) else {
        return (received, StampSource::Receive);
    };
    let device = MonoTime::from_nanos(ns);
    if device > received || received.saturating_since(device) > MAX_DEVICE_STAMP_AGE {
        return (received, StampSource::Receive);
    }
    (device, StampSource::Device)
}

/// What a camera's capture has counted since it was opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CaptureCounters {
    /// Frames delivered.
    pub frames: u64,
    /// Frames the driver numbered but never delivered (the sum of the gaps).
    pub dropped_frames: u64,
    /// Gaps: how many times one or more frames were dropped.
    pub gaps: u64,
    /// Frames stamped with the receive time instead of the driver's stamp.
    pub receive_stamps: u64,
    /// Frames whose driver sequence went backwards or repeated without a restart (counted, not a gap).
    pub sequence_resets: u64,
    /// Frames the driver flagged as corrupted (`V4L2_BUF_FLAG_ERROR`) and that were skipped.
    pub corrupt_frames: u64,
    /// Stream restarts after a stall or an error.
    pub restarts: u64,
}

/// Turns the driver's 32-bit sequence numbers into hvla's 64-bit ones and counts the gaps.
#[derive(Debug, Clone, Default)]
pub struct SequenceTracker {
    last_driver: Option<u32>,
    next: u64,
    counters: CaptureCounters,
}

impl SequenceTracker {
    pub fn new() -> SequenceTracker {
        SequenceTracker::default()
    }

    /// The stream was restarted: the driver counts from 0 again, and what was lost meanwhile is unknown
    /// (the stall that caused the restart was reported as an error already).
    pub fn restart(&mut self) {
        self.last_driver = None;
        self.counters.restarts += 1;
    }

    /// A delivered frame the driver numbered `driver_sequence`, stamped from `source`: its hvla sequence.
    pub fn observe(&mut self, driver_sequence: u32, source: StampSource) -> u64 {
        if let Some(last) = self.last_driver {
            let step = driver_sequence.wrapping_sub(last);
            if step == 0 || step > u32::MAX / 2 {
                // Repeated or backwards (a driver reset we were not told about): no gap can be known.
                self.counters.sequence_resets += 1;
            } else if step > 1 {
                let lost = u64::from(step - 1);
                self.counters.dropped_frames += lost;
                self.counters.gaps += 1;
                self.next += lost;
            }
        }
        self.last_driver = Some(driver_sequence);
        self.counters.frames += 1;
        if source == StampSource::Receive {
            self.counters.receive_stamps += 1;
        }
        let sequence = self.next;
        self.next += 1;
        sequence
    }

    /// A frame the driver flagged as corrupted: skipped, counted, and its number still moves the sequence on,
    /// so the skip shows as a gap in the frames delivered.
    pub fn skip_corrupt(&mut self, driver_sequence: u32) {
        self.counters.corrupt_frames += 1;
        if let Some(last) = self.last_driver {
            let step = driver_sequence.wrapping_sub(last);
            if step > 0 && step <= u32::MAX / 2 {
                self.counters.dropped_frames += u64::from(step);
                self.counters.gaps += 1;
                self.next += u64::from(step);
                self.last_driver = Some(driver_sequence);
            }
        } else {
            self.counters.dropped_frames += 1;
            self.counters.gaps += 1;
            self.next += 1;
            self.last_driver = Some(driver_sequence);
        }
    }

    pub fn counters(&self) -> CaptureCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MONO: u32 = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;

    #[test]
    fn monotonic_stamps_are_used_as_they_are() {
        let received = MonoTime::from_nanos(100_050_000_000);
        let (t, src) = frame_stamp(100, 20_000, MONO | 0x1, received);
        assert_eq!((t, src), (MonoTime::from_nanos(100_020_000_000), StampSource::Device));
        // The source-of-stamp bits (SOE/EOF) do not matter.
        assert_eq!(frame_stamp(100, 20_000, MONO | 0x0001_0000, received).1, StampSource::Device);
    }

    #[test]
    fn other_clocks_and_implausible_stamps_give_the_receive_time() {
        let received = MonoTime::from_nanos(100_050_000_000);
        for (sec, usec, flags, why) in [
            (100, 20_000, 0, "TIMESTAMP_UNKNOWN"),
            (100, 20_000, 0x4000, "TIMESTAMP_COPY"),
            (0, 0, MONO, "zero"),
            (100, 60_000, MONO, "after the receive time"),
            (98, 0, MONO, "2 s before it"),
            (-1, 0, MONO, "negative"),
            (100, 1_000_000, MONO, "usec out of range"),
            (i64::MAX, 0, MONO, "overflows"),
        ] {
            assert_eq!(frame_stamp(sec, usec, flags, received), (received, StampSource::Receive), "{why}");
        }
        // Exactly at the age limit still counts as the device's.
        let (t, src) = frame_stamp(99, 50_000, MONO, received);
        assert_eq!((t.as_nanos(), src), (99_050_000_000, StampSource::Device));
    }

    #[test]
    fn gaps_in_the_driver_sequence_are_kept_and_counted() {
        let mut s = SequenceTracker::new();
        let out: Vec<u64> = [5, 6, 7, 10, 11, 15].into_iter().map(|d| s.observe(d, StampSource::Device)).collect();
        // The driver's first number is not hvla's: hvla starts at 0, and keeps the gaps.
        assert_eq!(out, [0, 1, 2, 5, 6, 10]);
        let c = s.counters();
        assert_eq!((c.frames, c.dropped_frames, c.gaps, c.receive_stamps), (6, 5, 2, 0));
    }

    #[test]
    fn the_sequence_survives_a_wrap_a_restart_and_a_reset() {
        let mut s = SequenceTracker::new();
        assert_eq!(s.observe(u32::MAX - 1, StampSource::Device), 0);
        assert_eq!(s.observe(u32::MAX, StampSource::Device), 1);
        assert_eq!(s.observe(1, StampSource::Receive), 3, "wrapped past 0: one dropped");
        s.restart();
        assert_eq!(s.observe(0, StampSource::Device), 4, "after a restart the driver's 0 continues hvla's count");
        assert_eq!(s.observe(0, StampSource::Device), 5, "a repeated number: no gap known");
        assert_eq!(s.observe(1, StampSource::Device), 6);
        let c = s.counters();
        assert_eq!(
            (c.frames, c.dropped_frames, c.gaps, c.receive_stamps, c.sequence_resets, c.restarts),
            (6, 1, 1, 1, 1, 1)
        );
    }

    #[test]
    fn corrupt_frames_are_skipped_as_gaps() {
        let mut s = SequenceTracker::new();
        assert_eq!(s.observe(0, StampSource::Device), 0);
        s.skip_corrupt(1);
        assert_eq!(s.observe(2, StampSource::Device), 2);
        let c = s.counters();
        assert_eq!((c.frames, c.corrupt_frames, c.dropped_frames, c.gaps), (2, 1, 1, 1));
    }
}
