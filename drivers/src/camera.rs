//! Cameras: one `Camera` trait for the capture backends (V4L2 later, hil_mock's synthetic camera now), the frame they fill and their errors.
//!
//! The trait is **blocking next-frame with a timeout** ([`Camera::next_frame`]), not "latest
//! frame": a UVC camera delivers frames as events (V4L2 `DQBUF` after `poll`), and the receive
//! time is only meaningful when it is taken the moment the frame arrives. So each camera gets one
//! capture thread that blocks here, stamps the frame and publishes it into the frame store
//! (SPEC section 2); "the latest frame" and its staleness are the frame store's business, in one
//! place for all backends. The timeout turns a dead camera into a [`CameraError`] the thread can
//! report (a wrist camera's mask bit goes to 0, `cam_high` stops the policy) instead of a hang.
//!
//! [`CameraFrame`] is caller-owned and reused: a backend writes into its pixel buffer, which is
//! allocated once at the first frame of a given size (640×480×3 = 900 KiB), never per frame.

use core::fmt;
use std::time::Duration;

use crate::time::MonoTime;

/// The three cameras of the Cobot Magic (SPEC section 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CameraName {
    /// The third-person camera: it defines the action frame (`cam_T_world`) and t_obs.
    High,
    /// On the left follower's gripper.
    LeftWrist,
    /// On the right follower's gripper.
    RightWrist,
}

impl CameraName {
    pub const ALL: [CameraName; 3] = [CameraName::High, CameraName::LeftWrist, CameraName::RightWrist];

    /// The name used in configs, recordings and the remote schema.
    pub const fn as_str(self) -> &'static str {
        match self {
            CameraName::High => "cam_high",
            CameraName::LeftWrist => "cam_left_wrist",
            CameraName::RightWrist => "cam_right_wrist",
        }
    }

    /// Index into `[_; 3]` arrays, in [`CameraName::ALL`] order.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The camera called `name` (`cam_high`, `cam_left_wrist`, `cam_right_wrist`).
    pub fn from_name(name: &str) -> Option<CameraName> {
        CameraName::ALL.into_iter().find(|c| c.as_str() == name)
    }
}

impl fmt::Display for CameraName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One RGB8 frame: row-major, `height_px × width_px × 3` bytes, no row padding.
#[derive(Clone, PartialEq, Eq)]
pub struct CameraFrame {
    pub camera: CameraName,
    /// Capture time on hvla's one clock (a backend converts or replaces device stamps, SPEC section 2).
    pub stamp: MonoTime,
    /// Frames this camera produced before this one (0 for the first): a gap means dropped frames.
    pub sequence: u64,
    pub width_px: u32,
    pub height_px: u32,
    /// `width_px * height_px * 3` bytes once a backend filled the frame.
    pub rgb: Vec<u8>,
}

impl fmt::Debug for CameraFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CameraFrame")
            .field("camera", &self.camera)
            .field("stamp", &self.stamp)
            .field("sequence", &self.sequence)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("rgb_bytes", &self.rgb.len())
            .finish()
    }
}

impl CameraFrame {
    /// An empty frame for `camera`; the first [`CameraFrame::resize`] allocates its pixels.
    pub fn new(camera: CameraName) -> CameraFrame {
        CameraFrame { camera, stamp: MonoTime::ZERO, sequence: 0, width_px: 0, height_px: 0, rgb: Vec::new() }
    }

    /// Bytes of an RGB8 frame of this size.
    pub fn byte_len(width_px: u32, height_px: u32) -> usize {
        width_px as usize * height_px as usize * 3
    }

    /// Sets the size and makes the pixel buffer exactly that long, reusing its allocation when
    /// it is large enough (a backend calls this before writing a frame; same size = no work).
    pub fn resize(&mut self, width_px: u32, height_px: u32) {
        self.width_px = width_px;
        self.height_px = height_px;
        self.rgb.resize(Self::byte_len(width_px, height_px), 0);
    }

    /// The pixel at column `u`, row `v`, if inside the frame.
    pub fn pixel(&self, u: u32, v: u32) -> Option<[u8; 3]> {
        if u >= self.width_px || v >= self.height_px {
            return None;
        }
        let i = (v as usize * self.width_px as usize + u as usize) * 3;
        let p = self.rgb.get(i..i + 3)?;
        Some([p[0], p[1], p[2]])
    }

    /// Whether the buffer holds exactly one frame of the stated size.
    pub fn is_consistent(&self) -> bool {
        self.rgb.len() == Self::byte_len(self.width_px, self.height_px)
    }
}

/// Why a camera gave no frame. Every variant says which camera and what to do.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraError {
    /// No frame within the timeout: the camera stalled, was unplugged without the driver noticing,
    /// or another process holds it.
    Timeout { camera: CameraName, waited: Duration },
    /// The device or its source is gone (unplugged, closed, the simulation ended).
    Disconnected { camera: CameraName, reason: String },
    /// The device delivers something other than the configured RGB8 size or format.
    Format { camera: CameraName, reason: String },
    /// The camera's configuration cannot work (intrinsics, size, mount).
    Config { camera: CameraName, reason: String },
}

impl CameraError {
    /// The camera the error is about.
    pub fn camera(&self) -> CameraName {
        match self {
            CameraError::Timeout { camera, .. }
            | CameraError::Disconnected { camera, .. }
            | CameraError::Format { camera, .. }
            | CameraError::Config { camera, .. } => *camera,
        }
    }
}

impl fmt::Display for CameraError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CameraError::Timeout { camera, waited } => write!(
                f,
                "{camera}: no frame within {:.3} s; check that it is plugged in, that no other process \
                 holds it (`fuser /dev/video*`), and its USB bandwidth (one camera per USB controller at 640×480)",
                waited.as_secs_f64()
            ),
            CameraError::Disconnected { camera, reason } => {
                write!(f, "{camera} is gone ({reason}); reconnect it and restart the camera")
            }
            CameraError::Format { camera, reason } => write!(
                f,
                "{camera} delivers the wrong format ({reason}); configure it for RGB8 at the size in the config"
            ),
            CameraError::Config { camera, reason } => write!(f, "{camera} is misconfigured: {reason}"),
        }
    }
}

impl std::error::Error for CameraError {}

/// One camera as its capture thread sees it.
pub trait Camera: Send {
    fn name(&self) -> CameraName;

    /// The size of the frames it delivers, `(width_px, height_px)`.
    fn resolution(&self) -> (u32, u32);

    /// Blocks until the next frame is captured or `timeout` (wall clock) has passed, and writes it
    /// into `frame` (reusing its buffer; `frame.camera` is set to this camera). On an error `frame`
    /// keeps the last good frame's stamp and sequence, and its pixels are unspecified.
    fn next_frame(&mut self, frame: &mut CameraFrame, timeout: Duration) -> Result<(), CameraError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_index_in_order() {
        for (i, c) in CameraName::ALL.into_iter().enumerate() {
            assert_eq!(CameraName::from_name(c.as_str()), Some(c));
            assert_eq!(c.index(), i);
        }
        assert_eq!(CameraName::from_name("cam_low"), None);
        assert_eq!(CameraName::High.to_string(), "cam_high");
    }

    #[test]
    fn resize_reuses_the_buffer() {
        let mut f = CameraFrame::new(CameraName::High);
        assert!(f.is_consistent());
        f.resize(640, 480);
        assert_eq!(f.rgb.len(), 640 * 480 * 3);
        let ptr = f.rgb.as_ptr();
        f.resize(320, 240);
        f.resize(640, 480);
        assert_eq!(f.rgb.as_ptr(), ptr, "shrinking and growing back within capacity does not reallocate");
        f.rgb[(2 * 640 + 1) * 3] = 7;
        assert_eq!(f.pixel(1, 2), Some([7, 0, 0]));
        assert_eq!(f.pixel(640, 0), None);
    }

    #[test]
    fn errors_name_the_camera_and_the_fix() {
        let e = CameraError::Timeout { camera: CameraName::LeftWrist, waited: Duration::from_millis(500) };
        assert_eq!(e.camera(), CameraName::LeftWrist);
        let text = e.to_string();
        assert!(text.contains("cam_left_wrist") && text.contains("0.500 s") && text.contains("plugged"), "{text}");
        let e = CameraError::Disconnected { camera: CameraName::High, reason: "the simulation ended".into() };
        assert!(e.to_string().starts_with("cam_high is gone (the simulation ended)"), "{e}");
    }
}
