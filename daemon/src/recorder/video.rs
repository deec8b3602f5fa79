//! Videos by the system `ffmpeg` as a child process: the encoder probed at start-up (SVT-AV1, else libx264), one
//! encoder thread per camera per episode that pipes raw RGB24 frames into ffmpeg at a constant frame rate.
//!
//! A child process, not libav in-process (ecosystem.md section 2.3): the same encoders LeRobot uses, and a crash or
//! stall of the encoder cannot take the daemon down. Each camera gets its own thread so that decoding MJPEG
//! (`CameraFrame::decode_jpeg`, done here and only here) and writing into the pipe run beside the recorder thread,
//! and three cameras encode in parallel. The thread also samples pixels for the video's statistics.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use hvla_drivers::camera::{CameraFrame, CameraName};

use super::format::{FeatureStats, stats_of};

/// The encoder the probe chose.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VideoEncoder {
    /// The ffmpeg program (`ffmpeg`, or a path).
    pub ffmpeg: PathBuf,
    /// The ffmpeg encoder: `libsvtav1` or `libx264`.
    pub encoder: String,
    /// The codec name LeRobot's `info.json` uses: `av1` or `h264`.
    pub codec: String,
}

/// Finds ffmpeg and its best encoder: `libsvtav1` (LeRobot's default) if present, else `libx264`. `force` picks one
/// of the two by name.
pub fn probe_encoder(ffmpeg: &Path, force: Option<&str>) -> Result<VideoEncoder, String> {
    let out = Command::new(ffmpeg).args(["-hide_banner", "-encoders"]).stdin(Stdio::null()).output().map_err(|e| {
        format!(
            "cannot run {} ({e}): the recorder encodes its videos with the system ffmpeg; install ffmpeg: apt install ffmpeg",
            ffmpeg.display()
        )
    })?;
    if !out.status.success() {
        return Err(format!(
            "{} -encoders failed ({}): reinstall ffmpeg: apt install ffmpeg",
            ffmpeg.display(),
            out.status
        ));
    }
    let listing = String::from_utf8_lossy(&out.stdout);
    let has = |name: &str| listing.lines().any(|l| l.split_whitespace().nth(1) == Some(name));
    let pick = |encoder: &str| VideoEncoder {
        ffmpeg: ffmpeg.to_path_buf(),
        encoder: encoder.to_owned(),
        codec: if encoder == "libsvtav1" { "av1" } else { "h264" }.to_owned(),
    };
    match force {
        Some(name @ ("libsvtav1" | "libx264")) if has(name) => Ok(pick(name)),
        Some(name @ ("libsvtav1" | "libx264")) => {
            Err(format!("{} has no {name} encoder: install a full ffmpeg (apt install ffmpeg)", ffmpeg.display()))
        }
        Some(other) => Err(format!("video encoder {other:?} is not allowed: expected libsvtav1 or libx264")),
        None if has("libsvtav1") => Ok(pick("libsvtav1")),
        None if has("libx264") => Ok(pick("libx264")),
        None => Err(format!(
            "{} has neither libsvtav1 nor libx264: install Debian's ffmpeg (apt install ffmpeg)",
            ffmpeg.display()
        )),
    }
}

/// What the recorder thread sends an encoder thread, one per grid slot.
#[derive(Debug)]
pub enum EncodeMsg {
    Frame(Box<CameraFrame>),
    /// The previous frame again (a duplicated slot).
    Repeat,
}

/// A finished video (still under its temp name).
#[derive(Debug)]
pub struct EncodedVideo {
    pub path: PathBuf,
    pub frames: u64,
    pub width_px: u32,
    pub height_px: u32,
    /// Per-channel statistics of sampled pixels, values in [0, 1].
    pub stats: FeatureStats,
}

/// One camera's encoder for one episode.
#[derive(Debug)]
pub struct EncoderJob {
    tx: Option<SyncSender<EncodeMsg>>,
    thread: Option<JoinHandle<Result<EncodedVideo, String>>>,
}

impl EncoderJob {
    /// Starts the thread; ffmpeg itself starts with the first frame (its size is the video's).
    pub fn start(encoder: &VideoEncoder, camera: CameraName, fps: u32, path: PathBuf) -> Result<EncoderJob, String> {
        // About 2 s of frames may queue before the recorder thread waits on the encoder.
        let (tx, rx) = sync_channel(2 * fps as usize);
        let encoder = encoder.clone();
        let thread = std::thread::Builder::new()
            .name(format!("rec-{}", camera.as_str()))
            .spawn(move || encode(&encoder, camera, fps, &path, rx))
            .map_err(|e| format!("cannot start the {camera} encoder thread: {e}"))?;
        Ok(EncoderJob { tx: Some(tx), thread: Some(thread) })
    }

    /// Sends one slot; false if the encoder has stopped (its error comes from [`EncoderJob::finish`]).
    pub fn send(&self, msg: EncodeMsg) -> bool {
        self.tx.as_ref().is_some_and(|tx| tx.send(msg).is_ok())
    }

    /// Ends the stream and waits for ffmpeg to write the file.
    pub fn finish(mut self) -> Result<EncodedVideo, String> {
        self.tx.take();
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err("the encoder thread panicked".into()),
            None => Err("the encoder was already finished".into()),
        }
    }
}

impl Drop for EncoderJob {
    fn drop(&mut self) {
        // A discarded episode: close the pipe and let ffmpeg end; the caller deletes the file.
        self.tx.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn ffmpeg_args(encoder: &VideoEncoder, width_px: u32, height_px: u32, fps: u32, path: &Path) -> Vec<String> {
    let mut a: Vec<String> =
        ["-hide_banner", "-loglevel", "error", "-nostdin", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
    a.extend([
        "-s".into(),
        format!("{width_px}x{height_px}"),
        "-framerate".into(),
        fps.to_string(),
        "-i".into(),
        "-".into(),
    ]);
    a.extend(["-c:v".into(), encoder.encoder.clone()]);
    // LeRobot's settings: GOP 2 for random access; SVT-AV1 CRF 30 preset 12.
    if encoder.encoder == "libsvtav1" {
        a.extend(["-g", "2", "-crf", "30", "-preset", "12"].map(String::from));
    } else {
        a.extend(["-g", "2", "-crf", "23", "-preset", "veryfast"].map(String::from));
    }
    a.extend(["-pix_fmt", "yuv420p", "-r"].map(String::from));
    a.push(fps.to_string());
    a.extend(["-f", "mp4"].map(String::from));
    a.push(path.display().to_string());
    a
}

/// Pixels sampled per frame for the statistics, and every how many frames.
const SAMPLES_PER_FRAME: usize = 256;
const SAMPLE_EVERY_FRAMES: u64 = 5;

fn encode(
    encoder: &VideoEncoder,
    camera: CameraName,
    fps: u32,
    path: &Path,
    rx: Receiver<EncodeMsg>,
) -> Result<EncodedVideo, String> {
    // The newest frame: ffmpeg is fed from it (a repeat feeds it again).
    let mut last: Option<Box<CameraFrame>> = None;
    let mut child: Option<std::process::Child> = None;
    let mut frames = 0u64;
    let mut samples: Vec<[f64; 3]> = Vec::new();
    let mut failure: Option<String> = None;
    for msg in rx {
        if failure.is_some() {
            continue; // drain so the sender never blocks on a dead encoder
        }
        if let EncodeMsg::Frame(mut frame) = msg {
            if let Err(e) = frame.decode_jpeg() {
                // A broken JPEG: the slot keeps the previous frame's pixels (if any) rather than ending the video.
                tracing::warn!(camera = camera.as_str(), "a frame did not decode ({e}); repeating the previous one");
            } else if let Some(prev) = &last
                && (prev.width_px, prev.height_px) != (frame.width_px, frame.height_px)
            {
                failure = Some(format!(
                    "{camera} changed size from {}x{} to {}x{} within the episode; a video has one size: fix the \
                     camera's configured size",
                    prev.width_px, prev.height_px, frame.width_px, frame.height_px
                ));
                continue;
            } else {
                last = Some(frame);
            }
        }
        let Some(frame) = &last else {
            failure = Some(format!("{camera}: the first frame of the episode did not decode"));
            continue;
        };
        if child.is_none() {
            let args = ffmpeg_args(encoder, frame.width_px, frame.height_px, fps, path);
            match Command::new(&encoder.ffmpeg)
                .args(&args)
                .stdin(Stdio::piped())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
            {
                Ok(c) => child = Some(c),
                Err(e) => {
                    failure = Some(format!(
                        "cannot start {} ({e}): install ffmpeg: apt install ffmpeg",
                        encoder.ffmpeg.display()
                    ));
                    continue;
                }
            }
        }
        let Some(stdin) = child.as_mut().and_then(|c| c.stdin.as_mut()) else {
            failure = Some("ffmpeg has no stdin".into());
            continue;
        };
        if let Err(e) = stdin.write_all(&frame.rgb) {
            failure = Some(format!("ffmpeg stopped taking frames ({e})"));
            continue;
        }
        if frames.is_multiple_of(SAMPLE_EVERY_FRAMES) {
            let px = (frame.width_px as usize * frame.height_px as usize).max(1);
            let step = (px / SAMPLES_PER_FRAME).max(1);
            for p in (0..px).step_by(step) {
                if let Some(c) = frame.rgb.get(p * 3..p * 3 + 3) {
                    samples.push([f64::from(c[0]) / 255.0, f64::from(c[1]) / 255.0, f64::from(c[2]) / 255.0]);
                }
            }
        }
        frames += 1;
    }
    let (width_px, height_px) = last.as_ref().map_or((0, 0), |f| (f.width_px, f.height_px));
    let Some(mut child) = child else {
        return Err(failure.unwrap_or_else(|| format!("{camera}: no frame to encode")));
    };
    drop(child.stdin.take());
    let out = child.wait_with_output().map_err(|e| format!("waiting for ffmpeg: {e}"))?;
    if let Some(f) = failure {
        return Err(f);
    }
    if !out.status.success() {
        return Err(format!(
            "ffmpeg failed for {camera} ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let stats = stats_of(samples.len(), 3, |i, d| samples[i][d]);
    Ok(EncodedVideo { path: path.to_path_buf(), frames, width_px, height_px, stats })
}

/// What ffprobe says about an mp4's first video stream.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbedVideo {
    pub codec: String,
    pub width_px: u32,
    pub height_px: u32,
    /// Decoded frames (`-count_frames`).
    pub frames: u64,
    /// Packet presentation times in seconds, ascending.
    pub pts_s: Vec<f64>,
}

/// Probes a video with `ffprobe` (a child process): codec, size, counted frames and packet times.
pub fn probe_video(ffprobe: &Path, path: &Path) -> Result<ProbedVideo, String> {
    let run = |args: &[&str]| -> Result<String, String> {
        let out = Command::new(ffprobe).args(args).arg(path).stdin(Stdio::null()).output().map_err(|e| {
            format!("cannot run {} ({e}): install ffmpeg (it brings ffprobe): apt install ffmpeg", ffprobe.display())
        })?;
        if !out.status.success() {
            return Err(format!(
                "ffprobe cannot read {}: {}",
                path.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    };
    let info = run(&[
        "-v",
        "error",
        "-select_streams",
        "v:0",
        "-count_frames",
        "-show_entries",
        "stream=codec_name,width,height,nb_read_frames",
        "-of",
        "default=noprint_wrappers=1",
    ])?;
    let field =
        |name: &str| info.lines().find_map(|l| l.strip_prefix(name)?.strip_prefix('=')).unwrap_or("").trim().to_owned();
    let num =
        |name: &str| field(name).parse::<u64>().map_err(|_| format!("{}: ffprobe gave no {name}", path.display()));
    let pts = run(&["-v", "error", "-select_streams", "v:0", "-show_entries", "packet=pts_time", "-of", "csv=p=0"])?;
    let mut pts_s: Vec<f64> = pts.lines().filter_map(|l| l.trim().trim_end_matches(',').parse().ok()).collect();
    pts_s.sort_by(f64::total_cmp);
    Ok(ProbedVideo {
        codec: field("codec_name"),
        width_px: u32::try_from(num("width")?).unwrap_or(0),
        height_px: u32::try_from(num("height")?).unwrap_or(0),
        frames: num("nb_read_frames")?,
        pts_s,
    })
}
