//! Decoding a recorded mp4 back to RGB8 frames with the system `ffmpeg` as a child process (the same reason as the
//! encoder in `recorder/video.rs`: LeRobot's codecs, and no libav linked into the daemon). Frames stream one at a
//! time from ffmpeg's stdout, so a long episode never sits in memory whole.

use std::io::Read;
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};

use crate::recorder::video::probe_video;

/// One video's frames, read in order.
#[derive(Debug)]
pub struct FrameReader {
    child: Child,
    stdout: ChildStdout,
    pub width_px: u32,
    pub height_px: u32,
    /// Frames in the file (ffprobe's count).
    pub frames: u64,
    read: u64,
}

impl FrameReader {
    /// Starts ffmpeg on `video`; its size and frame count come from ffprobe first.
    pub fn open(ffmpeg: &Path, ffprobe: &Path, video: &Path) -> Result<FrameReader, String> {
        let probe = probe_video(ffprobe, video)?;
        if probe.width_px == 0 || probe.height_px == 0 {
            return Err(format!("{}: ffprobe found no frame size", video.display()));
        }
        let mut child = Command::new(ffmpeg)
            .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-i"])
            .arg(video)
            // Every decoded frame once, as it is in the file (no frame-rate conversion), as RGB24.
            .args(["-fps_mode", "passthrough", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("cannot run {} ({e}): install ffmpeg: apt install ffmpeg", ffmpeg.display()))?;
        let stdout = child.stdout.take().ok_or("ffmpeg has no stdout")?;
        Ok(FrameReader {
            child,
            stdout,
            width_px: probe.width_px,
            height_px: probe.height_px,
            frames: probe.frames,
            read: 0,
        })
    }

    /// Bytes of one RGB8 frame.
    pub fn frame_len(&self) -> usize {
        self.width_px as usize * self.height_px as usize * 3
    }

    /// Reads the next frame into `rgb` (resized to one frame); false at the end of the video.
    pub fn next_frame(&mut self, rgb: &mut Vec<u8>) -> Result<bool, String> {
        rgb.resize(self.frame_len(), 0);
        let mut filled = 0;
        while filled < rgb.len() {
            match self.stdout.read(&mut rgb[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(format!("reading ffmpeg's frames: {e}")),
            }
        }
        if filled == 0 {
            return Ok(false);
        }
        if filled < rgb.len() {
            return Err(format!("ffmpeg ended inside frame {} ({filled} of {} bytes)", self.read, rgb.len()));
        }
        self.read += 1;
        Ok(true)
    }
}

impl Drop for FrameReader {
    fn drop(&mut self) {
        // Stopped early (an error, or all frames wanted were read): ffmpeg is ours to end, not to leave running.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
