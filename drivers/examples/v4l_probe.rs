//! v4l_probe: lists the UVC cameras, opens one by serial or port path, captures N frames and reports fps, gaps and stamps (feature `camera-v4l`; run by `tools/camera_check.sh`).
//!
//! ```text
//! v4l_probe list
//! v4l_probe capture <serial:…|port:…|/dev/…> [--frames 300] [--fps 30] [--min-fps 30] [--format mjpeg|yuyv]
//!                   [--lock] [--timeout-ms 1000] [--jpeg OUT.jpg]
//! ```
//! `capture` prints the modes the camera offers, the one chosen, then per-run figures: measured fps
//! (from the frame stamps), sequence gaps and dropped frames, how many stamps fell back to the receive
//! time, the stamp deltas (min / mean / max, ms) and the stamp age at delivery (receive − stamp, ms),
//! the exposure and white-balance values before and after (with `--lock`, they must not move after
//! the lock), one MJPEG decode time; it writes one frame as a JPEG. Its last line is `PASS` or `FAIL:
//! why` (exit 0 / 1), judged against the wanted rate: fps within 3 %, no gaps, device stamps.

use std::path::Path;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use hvla_drivers::camera::controls::{
    Exposure, V4L2_CID_AUTO_WHITE_BALANCE, V4L2_CID_EXPOSURE_ABSOLUTE, V4L2_CID_EXPOSURE_AUTO,
    V4L2_CID_WHITE_BALANCE_TEMPERATURE, WhiteBalance,
};
use hvla_drivers::camera::format::{Intervals, PixelFormat};
use hvla_drivers::camera::select::{DEV_V4L, DeviceSelector, list_cameras};
use hvla_drivers::camera::v4l::{V4lCamera, V4lConfig};
use hvla_drivers::camera::{Camera, CameraFrame, CameraName};
use hvla_drivers::time::{Clock, MonotonicClock};

fn usage() -> ExitCode {
    eprintln!(
        "usage: v4l_probe list\n       v4l_probe capture <serial:…|port:…|/dev/…> [--frames N] [--fps F] [--min-fps F] \
         [--format mjpeg|yuyv] [--lock] [--timeout-ms MS] [--jpeg OUT.jpg]"
    );
    ExitCode::from(2)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("list") => list(),
        Some("capture") if args.len() >= 2 => match capture(&args[1], &args[2..]) {
            Ok(()) => {
                println!("PASS");
                ExitCode::SUCCESS
            }
            Err(why) => {
                println!("FAIL: {why}");
                ExitCode::from(1)
            }
        },
        _ => usage(),
    }
}

fn list() -> ExitCode {
    let cameras = list_cameras(Path::new(DEV_V4L));
    if cameras.is_empty() {
        println!("no V4L2 camera has a stable name under {DEV_V4L} (is one plugged in? is udev running?)");
        return ExitCode::from(1);
    }
    for c in cameras {
        println!("{}", c.node.display());
        println!("  serial: {}", c.serial.as_deref().map_or("none".into(), |s| format!("serial:{s}")));
        println!("  port:   {}", c.port.as_deref().map_or("none".into(), |p| format!("port:{p}")));
        println!("  by-id:  {}", c.by_id.as_deref().unwrap_or("none"));
    }
    ExitCode::SUCCESS
}

struct Options {
    frames: u32,
    timeout: Duration,
    jpeg_out: String,
    config: V4lConfig,
}

fn parse(selector: &str, rest: &[String]) -> Result<Options, String> {
    let device = DeviceSelector::parse(selector)?;
    let mut o = Options {
        frames: 300,
        timeout: Duration::from_millis(1000),
        jpeg_out: "v4l_probe.jpg".into(),
        config: V4lConfig::new(CameraName::High, device),
    };
    let mut it = rest.iter();
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let number = |v: &str| v.parse::<u32>().map_err(|e| format!("{flag} {v}: {e}"));
        match flag.as_str() {
            "--frames" => o.frames = number(value()?)?.max(2),
            "--fps" => {
                let fps = number(value()?)?;
                o.config.format.fps = fps;
                o.config.format.min_fps = o.config.format.min_fps.min(fps);
            }
            "--min-fps" => o.config.format.min_fps = number(value()?)?,
            "--timeout-ms" => o.timeout = Duration::from_millis(u64::from(number(value()?)?)),
            "--jpeg" => o.jpeg_out = value()?.clone(),
            "--lock" => {
                o.config.controls.exposure = Exposure::Lock;
                o.config.controls.white_balance = WhiteBalance::Lock;
            }
            "--format" => {
                o.config.format.formats = match value()?.as_str() {
                    "mjpeg" => vec![PixelFormat::Mjpeg],
                    "yuyv" => vec![PixelFormat::Yuyv],
                    other => return Err(format!("--format {other}: mjpeg or yuyv")),
                }
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    Ok(o)
}

fn print_controls(label: &str, cam: &V4lCamera) {
    let show = |id| cam.read_control(id).map_or("n/a".to_string(), |v| v.to_string());
    println!(
        "controls {label}: auto_exposure {} exposure_time_absolute {} (×100 µs) white_balance_automatic {} \
         white_balance_temperature {} K",
        show(V4L2_CID_EXPOSURE_AUTO),
        show(V4L2_CID_EXPOSURE_ABSOLUTE),
        show(V4L2_CID_AUTO_WHITE_BALANCE),
        show(V4L2_CID_WHITE_BALANCE_TEMPERATURE)
    );
}

fn capture(selector: &str, rest: &[String]) -> Result<(), String> {
    let o = parse(selector, rest)?;
    let wanted_fps = f64::from(o.config.format.fps);
    let lock_after = o.config.controls.lock_after_frames;
    let locking = o.config.controls.wants_lock();
    let mut cam = V4lCamera::open(o.config).map_err(|e| e.to_string())?;
    println!("device {} \"{}\" ({selector})", cam.node().display(), cam.card());
    println!("modes offered:");
    for m in cam.modes() {
        let rates = match &m.intervals {
            Intervals::Discrete(list) => list.iter().map(|i| format!("{:.2}", i.fps())).collect::<Vec<_>>().join(" "),
            Intervals::Stepwise { min, max, .. } => format!("{:.2}–{:.2} (stepwise)", max.fps(), min.fps()),
        };
        println!("  {} {}×{} fps {rates}", String::from_utf8_lossy(&m.fourcc), m.width_px, m.height_px);
    }
    let n = cam.negotiated();
    println!("streaming {} {}×{} at {}", n.format, n.width_px, n.height_px, n.interval);
    print_controls("at open", &cam);

    let mut frame = CameraFrame::new(cam.name());
    let mut stamps_ns = Vec::with_capacity(o.frames as usize);
    let mut ages_ms = Vec::with_capacity(o.frames as usize);
    let mut controls_at_lock = None;
    let started = Instant::now();
    for i in 0..o.frames {
        cam.next_frame(&mut frame, o.timeout).map_err(|e| format!("frame {i}: {e}"))?;
        ages_ms.push(MonotonicClock.now().secs_since(frame.stamp) * 1e3);
        stamps_ns.push(frame.stamp.as_nanos());
        if locking && i == lock_after + 1 {
            print_controls("after the lock", &cam);
            controls_at_lock = Some((
                cam.read_control(V4L2_CID_EXPOSURE_ABSOLUTE),
                cam.read_control(V4L2_CID_WHITE_BALANCE_TEMPERATURE),
            ));
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    print_controls("at the end", &cam);

    let deltas_ms: Vec<f64> = stamps_ns.windows(2).map(|w| (w[1] as f64 - w[0] as f64) * 1e-6).collect();
    let span_s = (stamps_ns[stamps_ns.len() - 1] - stamps_ns[0]) as f64 * 1e-9;
    let c = cam.counters();
    let fps = (c.frames + c.dropped_frames - 1) as f64 / span_s.max(1e-9);
    let stats = |v: &[f64]| {
        let min = v.iter().copied().fold(f64::INFINITY, f64::min);
        let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (min, v.iter().sum::<f64>() / v.len() as f64, max)
    };
    let (dmin, dmean, dmax) = stats(&deltas_ms);
    let (amin, amean, amax) = stats(&ages_ms);
    println!("frames {} in {wall_s:.2} s wall; measured {fps:.2} fps from stamps (wanted {wanted_fps})", c.frames);
    println!(
        "gaps {} dropped {} corrupt {} receive-time stamps {} sequence resets {} restarts {}",
        c.gaps, c.dropped_frames, c.corrupt_frames, c.receive_stamps, c.sequence_resets, c.restarts
    );
    println!("stamp delta ms: min {dmin:.2} mean {dmean:.2} max {dmax:.2}");
    println!("stamp age at delivery ms: min {amin:.2} mean {amean:.2} max {amax:.2}");

    // One frame to look at: an MJPEG frame as it came (and decoded once, timed), YUYV encoded.
    if n.format == PixelFormat::Mjpeg {
        std::fs::write(&o.jpeg_out, &frame.jpeg).map_err(|e| format!("{}: {e}", o.jpeg_out))?;
        let t = Instant::now();
        frame.decode_jpeg().map_err(|e| e.to_string())?;
        println!("decoded the last frame in {:.2} ms (zune-jpeg)", t.elapsed().as_secs_f64() * 1e3);
    } else {
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, 90)
            .encode(&frame.rgb, n.width_px as u16, n.height_px as u16, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| format!("encoding the frame: {e}"))?;
        std::fs::write(&o.jpeg_out, out).map_err(|e| format!("{}: {e}", o.jpeg_out))?;
    }
    let centre = frame.pixel(n.width_px / 2, n.height_px / 2);
    println!("wrote {} (centre pixel {centre:?})", o.jpeg_out);

    let mut problems = Vec::new();
    if (fps - wanted_fps).abs() > 0.03 * wanted_fps {
        problems.push(format!("{fps:.2} fps, wanted {wanted_fps}"));
    }
    if c.gaps > 0 {
        problems.push(format!("{} dropped frames in {} gaps", c.dropped_frames, c.gaps));
    }
    if c.receive_stamps > 0 {
        problems.push(format!("{} frames without a usable device stamp", c.receive_stamps));
    }
    if let Some(at_lock) = controls_at_lock {
        let now = (cam.read_control(V4L2_CID_EXPOSURE_ABSOLUTE), cam.read_control(V4L2_CID_WHITE_BALANCE_TEMPERATURE));
        if now != at_lock {
            problems.push(format!("locked controls moved: {at_lock:?} → {now:?}"));
        }
    }
    if problems.is_empty() { Ok(()) } else { Err(problems.join("; ")) }
}
