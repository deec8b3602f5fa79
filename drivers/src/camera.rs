//! Cameras: one `Camera` trait for the capture backends (V4L2 behind `camera-v4l`, hil_mock's synthetic camera), the frame they fill and their errors.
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
//! An MJPEG camera's frame keeps the JPEG as it came ([`CameraFrame::jpeg`]) and is decoded only
//! where pixels are needed ([`CameraFrame::decode_jpeg`]): the recorder stores the JPEG as it is,
//! and the policy decodes the few frames it looks at (cam_high at 10 fps) in its own thread, not
//! the capture thread 30 times a second.
//!
//! The device-free parts of a V4L2 camera live in the submodules and build and test without a
//! camera or the feature: [`format`] (choosing MJPEG or YUYV at 640×480@30 from what a device
//! offers), [`select`] (a camera by serial or USB port path through `/dev/v4l`), [`stamp`]
//! (V4L2 buffer stamps to [`MonoTime`], sequence gaps), [`pixels`] (YUYV to RGB8, JPEG decode),
//! [`controls`] (exposure and white-balance locking). [`v4l`] (feature `camera-v4l`) puts them
//! on a device.

pub mod controls;
pub mod format;
pub mod pixels;
pub mod select;
pub mod stamp;
#[cfg(all(feature = "camera-v4l", target_os = "linux"))]
pub mod v4l;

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

/// One camera frame: RGB8 pixels (row-major, `height_px × width_px × 3` bytes, no row padding), and
/// for an MJPEG camera the JPEG it sent, decoded into the pixels only when asked ([`CameraFrame::decode_jpeg`]).
#[derive(Clone, PartialEq, Eq)]
pub struct CameraFrame {
    pub camera: CameraName,
    /// Capture time on hvla's one clock (a backend converts or replaces device stamps, SPEC section 2).
    pub stamp: MonoTime,
    /// Frames this camera produced before this one (0 for the first): a gap means dropped frames.
    pub sequence: u64,
    pub width_px: u32,
    pub height_px: u32,
    /// `width_px * height_px * 3` bytes of this frame's pixels when [`CameraFrame::has_rgb`]; for a frame that
    /// holds only its JPEG (not decoded yet) its contents are a previous frame's.
    pub rgb: Vec<u8>,
    /// The frame as an MJPEG camera sent it (one JPEG), kept for recording without re-encoding; empty when the
    /// backend delivers raw pixels. Its allocation is reserved once for the largest frame the device can send.
    pub jpeg: Vec<u8>,
    /// Whether `rgb` holds this frame's pixels. Private so that only the methods below change it.
    rgb_ready: bool,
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
            .field("jpeg_bytes", &self.jpeg.len())
            .field("has_rgb", &self.rgb_ready)
            .finish()
    }
}

impl CameraFrame {
    /// An empty frame for `camera`; the first [`CameraFrame::resize`] allocates its pixels.
    pub fn new(camera: CameraName) -> CameraFrame {
        CameraFrame {
            camera,
            stamp: MonoTime::ZERO,
            sequence: 0,
            width_px: 0,
            height_px: 0,
            rgb: Vec::new(),
            jpeg: Vec::new(),
            rgb_ready: true,
        }
    }

    /// Bytes of an RGB8 frame of this size.
    pub fn byte_len(width_px: u32, height_px: u32) -> usize {
        width_px as usize * height_px as usize * 3
    }

    /// Prepares the frame for raw RGB8 pixels of this size: sets the size, makes the pixel buffer exactly that
    /// long (reusing its allocation when it is large enough; same size = no work), drops any JPEG and marks the
    /// pixels as this frame's. A backend calls this and then writes `rgb`.
    pub fn resize(&mut self, width_px: u32, height_px: u32) {
        self.width_px = width_px;
        self.height_px = height_px;
        self.rgb.resize(Self::byte_len(width_px, height_px), 0);
        self.jpeg.clear();
        self.rgb_ready = true;
    }

    /// Stores one MJPEG frame of the stated size as it came, without decoding it: the pixels are stale until
    /// [`CameraFrame::decode_jpeg`]. `max_bytes` is the largest frame the device can send (V4L2's
    /// `sizeimage`): the buffer reserves that at the first frame, so a later, larger JPEG does not reallocate.
    pub fn set_jpeg(&mut self, width_px: u32, height_px: u32, jpeg: &[u8], max_bytes: usize) {
        self.width_px = width_px;
        self.height_px = height_px;
        self.jpeg.clear();
        self.jpeg.reserve(max_bytes.max(jpeg.len()));
        self.jpeg.extend_from_slice(jpeg);
        self.rgb_ready = false;
    }

    /// Fills the frame from one YUYV image (rows `stride_bytes` apart, as V4L2's `bytesperline`), converted to
    /// RGB8 into the reused pixel buffer.
    pub fn set_yuyv(
        &mut self,
        width_px: u32,
        height_px: u32,
        stride_bytes: usize,
        yuyv: &[u8],
    ) -> Result<(), CameraError> {
        self.resize(width_px, height_px);
        pixels::yuyv_to_rgb8(yuyv, width_px, height_px, stride_bytes, &mut self.rgb)
            .map_err(|reason| CameraError::Format { camera: self.camera, reason })
    }

    /// Whether `rgb` holds this frame's pixels (false for an MJPEG frame not decoded yet).
    pub fn has_rgb(&self) -> bool {
        self.rgb_ready
    }

    /// Makes `rgb` this frame's pixels: decodes the JPEG (zune-jpeg) into the reused pixel buffer; does nothing
    /// when the pixels are already there. A JPEG that does not decode, or decodes to another size than the
    /// frame states, is a [`CameraError::Format`] and leaves the frame without pixels.
    pub fn decode_jpeg(&mut self) -> Result<(), CameraError> {
        if self.rgb_ready {
            return Ok(());
        }
        let (width_px, height_px) = (self.width_px, self.height_px);
        self.rgb.resize(Self::byte_len(width_px, height_px), 0);
        pixels::decode_jpeg_rgb8(&self.jpeg, width_px, height_px, &mut self.rgb)
            .map_err(|reason| CameraError::Format { camera: self.camera, reason })?;
        self.rgb_ready = true;
        Ok(())
    }

    /// The pixel at column `u`, row `v`, if inside the frame and the pixels are there.
    pub fn pixel(&self, u: u32, v: u32) -> Option<[u8; 3]> {
        if u >= self.width_px || v >= self.height_px || !self.rgb_ready {
            return None;
        }
        let i = (v as usize * self.width_px as usize + u as usize) * 3;
        let p = self.rgb.get(i..i + 3)?;
        Some([p[0], p[1], p[2]])
    }

    /// Whether the frame holds what it says: exactly one RGB8 frame of the stated size, or a JPEG not decoded yet.
    pub fn is_consistent(&self) -> bool {
        if self.rgb_ready {
            self.rgb.len() == Self::byte_len(self.width_px, self.height_px)
        } else {
            !self.jpeg.is_empty()
        }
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
    /// The device cannot deliver the configured size, rate or format, or a frame does not decode.
    Format { camera: CameraName, reason: String },
    /// The camera's configuration cannot work (intrinsics, size, mount).
    Config { camera: CameraName, reason: String },
    /// No device matches the configured serial or path; `reason` lists what is there.
    NotFound { camera: CameraName, reason: String },
    /// The device exists but another process streams from it (V4L2 `EBUSY`).
    Busy { camera: CameraName, device: String },
}

impl CameraError {
    /// The camera the error is about.
    pub fn camera(&self) -> CameraName {
        match self {
            CameraError::Timeout { camera, .. }
            | CameraError::Disconnected { camera, .. }
            | CameraError::Format { camera, .. }
            | CameraError::Config { camera, .. }
            | CameraError::NotFound { camera, .. }
            | CameraError::Busy { camera, .. } => *camera,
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
            CameraError::Format { camera, reason } => write!(f, "{camera}: unusable format: {reason}"),
            CameraError::Config { camera, reason } => write!(f, "{camera} is misconfigured: {reason}"),
            CameraError::NotFound { camera, reason } => write!(
                f,
                "{camera}: no such camera ({reason}); check that it is plugged in (`ls -l /dev/v4l/by-id \
                 /dev/v4l/by-path`) and that the serial or port path in the config is the one listed there"
            ),
            CameraError::Busy { camera, device } => write!(
                f,
                "{camera}: {device} is busy: another process streams from it; find it with `fuser -v {device}` \
                 and stop it (another hvla, a browser, cheese, a ROS camera node)"
            ),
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

    fn tiny_jpeg(rgb: &[u8], width_px: u16, height_px: u16) -> Vec<u8> {
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, 90)
            .encode(rgb, width_px, height_px, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        out
    }

    #[test]
    fn mjpeg_passes_through_and_decodes_only_when_asked() {
        let grey: Vec<u8> = vec![128; 16 * 8 * 3];
        let jpeg = tiny_jpeg(&grey, 16, 8);
        let mut f = CameraFrame::new(CameraName::High);
        f.set_jpeg(16, 8, &jpeg, 4096);
        assert_eq!(f.jpeg, jpeg, "the bytes as they came, for the recorder");
        assert!(!f.has_rgb() && f.is_consistent() && f.pixel(0, 0).is_none());
        f.decode_jpeg().unwrap();
        assert!(f.has_rgb() && f.is_consistent());
        let p = f.pixel(7, 3).unwrap();
        assert!(p.iter().all(|c| c.abs_diff(128) <= 3), "{p:?}");
        assert_eq!(f.jpeg, jpeg, "decoding keeps the JPEG");
        // The next frame reuses both buffers: no allocation after the first frame, whatever the JPEG's size.
        let (jpeg_ptr, jpeg_cap, rgb_ptr) = (f.jpeg.as_ptr(), f.jpeg.capacity(), f.rgb.as_ptr());
        assert!(jpeg_cap >= 4096);
        let noisy: Vec<u8> = (0..16 * 8 * 3).map(|i| (i * 97 % 251) as u8).collect();
        let bigger = tiny_jpeg(&noisy, 16, 8);
        assert!(bigger.len() > jpeg.len() && bigger.len() <= 4096);
        f.set_jpeg(16, 8, &bigger, 4096);
        f.decode_jpeg().unwrap();
        assert_eq!((f.jpeg.as_ptr(), f.jpeg.capacity(), f.rgb.as_ptr()), (jpeg_ptr, jpeg_cap, rgb_ptr));
        // A raw frame afterwards drops the JPEG.
        f.resize(16, 8);
        assert!(f.jpeg.is_empty() && f.has_rgb());
    }

    #[test]
    fn a_bad_jpeg_is_a_format_error_and_leaves_no_pixels() {
        let mut f = CameraFrame::new(CameraName::RightWrist);
        f.set_jpeg(16, 8, b"\xFF\xD8 not a jpeg", 0);
        let e = f.decode_jpeg().unwrap_err();
        assert!(matches!(e, CameraError::Format { camera: CameraName::RightWrist, .. }), "{e}");
        assert!(!f.has_rgb());
        // The frame states 32×8 but the JPEG is 16×8.
        let jpeg = tiny_jpeg(&[0; 16 * 8 * 3], 16, 8);
        f.set_jpeg(32, 8, &jpeg, 0);
        assert!(f.decode_jpeg().unwrap_err().to_string().contains("16×8 px"));
    }

    #[test]
    fn yuyv_frames_fill_the_pixels() {
        let mut f = CameraFrame::new(CameraName::High);
        f.set_yuyv(2, 1, 4, &[235, 128, 16, 128]).unwrap();
        assert_eq!((f.pixel(0, 0), f.pixel(1, 0)), (Some([255, 255, 255]), Some([0, 0, 0])));
        assert!(matches!(f.set_yuyv(2, 2, 4, &[0; 4]), Err(CameraError::Format { .. })));
    }

    #[test]
    fn errors_name_the_camera_and_the_fix() {
        let e = CameraError::Timeout { camera: CameraName::LeftWrist, waited: Duration::from_millis(500) };
        assert_eq!(e.camera(), CameraName::LeftWrist);
        let text = e.to_string();
        assert!(text.contains("cam_left_wrist") && text.contains("0.500 s") && text.contains("plugged"), "{text}");
        let e = CameraError::Disconnected { camera: CameraName::High, reason: "the simulation ended".into() };
        assert!(e.to_string().starts_with("cam_high is gone (the simulation ended)"), "{e}");
        let e = CameraError::Busy { camera: CameraName::High, device: "/dev/video2".into() };
        assert!(e.to_string().contains("fuser -v /dev/video2"), "{e}");
        let e = CameraError::NotFound { camera: CameraName::High, reason: "no camera with serial X".into() };
        assert!(e.to_string().contains("/dev/v4l/by-id"), "{e}");
    }
}
