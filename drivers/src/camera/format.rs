//! Format negotiation: from what a V4L2 device offers (pixel formats × sizes × frame intervals), the mode to stream.
//!
//! The rules, in order:
//! 1. **The size is exact** (640×480 by default). The calibration's intrinsics are of that image; a
//!    camera that can only do another size is a configuration error, never silently scaled.
//! 2. **The frame rate is exact if the device offers it** at that size in any accepted format;
//!    otherwise the lowest rate above the wanted one (frames still come at least as often as
//!    planned; the frame store takes the newest); otherwise the highest rate not below `min_fps`.
//!    `min_fps` defaults to the wanted rate, so a camera that can only do 15 fps at 640×480 is a
//!    named error ([`NegotiationError::TooSlow`]) unless the config accepts it: at 15 fps t_obs is up
//!    to 67 ms old and the recorder duplicates every other frame.
//! 3. **Among modes of equal rate, the preferred pixel format wins** (default MJPEG, then YUYV):
//!    YUYV at 640×480@30 is 18.4 MB/s of isochronous USB bandwidth, so two YUYV cameras do not fit
//!    on one USB 2 controller, while MJPEG is a few MB/s. A rate beats the format: YUYV at 30 fps is
//!    chosen over MJPEG at 15.
//!
//! Frame rates are compared as exact fractions (V4L2 intervals are `numerator/denominator`
//! seconds): 30 fps is the interval 1/30, and a device listing 1001/30000 (29.97) is not 30.

use core::fmt;

/// The pixel formats hvla streams (V4L2 fourcc `MJPG` and `YUYV`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// Motion-JPEG: one JPEG per frame, kept as bytes for recording, decoded where pixels are needed.
    Mjpeg,
    /// YUYV 4:2:2, converted to RGB8 on capture.
    Yuyv,
}

impl PixelFormat {
    /// The V4L2 fourcc.
    pub const fn fourcc(self) -> [u8; 4] {
        match self {
            PixelFormat::Mjpeg => *b"MJPG",
            PixelFormat::Yuyv => *b"YUYV",
        }
    }

    /// The format of a V4L2 fourcc, if hvla streams it.
    pub fn from_fourcc(fourcc: [u8; 4]) -> Option<PixelFormat> {
        [PixelFormat::Mjpeg, PixelFormat::Yuyv].into_iter().find(|f| f.fourcc() == fourcc)
    }

    /// The name used in configs: `mjpeg`, `yuyv`.
    pub const fn as_str(self) -> &'static str {
        match self {
            PixelFormat::Mjpeg => "mjpeg",
            PixelFormat::Yuyv => "yuyv",
        }
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A V4L2 frame interval: `numerator / denominator` seconds per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Interval {
    pub numerator: u32,
    pub denominator: u32,
}

impl Interval {
    /// The interval of `fps` frames per second (`1/fps`).
    pub const fn per_second(fps: u32) -> Interval {
        Interval { numerator: 1, denominator: fps }
    }

    /// Frames per second.
    pub fn fps(self) -> f64 {
        if self.numerator == 0 { 0.0 } else { f64::from(self.denominator) / f64::from(self.numerator) }
    }

    /// Whether `self` is a higher frame rate (a shorter interval) than `other`, exactly.
    fn faster_than(self, other: Interval) -> bool {
        u64::from(self.numerator) * u64::from(other.denominator)
            < u64::from(other.numerator) * u64::from(self.denominator)
    }

    fn same_rate(self, other: Interval) -> bool {
        u64::from(self.numerator) * u64::from(other.denominator)
            == u64::from(other.numerator) * u64::from(self.denominator)
    }

    fn is_valid(self) -> bool {
        self.numerator > 0 && self.denominator > 0
    }
}

impl fmt::Display for Interval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{} s ({:.3} fps)", self.numerator, self.denominator, self.fps())
    }
}

/// The frame intervals a device offers for one format and size (`VIDIOC_ENUM_FRAMEINTERVALS`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Intervals {
    Discrete(Vec<Interval>),
    /// Any interval from `min` (the highest rate) to `max` in steps of `step` (continuous: a step of 1/∞,
    /// which V4L2 reports as 1/1 and which is taken as "any").
    Stepwise {
        min: Interval,
        max: Interval,
        step: Interval,
    },
}

impl Intervals {
    /// Whether `interval` can be set exactly.
    fn offers(&self, interval: Interval) -> bool {
        match self {
            Intervals::Discrete(list) => list.iter().any(|i| i.is_valid() && i.same_rate(interval)),
            // Within [min, max]; the step is not checked: drivers round S_PARM to their grid and report what they
            // set, which the caller reads back.
            Intervals::Stepwise { min, max, .. } => !interval.faster_than(*min) && !max.faster_than(interval),
        }
    }

    /// The rates on offer, for choosing a fallback: the discrete list, or the two ends of a range.
    fn candidates(&self) -> Vec<Interval> {
        match self {
            Intervals::Discrete(list) => list.iter().copied().filter(|i| i.is_valid()).collect(),
            Intervals::Stepwise { min, max, .. } => [*min, *max].into_iter().filter(|i| i.is_valid()).collect(),
        }
    }
}

/// One size of one pixel format and its intervals: a row of `v4l2-ctl --list-formats-ext`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModeCaps {
    /// The V4L2 fourcc (`MJPG`, `YUYV`, `H264`, …): formats hvla does not stream are kept to be listed in errors.
    pub fourcc: [u8; 4],
    pub width_px: u32,
    pub height_px: u32,
    pub intervals: Intervals,
}

/// What hvla wants from a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct FormatRequest {
    pub width_px: u32,
    pub height_px: u32,
    /// The wanted rate [camera fps], frames per second.
    pub fps: u32,
    /// The lowest rate accepted when the wanted one is not offered; defaults to `fps` (no slower fallback).
    pub min_fps: u32,
    /// Accepted formats, most preferred first.
    pub formats: Vec<PixelFormat>,
}

impl Default for FormatRequest {
    /// 640×480 at 30 fps, MJPEG preferred, YUYV accepted (SPEC section 1).
    fn default() -> FormatRequest {
        FormatRequest {
            width_px: 640,
            height_px: 480,
            fps: 30,
            min_fps: 30,
            formats: vec![PixelFormat::Mjpeg, PixelFormat::Yuyv],
        }
    }
}

/// The mode chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Negotiated {
    pub format: PixelFormat,
    pub width_px: u32,
    pub height_px: u32,
    pub interval: Interval,
}

/// Why no mode fits. Each says what the device offers, so the fix (another size, rate or camera) is visible.
#[derive(Debug, Clone, PartialEq)]
pub enum NegotiationError {
    /// The device offers none of the accepted formats at any size.
    NoFormat { wanted: Vec<PixelFormat>, offered: Vec<String> },
    /// The accepted formats exist, but not at the wanted size.
    NoSize { width_px: u32, height_px: u32, offered: Vec<String> },
    /// The size exists, but only slower than `min_fps`.
    TooSlow { width_px: u32, height_px: u32, min_fps: u32, best: String },
    /// The request itself is empty (no formats, a zero size or rate, `min_fps` above `fps`).
    BadRequest(String),
}

impl fmt::Display for NegotiationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NegotiationError::NoFormat { wanted, offered } => {
                let wanted: Vec<&str> = wanted.iter().map(|p| p.as_str()).collect();
                write!(
                    f,
                    "the device offers none of the accepted formats ({}); it offers {}; use a UVC camera with MJPEG or YUYV",
                    wanted.join(", "),
                    list_or_nothing(offered)
                )
            }
            NegotiationError::NoSize { width_px, height_px, offered } => write!(
                f,
                "the device has no {width_px}×{height_px} mode in an accepted format; it offers {}; set the camera's \
                 size in the config to one of these and calibrate at that size",
                list_or_nothing(offered)
            ),
            NegotiationError::TooSlow { width_px, height_px, min_fps, best } => write!(
                f,
                "at {width_px}×{height_px} the device is at best {best}, slower than the {min_fps} fps required; lower \
                 the camera's min_fps in the config to accept it, or use another camera"
            ),
            NegotiationError::BadRequest(why) => write!(f, "the camera request is invalid: {why}"),
        }
    }
}

impl std::error::Error for NegotiationError {}

fn list_or_nothing(items: &[String]) -> String {
    if items.is_empty() { "nothing".to_string() } else { items.join(", ") }
}

fn fourcc_str(fourcc: [u8; 4]) -> String {
    fourcc.iter().map(|&b| if b.is_ascii_graphic() { b as char } else { '?' }).collect()
}

/// Chooses the mode to stream (the rules are in the module doc).
pub fn negotiate(caps: &[ModeCaps], request: &FormatRequest) -> Result<Negotiated, NegotiationError> {
    if request.formats.is_empty() {
        return Err(NegotiationError::BadRequest("no accepted pixel format".into()));
    }
    if request.width_px == 0 || request.height_px == 0 || request.fps == 0 || request.min_fps == 0 {
        return Err(NegotiationError::BadRequest(format!(
            "{}×{} px at {} fps (min {}) has a zero in it",
            request.width_px, request.height_px, request.fps, request.min_fps
        )));
    }
    if request.min_fps > request.fps {
        return Err(NegotiationError::BadRequest(format!("min_fps {} is above fps {}", request.min_fps, request.fps)));
    }
    let preference = |fourcc: [u8; 4]| request.formats.iter().position(|f| f.fourcc() == fourcc);
    let accepted: Vec<&ModeCaps> = caps.iter().filter(|m| preference(m.fourcc).is_some()).collect();
    if accepted.is_empty() {
        let mut offered: Vec<String> = caps.iter().map(|m| fourcc_str(m.fourcc)).collect();
        offered.dedup();
        return Err(NegotiationError::NoFormat { wanted: request.formats.clone(), offered });
    }
    let sized: Vec<&ModeCaps> = accepted
        .iter()
        .copied()
        .filter(|m| m.width_px == request.width_px && m.height_px == request.height_px)
        .collect();
    if sized.is_empty() {
        let offered =
            accepted.iter().map(|m| format!("{} {}×{}", fourcc_str(m.fourcc), m.width_px, m.height_px)).collect();
        return Err(NegotiationError::NoSize { width_px: request.width_px, height_px: request.height_px, offered });
    }
    // Each candidate gets (rate class, rate key, format rank); lower is better. Class 0: the exact rate; 1: faster
    // than wanted, the slowest of those first (key: fps in millionths); 2: slower but not below min_fps, the
    // fastest first (key: the interval in millionths of a second). Integer keys, so no float compares.
    let wanted = Interval::per_second(request.fps);
    let floor = Interval::per_second(request.min_fps);
    let mut best: Option<((u8, u64, usize), Negotiated)> = None;
    let mut fastest: Option<Interval> = None;
    for m in &sized {
        let Some(format) = PixelFormat::from_fourcc(m.fourcc) else { continue };
        let format_rank = preference(m.fourcc).unwrap_or(usize::MAX);
        let mut consider = |interval: Interval, class: u8, key: u64| {
            let rank = (class, key, format_rank);
            if best.as_ref().is_none_or(|(r, _)| rank < *r) {
                best = Some((rank, Negotiated { format, width_px: m.width_px, height_px: m.height_px, interval }));
            }
        };
        if m.intervals.offers(wanted) {
            consider(wanted, 0, 0);
            continue;
        }
        for i in m.intervals.candidates() {
            if fastest.is_none_or(|f| i.faster_than(f)) {
                fastest = Some(i);
            }
            let (num, den) = (u64::from(i.numerator), u64::from(i.denominator));
            if i.faster_than(wanted) {
                consider(i, 1, den * 1_000_000 / num);
            } else if !floor.faster_than(i) {
                consider(i, 2, num * 1_000_000 / den);
            }
        }
    }
    match best {
        Some((_, n)) => Ok(n),
        None => Err(NegotiationError::TooSlow {
            width_px: request.width_px,
            height_px: request.height_px,
            min_fps: request.min_fps,
            best: fastest.map_or_else(|| "no frame interval".to_string(), |i| i.to_string()),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn discrete(fps: &[u32]) -> Intervals {
        Intervals::Discrete(fps.iter().map(|&f| Interval::per_second(f)).collect())
    }

    fn mode(fourcc: &[u8; 4], width_px: u32, height_px: u32, fps: &[u32]) -> ModeCaps {
        ModeCaps { fourcc: *fourcc, width_px, height_px, intervals: discrete(fps) }
    }

    /// A Logitech C920-class UVC webcam as `v4l2-ctl --list-formats-ext` lists it (YUYV, H264 and MJPG; the
    /// big YUYV modes are slow because uncompressed 1080p does not fit USB 2). Transcribed from such a listing:
    /// there is no camera on the machines these tests run on.
    fn c920_class() -> Vec<ModeCaps> {
        vec![
            mode(b"YUYV", 640, 480, &[30, 24, 20, 15, 10, 5]),
            mode(b"YUYV", 160, 90, &[30, 24, 20, 15, 10, 5]),
            mode(b"YUYV", 320, 240, &[30, 24, 20, 15, 10, 5]),
            mode(b"YUYV", 1280, 720, &[10, 5]),
            mode(b"YUYV", 1920, 1080, &[5]),
            mode(b"H264", 640, 480, &[30, 24, 20, 15, 10, 5]),
            mode(b"H264", 1920, 1080, &[30, 24, 20, 15, 10, 5]),
            mode(b"MJPG", 640, 480, &[30, 24, 20, 15, 10, 5]),
            mode(b"MJPG", 1280, 720, &[30, 24, 20, 15, 10, 5]),
            mode(b"MJPG", 1920, 1080, &[30, 24, 20, 15, 10, 5]),
        ]
    }

    #[test]
    fn a_typical_uvc_camera_gets_mjpeg_at_640x480_30() {
        let n = negotiate(&c920_class(), &FormatRequest::default()).unwrap();
        assert_eq!(
            n,
            Negotiated {
                format: PixelFormat::Mjpeg,
                width_px: 640,
                height_px: 480,
                interval: Interval::per_second(30)
            }
        );
        // Preferring YUYV (a camera whose MJPEG is poor) picks it at the same rate.
        let yuyv_first =
            FormatRequest { formats: vec![PixelFormat::Yuyv, PixelFormat::Mjpeg], ..FormatRequest::default() };
        assert_eq!(negotiate(&c920_class(), &yuyv_first).unwrap().format, PixelFormat::Yuyv);
    }

    #[test]
    fn a_yuyv_only_camera_gets_yuyv() {
        let caps: Vec<ModeCaps> = c920_class().into_iter().filter(|m| &m.fourcc == b"YUYV").collect();
        let n = negotiate(&caps, &FormatRequest::default()).unwrap();
        assert_eq!((n.format, n.interval), (PixelFormat::Yuyv, Interval::per_second(30)));
        // Only MJPEG accepted: a named error that lists what there is.
        let mjpeg_only = FormatRequest { formats: vec![PixelFormat::Mjpeg], ..FormatRequest::default() };
        let e = negotiate(&caps, &mjpeg_only).unwrap_err();
        assert!(matches!(e, NegotiationError::NoFormat { .. }), "{e}");
        assert!(e.to_string().contains("offers YUYV"), "{e}");
    }

    #[test]
    fn a_rate_beats_the_format() {
        // MJPEG only at 15, YUYV at 30: YUYV 30.
        let caps = vec![mode(b"MJPG", 640, 480, &[15]), mode(b"YUYV", 640, 480, &[30, 15])];
        let n = negotiate(&caps, &FormatRequest::default()).unwrap();
        assert_eq!((n.format, n.interval.fps()), (PixelFormat::Yuyv, 30.0));
    }

    #[test]
    fn only_another_size_is_a_named_error() {
        let caps =
            vec![mode(b"MJPG", 1280, 720, &[30]), mode(b"YUYV", 1280, 720, &[10]), mode(b"H264", 640, 480, &[30])];
        let e = negotiate(&caps, &FormatRequest::default()).unwrap_err();
        let NegotiationError::NoSize { ref offered, .. } = e else { panic!("{e}") };
        assert_eq!(offered, &["MJPG 1280×720", "YUYV 1280×720"], "H264 is not an accepted format");
        assert!(e.to_string().contains("no 640×480 mode") && e.to_string().contains("calibrate"), "{e}");
    }

    #[test]
    fn only_15_fps_is_refused_unless_min_fps_accepts_it() {
        let caps = vec![mode(b"MJPG", 640, 480, &[15, 10, 5]), mode(b"YUYV", 640, 480, &[10, 5])];
        let e = negotiate(&caps, &FormatRequest::default()).unwrap_err();
        assert!(matches!(e, NegotiationError::TooSlow { min_fps: 30, .. }), "{e}");
        assert!(e.to_string().contains("15.000 fps") && e.to_string().contains("min_fps"), "{e}");
        // Accepting 10 fps and up takes the fastest there is: MJPEG 15.
        let slower = FormatRequest { min_fps: 10, ..FormatRequest::default() };
        let n = negotiate(&caps, &slower).unwrap();
        assert_eq!((n.format, n.interval), (PixelFormat::Mjpeg, Interval::per_second(15)));
    }

    #[test]
    fn without_the_exact_rate_the_nearest_faster_one_wins() {
        let caps = vec![mode(b"MJPG", 640, 480, &[120, 60, 15])];
        assert_eq!(negotiate(&caps, &FormatRequest::default()).unwrap().interval, Interval::per_second(60));
        // 29.97 is not 30: it is below, so refused at min_fps 30 and taken at min_fps 25.
        let ntsc = vec![ModeCaps {
            fourcc: *b"MJPG",
            width_px: 640,
            height_px: 480,
            intervals: Intervals::Discrete(vec![Interval { numerator: 1001, denominator: 30000 }]),
        }];
        assert!(negotiate(&ntsc, &FormatRequest::default()).is_err());
        let n = negotiate(&ntsc, &FormatRequest { min_fps: 25, ..FormatRequest::default() }).unwrap();
        assert!((n.interval.fps() - 29.97).abs() < 1e-3);
    }

    #[test]
    fn stepwise_intervals_offer_any_rate_in_their_range() {
        let stepwise = |min_fps: u32, max_fps: u32| ModeCaps {
            fourcc: *b"YUYV",
            width_px: 640,
            height_px: 480,
            intervals: Intervals::Stepwise {
                min: Interval::per_second(max_fps),
                max: Interval::per_second(min_fps),
                step: Interval { numerator: 1, denominator: 1 },
            },
        };
        let n = negotiate(&[stepwise(1, 60)], &FormatRequest::default()).unwrap();
        assert_eq!(n.interval, Interval::per_second(30));
        // A range that stops at 20 fps: its fastest end, if allowed.
        assert!(matches!(
            negotiate(&[stepwise(5, 20)], &FormatRequest::default()),
            Err(NegotiationError::TooSlow { .. })
        ));
        let n = negotiate(&[stepwise(5, 20)], &FormatRequest { min_fps: 15, ..FormatRequest::default() }).unwrap();
        assert_eq!(n.interval, Interval::per_second(20));
    }

    #[test]
    fn bad_requests_and_empty_devices_say_so() {
        let none = FormatRequest { formats: vec![], ..FormatRequest::default() };
        assert!(matches!(negotiate(&c920_class(), &none), Err(NegotiationError::BadRequest(_))));
        let inverted = FormatRequest { min_fps: 60, ..FormatRequest::default() };
        assert!(negotiate(&c920_class(), &inverted).unwrap_err().to_string().contains("min_fps 60 is above fps 30"));
        let e = negotiate(&[], &FormatRequest::default()).unwrap_err();
        assert!(e.to_string().contains("offers nothing"), "{e}");
        // Zero intervals from a broken driver are ignored, not divided by.
        let broken = vec![ModeCaps {
            fourcc: *b"MJPG",
            width_px: 640,
            height_px: 480,
            intervals: Intervals::Discrete(vec![Interval { numerator: 0, denominator: 30 }]),
        }];
        assert!(matches!(negotiate(&broken, &FormatRequest::default()), Err(NegotiationError::TooSlow { .. })));
    }

    #[test]
    fn fourccs_round_trip() {
        for f in [PixelFormat::Mjpeg, PixelFormat::Yuyv] {
            assert_eq!(PixelFormat::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!(PixelFormat::from_fourcc(*b"H264"), None);
        assert_eq!(fourcc_str([b'M', b'J', 0, b'G']), "MJ?G");
    }
}
