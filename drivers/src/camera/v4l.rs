//! `V4lCamera`: a UVC camera through V4L2 (the `v4l` crate, feature `camera-v4l`): mmap streaming, poll with a timeout, locked exposure.
//!
//! Opening: the selector is resolved through `/dev/v4l` ([`super::select`]), the device's modes are
//! enumerated and one is chosen ([`super::format`]), set with `S_FMT`/`S_PARM` and read back (a
//! driver may adjust what it was asked), the open-time controls are written ([`super::controls`]),
//! and [`BUFFERS`] mmap buffers are requested. Every failure names the device and what to do;
//! `EBUSY` (another process streams from it) is [`CameraError::Busy`].
//!
//! Capture: each [`Camera::next_frame`] polls the device for at most the timeout and dequeues
//! one buffer; the buffer stays dequeued until the next call (its bytes are copied into the
//! caller's reused [`CameraFrame`] first: a JPEG as it is, YUYV converted to RGB8), so the driver
//! always has `BUFFERS − 1` to fill and a slow reader shows up as sequence gaps, not as stale
//! frames. The stamp is the driver's CLOCK_MONOTONIC buffer stamp or the receive time
//! ([`super::stamp`]).
//!
//! Why the poll is done here and not by `v4l`'s stream: its `next()` re-queues the buffer it
//! handed out *before* it polls, so after a timeout the next call would queue that buffer twice
//! (`EINVAL`). Polling first leaves the stream untouched on a timeout. Any error inside `next()`
//! drops the stream (`STREAMOFF`, unmap) and the next call starts a new one, counted in
//! [`CaptureCounters::restarts`]. `v4l` panics in `Drop` when `STREAMOFF` or unmapping fails with
//! anything but `ENODEV`; that panic is contained here so that a camera error stays an error.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use v4l::buffer::Type as BufferType;
use v4l::device::Handle;
use v4l::frameinterval::FrameIntervalEnum;
use v4l::framesize::FrameSizeEnum;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, Format, FourCC, Fraction};

use super::controls::{ControlError, ImageControls, Phase, control_plan};
use super::format::{FormatRequest, Interval, Intervals, ModeCaps, Negotiated, PixelFormat, negotiate};
use super::select::{DEV_V4L, DeviceSelector, resolve};
use super::stamp::{CaptureCounters, SequenceTracker, V4L2_BUF_FLAG_ERROR, frame_stamp};
use super::{Camera, CameraError, CameraFrame, CameraName};
use crate::time::{Clock, MonotonicClock};

/// mmap buffers per camera: one held by hvla, three for the driver to fill (100 ms at 30 fps of slack
/// before frames drop).
pub const BUFFERS: u32 = 4;

/// How to open one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct V4lConfig {
    pub camera: CameraName,
    /// Which device: `serial:…`, `port:…` or a path ([`DeviceSelector::parse`]).
    pub device: DeviceSelector,
    /// Where the stable names are; [`DEV_V4L`] except in tests.
    pub v4l_dir: PathBuf,
    pub format: FormatRequest,
    pub controls: ImageControls,
    /// Decode MJPEG on the capture thread, for a consumer that reads `rgb` directly. Off by default: the
    /// recorder keeps the JPEG and the policy decodes the frames it uses ([`CameraFrame::decode_jpeg`]).
    pub decode_on_capture: bool,
}

impl V4lConfig {
    /// 640×480@30, MJPEG preferred, auto exposure and white balance, no decoding on capture.
    pub fn new(camera: CameraName, device: DeviceSelector) -> V4lConfig {
        V4lConfig {
            camera,
            device,
            v4l_dir: PathBuf::from(DEV_V4L),
            format: FormatRequest::default(),
            controls: ImageControls::default(),
            decode_on_capture: false,
        }
    }
}

/// One open V4L2 camera.
pub struct V4lCamera {
    config: V4lConfig,
    node: PathBuf,
    /// The device's name (`VIDIOC_QUERYCAP` card), for reports.
    card: String,
    device: Device,
    handle: Arc<Handle>,
    modes: Vec<ModeCaps>,
    negotiated: Negotiated,
    /// `bytesperline` of the format set: the YUYV row stride.
    stride_bytes: usize,
    /// `sizeimage`: the largest frame the driver can deliver (the JPEG buffer reserves it once).
    max_frame_bytes: usize,
    stream: Option<MmapStream<'static>>,
    /// Whether `stream` has been started and hvla holds one of its buffers.
    streaming: bool,
    frames_since_start: u64,
    lock_pending: bool,
    tracker: SequenceTracker,
}

impl std::fmt::Debug for V4lCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4lCamera")
            .field("camera", &self.config.camera)
            .field("node", &self.node)
            .field("negotiated", &self.negotiated)
            .field("streaming", &self.streaming)
            .field("counters", &self.tracker.counters())
            .finish()
    }
}

/// An I/O error of `what` on `node`, as the camera error that says what to do.
fn io_error(camera: CameraName, node: &Path, what: &str, e: &io::Error) -> CameraError {
    let device = node.display().to_string();
    match e.raw_os_error() {
        Some(libc_errno::EBUSY) => CameraError::Busy { camera, device },
        Some(libc_errno::ENOENT) => CameraError::NotFound { camera, reason: format!("{device} does not exist") },
        Some(libc_errno::ENODEV | libc_errno::ENXIO) => {
            CameraError::Disconnected { camera, reason: format!("{what} on {device}: the device was unplugged") }
        }
        Some(libc_errno::EACCES | libc_errno::EPERM) => CameraError::Config {
            camera,
            reason: format!(
                "{what} on {device}: permission denied; add the user to the `video` group (`sudo usermod -aG video \
                 $USER`, then log in again)"
            ),
        },
        Some(libc_errno::ENOSPC) => CameraError::Config {
            camera,
            reason: format!(
                "{what} on {device}: not enough USB bandwidth (ENOSPC); put the cameras on different USB \
                 controllers, or stream MJPEG instead of YUYV"
            ),
        },
        Some(libc_errno::ENOTTY) => CameraError::Format {
            camera,
            reason: format!("{what} on {device}: not a V4L2 device (ENOTTY); name a /dev/v4l/by-id or by-path link"),
        },
        _ if e.kind() == io::ErrorKind::TimedOut => {
            CameraError::Disconnected { camera, reason: format!("{what} on {device} timed out") }
        }
        _ => CameraError::Disconnected { camera, reason: format!("{what} on {device}: {e}") },
    }
}

/// The errno values used above (Linux; from asm-generic/errno-base.h), so this module needs no libc crate.
mod libc_errno {
    pub const EPERM: i32 = 1;
    pub const ENOENT: i32 = 2;
    pub const ENXIO: i32 = 6;
    pub const EBUSY: i32 = 16;
    pub const ENODEV: i32 = 19;
    pub const EACCES: i32 = 13;
    pub const ENOTTY: i32 = 25;
    pub const ENOSPC: i32 = 28;
}

/// Every mode the device offers for the formats it lists; a stepwise size range is entered only at the
/// requested size (enumerating every size of a range would be thousands of ioctls).
pub fn enumerate_modes(device: &Device, request: &FormatRequest) -> io::Result<Vec<ModeCaps>> {
    let mut modes = Vec::new();
    for desc in device.enum_formats()? {
        let fourcc = desc.fourcc;
        let Ok(sizes) = device.enum_framesizes(fourcc) else { continue };
        for size in sizes {
            let dims: Vec<(u32, u32)> = match size.size {
                FrameSizeEnum::Discrete(d) => vec![(d.width, d.height)],
                FrameSizeEnum::Stepwise(s) => {
                    let fits = |v: u32, min: u32, max: u32, step: u32| {
                        (min..=max).contains(&v) && (step == 0 || (v - min).is_multiple_of(step))
                    };
                    if fits(request.width_px, s.min_width, s.max_width, s.step_width)
                        && fits(request.height_px, s.min_height, s.max_height, s.step_height)
                    {
                        vec![(request.width_px, request.height_px)]
                    } else {
                        vec![(s.max_width, s.max_height)]
                    }
                }
            };
            for (width_px, height_px) in dims {
                let Ok(list) = device.enum_frameintervals(fourcc, width_px, height_px) else { continue };
                let mut discrete = Vec::new();
                let mut intervals = None;
                for fi in list {
                    match fi.interval {
                        FrameIntervalEnum::Discrete(f) => {
                            discrete.push(Interval { numerator: f.numerator, denominator: f.denominator })
                        }
                        FrameIntervalEnum::Stepwise(s) => {
                            let i = |f: Fraction| Interval { numerator: f.numerator, denominator: f.denominator };
                            intervals = Some(Intervals::Stepwise { min: i(s.min), max: i(s.max), step: i(s.step) });
                        }
                    }
                }
                let intervals = intervals.unwrap_or(Intervals::Discrete(discrete));
                modes.push(ModeCaps { fourcc: fourcc.repr, width_px, height_px, intervals });
            }
        }
    }
    Ok(modes)
}

impl V4lCamera {
    /// Opens, negotiates and configures the camera; streaming starts at the first [`Camera::next_frame`].
    pub fn open(config: V4lConfig) -> Result<V4lCamera, CameraError> {
        let camera = config.camera;
        let resolved = resolve(&config.device, &config.v4l_dir)
            .map_err(|reason| CameraError::NotFound { camera, reason: format!("{}: {reason}", config.device) })?;
        let node = resolved.node;
        let device = Device::with_path(&node).map_err(|e| io_error(camera, &node, "open", &e))?;
        let caps = device.query_caps().map_err(|e| io_error(camera, &node, "querying capabilities", &e))?;
        let needed = v4l::capability::Flags::VIDEO_CAPTURE | v4l::capability::Flags::STREAMING;
        if !caps.capabilities.contains(needed) {
            return Err(CameraError::Format {
                camera,
                reason: format!(
                    "{} ({}, driver {}) cannot stream video capture",
                    node.display(),
                    caps.card,
                    caps.driver
                ),
            });
        }
        let modes =
            enumerate_modes(&device, &config.format).map_err(|e| io_error(camera, &node, "listing formats", &e))?;
        let negotiated = negotiate(&modes, &config.format).map_err(|e| CameraError::Format {
            camera,
            reason: format!(
                "{} ({}): {e}{}",
                node.display(),
                config.device,
                if modes.is_empty() { " (is this a metadata node, video-index1?)" } else { "" }
            ),
        })?;
        let wanted = Format::new(negotiated.width_px, negotiated.height_px, FourCC::new(&negotiated.format.fourcc()));
        let set = device.set_format(&wanted).map_err(|e| io_error(camera, &node, "setting the format", &e))?;
        if (set.width, set.height, set.fourcc.repr) != (wanted.width, wanted.height, wanted.fourcc.repr) {
            return Err(CameraError::Format {
                camera,
                reason: format!(
                    "{} was asked for {} {}×{} and set {}×{} {}",
                    node.display(),
                    negotiated.format,
                    wanted.width,
                    wanted.height,
                    set.width,
                    set.height,
                    String::from_utf8_lossy(&set.fourcc.repr)
                ),
            });
        }
        let interval = Fraction::new(negotiated.interval.numerator, negotiated.interval.denominator);
        let params = device
            .set_params(&Parameters::new(interval))
            .map_err(|e| io_error(camera, &node, "setting the frame rate", &e))?;
        let actual = Interval { numerator: params.interval.numerator, denominator: params.interval.denominator };
        if actual.fps() + 1e-6 < f64::from(config.format.min_fps) {
            return Err(CameraError::Format {
                camera,
                reason: format!("{} was asked for {} and set {actual}", node.display(), negotiated.interval),
            });
        }
        let negotiated = Negotiated { interval: actual, ..negotiated };
        let mut cam = V4lCamera {
            stride_bytes: set.stride as usize,
            max_frame_bytes: set.size as usize,
            lock_pending: config.controls.wants_lock(),
            config,
            card: caps.card,
            handle: device.handle(),
            node,
            device,
            modes,
            negotiated,
            stream: None,
            streaming: false,
            frames_since_start: 0,
            tracker: SequenceTracker::new(),
        };
        cam.apply_controls(Phase::Open)?;
        cam.stream = Some(cam.new_stream()?);
        Ok(cam)
    }

    /// The device node opened (`/dev/videoN`).
    pub fn node(&self) -> &Path {
        &self.node
    }

    /// The device's own name (e.g. `HD Pro Webcam C920`).
    pub fn card(&self) -> &str {
        &self.card
    }

    /// The mode streamed.
    pub fn negotiated(&self) -> Negotiated {
        self.negotiated
    }

    /// Every mode the device offered.
    pub fn modes(&self) -> &[ModeCaps] {
        &self.modes
    }

    /// Frames, gaps, stamp fallbacks and restarts since open.
    pub fn counters(&self) -> CaptureCounters {
        self.tracker.counters()
    }

    /// A control's current value, `None` if the camera has no such control or it cannot be read.
    pub fn read_control(&self, id: u32) -> Option<i64> {
        match self.device.control(id).ok()?.value {
            v4l::control::Value::Integer(v) => Some(v),
            v4l::control::Value::Boolean(b) => Some(i64::from(b)),
            _ => None,
        }
    }

    fn apply_controls(&mut self, phase: Phase) -> Result<(), CameraError> {
        let camera = self.config.camera;
        let config_error =
            |e: ControlError| CameraError::Config { camera, reason: format!("{}: {e}", self.node.display()) };
        let plan = control_plan(&self.config.controls, phase, |id| self.read_control(id)).map_err(config_error)?;
        for w in plan {
            let ctrl = v4l::Control { id: w.id, value: v4l::control::Value::Integer(w.value) };
            // A control the camera lacks is skipped when it is optional (`exposure_dynamic_framerate`).
            if let Err(e) = self.device.set_control(ctrl)
                && w.required
            {
                return Err(config_error(ControlError { control: w.name, reason: format!("set to {}: {e}", w.value) }));
            }
        }
        Ok(())
    }

    fn new_stream(&self) -> Result<MmapStream<'static>, CameraError> {
        MmapStream::with_buffers(&self.device, BufferType::VideoCapture, BUFFERS)
            .map_err(|e| io_error(self.config.camera, &self.node, "requesting buffers", &e))
    }

    /// Stops and frees the stream; the next frame starts a new one.
    fn drop_stream(&mut self) {
        if let Some(stream) = self.stream.take() {
            // `v4l` panics in Drop on an unexpected STREAMOFF/munmap error; the camera is then broken anyway,
            // and the error that led here is reported by the caller.
            let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || drop(stream)));
        }
        // `next()` may have started streaming even when it failed, so every dropped stream is a restart.
        self.streaming = false;
        self.frames_since_start = 0;
        self.tracker.restart();
    }

    fn layout(&self) -> Layout {
        Layout {
            camera: self.config.camera,
            negotiated: self.negotiated,
            stride_bytes: self.stride_bytes,
            max_frame_bytes: self.max_frame_bytes,
            decode_on_capture: self.config.decode_on_capture,
        }
    }
}

/// What copying a buffer into a frame needs to know (a copy, so the stream can stay borrowed meanwhile).
#[derive(Debug, Clone, Copy)]
struct Layout {
    camera: CameraName,
    negotiated: Negotiated,
    stride_bytes: usize,
    max_frame_bytes: usize,
    decode_on_capture: bool,
}

/// Copies one dequeued buffer into `frame`. `Ok(false)`: the driver flagged it corrupt; skipped and counted.
fn fill(
    layout: Layout,
    tracker: &mut SequenceTracker,
    frame: &mut CameraFrame,
    bytes: &[u8],
    meta: &v4l::buffer::Metadata,
) -> Result<bool, CameraError> {
    // The receive time, as close to DQBUF as possible: the fallback stamp.
    let received = MonotonicClock.now();
    let used = (meta.bytesused as usize).min(bytes.len());
    if meta.flags.bits() & V4L2_BUF_FLAG_ERROR != 0 || used == 0 {
        tracker.skip_corrupt(meta.sequence);
        return Ok(false);
    }
    let n = layout.negotiated;
    frame.camera = layout.camera;
    match n.format {
        PixelFormat::Mjpeg => {
            frame.set_jpeg(n.width_px, n.height_px, &bytes[..used], layout.max_frame_bytes);
            if layout.decode_on_capture {
                frame.decode_jpeg()?;
            }
        }
        PixelFormat::Yuyv => frame.set_yuyv(n.width_px, n.height_px, layout.stride_bytes, &bytes[..used])?,
    }
    let (stamp, source) = frame_stamp(meta.timestamp.sec, meta.timestamp.usec, meta.flags.bits(), received);
    frame.stamp = stamp;
    frame.sequence = tracker.observe(meta.sequence, source);
    Ok(true)
}

impl Drop for V4lCamera {
    fn drop(&mut self) {
        self.drop_stream();
    }
}

impl Camera for V4lCamera {
    fn name(&self) -> CameraName {
        self.config.camera
    }

    fn resolution(&self) -> (u32, u32) {
        (self.negotiated.width_px, self.negotiated.height_px)
    }

    fn next_frame(&mut self, frame: &mut CameraFrame, timeout: Duration) -> Result<(), CameraError> {
        let camera = self.config.camera;
        // A day stands in for "forever": `Instant + Duration::MAX` would overflow.
        let deadline = Instant::now() + timeout.min(Duration::from_secs(86_400));
        // A due lock is applied before the frame, so that its error leaves the last frame as it was (the trait's
        // contract); it is tried once.
        if self.lock_pending && self.frames_since_start >= u64::from(self.config.controls.lock_after_frames) {
            self.lock_pending = false;
            self.apply_controls(Phase::Lock)?;
        }
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if self.stream.is_none() {
                self.stream = Some(self.new_stream()?);
            }
            if self.streaming {
                // Wait here, not in `v4l`'s next() (see the module doc). POLLIN = 1 (poll.h).
                let wait_ms = remaining.as_millis().min(i32::MAX as u128) as i32;
                match self.handle.poll(1, wait_ms) {
                    Ok(0) => return Err(CameraError::Timeout { camera, waited: timeout }),
                    Ok(_) => {}
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                    Err(e) => {
                        let err = io_error(camera, &self.node, "poll", &e);
                        self.drop_stream();
                        return Err(err);
                    }
                }
            }
            let layout = self.layout();
            let Some(stream) = self.stream.as_mut() else { unreachable!("created above") };
            // At the first frame `next()` queues every buffer, starts streaming and polls itself; later the
            // poll above said a buffer is ready, so this does not wait.
            // `v4l` takes whole milliseconds as an i32 and panics past that; a day is within it.
            stream.set_timeout(remaining.max(Duration::from_millis(1)));
            match stream.next() {
                Ok((bytes, meta)) => {
                    self.streaming = true;
                    self.frames_since_start += 1;
                    if !fill(layout, &mut self.tracker, frame, bytes, meta)? {
                        if Instant::now() >= deadline {
                            return Err(CameraError::Timeout { camera, waited: timeout });
                        }
                        continue;
                    }
                    return Ok(());
                }
                Err(e) => {
                    let err = if e.kind() == io::ErrorKind::TimedOut {
                        CameraError::Timeout { camera, waited: timeout }
                    } else {
                        io_error(camera, &self.node, "capture", &e)
                    };
                    // The stream's queue state is unknown now (see the module doc): start over next time.
                    self.drop_stream();
                    return Err(err);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn os_errors_become_camera_errors_that_say_what_to_do() {
        let node = Path::new("/dev/video2");
        let cam = CameraName::LeftWrist;
        let e = |errno| io_error(cam, node, "setting the format", &io::Error::from_raw_os_error(errno));
        assert_eq!(e(16), CameraError::Busy { camera: cam, device: "/dev/video2".into() });
        assert!(matches!(e(2), CameraError::NotFound { .. }));
        assert!(matches!(e(19), CameraError::Disconnected { ref reason, .. } if reason.contains("unplugged")));
        assert!(e(13).to_string().contains("video` group"), "{}", e(13));
        assert!(e(28).to_string().contains("USB bandwidth"), "{}", e(28));
        assert!(e(25).to_string().contains("not a V4L2 device"), "{}", e(25));
        let timeout = io_error(cam, node, "capture", &io::Error::new(io::ErrorKind::TimedOut, "VIDIOC_DQBUF"));
        assert!(matches!(timeout, CameraError::Disconnected { .. }));
    }

    #[test]
    fn opening_a_missing_camera_or_a_non_camera_is_a_clear_error() {
        let empty = tempfile::tempdir().unwrap();
        let mut config = V4lConfig::new(CameraName::High, DeviceSelector::Serial("AY3E5120024".into()));
        config.v4l_dir = empty.path().to_path_buf();
        let e = V4lCamera::open(config.clone()).unwrap_err();
        assert!(matches!(e, CameraError::NotFound { .. }), "{e}");
        assert!(e.to_string().contains("serial:AY3E5120024") && e.to_string().contains("no V4L2 camera"), "{e}");
        // /dev/null opens but answers no V4L2 ioctl.
        config.device = DeviceSelector::Path("/dev/null".into());
        let e = V4lCamera::open(config).unwrap_err();
        assert!(e.to_string().contains("not a V4L2 device"), "{e}");
    }
}
