//! `hvla dataset project DIR --episode N --out PNG_DIR [--config CONFIG]`: the key-action targets and the TCP trail
//! drawn on the third-person (`cam_high`) frames of one episode, one PNG per frame: a visual check that labels,
//! calibration and video agree.
//!
//! Everything drawn is computed here from the joint columns with FK and CONFIG's calibration
//! (`cam_T_world · world_T_base · base_T_ee(q)`, then the pinhole with CONFIG's `cam_high` intrinsics), not read from
//! the stored `u` columns, so a stale calibration in the dataset shows as marks beside the grippers; the command says
//! when the stored labels disagree with CONFIG's (run `hvla dataset label`). Per arm (left orange, right green): the
//! TCP trail of frames 0..=k as a line, the current TCP as a small cross, and the key-action target `u_τ(k)` as a
//! ring with a cross and a line from the TCP to it.

use std::path::{Path, PathBuf};

use hvla_drivers::camera::CameraName;
use hvla_policy::labels::label_episode;
use nalgebra::Point3;

use super::frames::FrameReader;
use super::{Recorded, camera_frame_u, episode_models};
use crate::config::Config;
use crate::recorder::store::write_atomic;

/// Drawing colours, `[left, right]`: neither is a hue the synthetic scene's markers (magenta, cyan) use.
pub const ARM_RGB: [[u8; 3]; 2] = [[255, 140, 0], [60, 230, 60]];
/// The key-action ring's radius, px.
pub const RING_RADIUS_PX: i64 = 9;

/// Where the marks of one frame are, px (`None` behind the camera).
#[derive(Clone, Debug, PartialEq)]
pub struct FrameMarks {
    pub frame_index: usize,
    /// The key-action frame `τ(k)` per arm.
    pub tau: [usize; 2],
    /// The key-action target per arm.
    pub target_px: [Option<[f64; 2]>; 2],
    /// The current TCP per arm.
    pub tcp_px: [Option<[f64; 2]>; 2],
}

/// What `project` wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectSummary {
    pub pngs: Vec<PathBuf>,
    pub marks: Vec<FrameMarks>,
    /// The largest difference between the stored key-action positions and the recomputed ones, m.
    pub stored_label_error_m: f64,
}

/// Options of one run.
#[derive(Clone, Debug)]
pub struct ProjectOptions {
    pub episode: u64,
    pub out: PathBuf,
    /// Every how many frames a PNG is written (1: all).
    pub step: usize,
    pub firmware: Option<String>,
    pub ffmpeg: PathBuf,
    pub ffprobe: PathBuf,
}

/// Projects episode `options.episode` of `root`.
pub fn project_episode(root: &Path, config: &Config, options: &ProjectOptions) -> Result<ProjectSummary, String> {
    let recorded = Recorded::open(root)?;
    let e = options.episode;
    let ep = recorded.episode(e)?;
    if !recorded.cameras.contains(&CameraName::High) {
        return Err(format!("{} has no cam_high video: project draws on the third-person camera", root.display()));
    }
    let (side, _) = recorded.sidecar(e)?;
    let table = recorded.table(e)?;
    let models = episode_models(config, &side, options.firmware.as_deref())?;
    let u = camera_frame_u(&table, config, &models)?;
    let labels = label_episode(&u).map_err(|err| format!("episode {e}: {err}"))?;
    let mut stored_label_error_m = 0.0f64;
    for (k, label) in labels.labels.iter().enumerate() {
        for (arm, key) in [(0usize, "key_action_left"), (1, "key_action_right")] {
            if let Ok(col) = super::f32_column(&table, key, 7) {
                let d = (0..3).map(|i| (f64::from(col[k * 7 + i]) - label[arm * 7 + i]).powi(2)).sum::<f64>().sqrt();
                stored_label_error_m = stored_label_error_m.max(d);
            }
        }
    }

    let video = recorded.video_path(CameraName::High, e);
    let mut reader = FrameReader::open(&options.ffmpeg, &options.ffprobe, &video)?;
    if reader.frames != ep.length {
        return Err(format!(
            "{} has {} frames but episode {e} has {} rows: run hvla dataset check {}",
            video.display(),
            reader.frames,
            ep.length,
            root.display()
        ));
    }
    // The calibration's intrinsics are for its image size; a video recorded at another size scales them.
    let cal = &config.calibration.cam_high;
    let sx = f64::from(reader.width_px) / f64::from(cal.width_px);
    let sy = f64::from(reader.height_px) / f64::from(cal.height_px);
    if (sx - sy).abs() > 1e-3 {
        return Err(format!(
            "{} is {}x{} but the calibration's cam_high is {}x{} (another aspect ratio): calibrate this camera mode",
            video.display(),
            reader.width_px,
            reader.height_px,
            cal.width_px,
            cal.height_px
        ));
    }
    let project = |p: [f64; 3]| -> Option<[f64; 2]> {
        let c = Point3::from(p);
        (c.z > 1e-6).then(|| [(cal.fx_px * c.x / c.z + cal.cx_px) * sx, (cal.fy_px * c.y / c.z + cal.cy_px) * sy])
    };
    let tcp_px: Vec<[Option<[f64; 2]>; 2]> =
        u.iter().map(|v| [project([v[0], v[1], v[2]]), project([v[7], v[8], v[9]])]).collect();

    std::fs::create_dir_all(&options.out)
        .map_err(|err| format!("cannot create {} ({err}); check the path", options.out.display()))?;
    let step = options.step.max(1);
    let (w, h) = (reader.width_px, reader.height_px);
    let mut rgb = Vec::new();
    let mut summary = ProjectSummary { pngs: Vec::new(), marks: Vec::new(), stored_label_error_m };
    for k in 0..u.len() {
        if !reader.next_frame(&mut rgb)? {
            return Err(format!("{} ended at frame {k} of {}", video.display(), u.len()));
        }
        let tau = [labels.tau[0][k], labels.tau[1][k]];
        let marks = FrameMarks { frame_index: k, tau, target_px: [0, 1].map(|a| tcp_px[tau[a]][a]), tcp_px: tcp_px[k] };
        if k % step == 0 {
            let mut canvas = Canvas { rgb: &mut rgb, w: i64::from(w), h: i64::from(h) };
            for arm in 0..2 {
                let c = ARM_RGB[arm];
                for pair in tcp_px[..=k].windows(2) {
                    if let (Some(a), Some(b)) = (pair[0][arm], pair[1][arm]) {
                        canvas.line(a, b, c);
                    }
                }
                if let Some(p) = marks.tcp_px[arm] {
                    canvas.cross(p, 3, c);
                }
                if let Some(t) = marks.target_px[arm] {
                    if let Some(p) = marks.tcp_px[arm] {
                        canvas.line(p, t, [255, 255, 255]);
                    }
                    canvas.ring(t, RING_RADIUS_PX, c);
                    canvas.ring(t, RING_RADIUS_PX + 1, [0, 0, 0]);
                    canvas.cross(t, 4, c);
                }
            }
            let path = options.out.join(format!("episode_{e:06}_frame_{k:06}.png"));
            write_atomic(&path, |f, p| write_png(f, p, w, h, &rgb))?;
            summary.pngs.push(path);
        }
        summary.marks.push(marks);
    }
    Ok(summary)
}

/// An RGB8 image to draw on; pixels outside are clipped.
struct Canvas<'a> {
    rgb: &'a mut [u8],
    w: i64,
    h: i64,
}

impl Canvas<'_> {
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if (0..self.w).contains(&x) && (0..self.h).contains(&y) {
            let i = ((y * self.w + x) * 3) as usize;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A 1-px line, Bresenham between the rounded end points (a point far off-image is clipped per pixel, so the
    /// loop is bounded by the image's diagonal after clamping).
    fn line(&mut self, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
        let lim = 4.0 * (self.w + self.h) as f64;
        let clamp = |v: f64| v.clamp(-lim, lim).round() as i64;
        let (mut x0, mut y0, x1, y1) = (clamp(a[0]), clamp(a[1]), clamp(b[0]), clamp(b[1]));
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        loop {
            self.set(x0, y0, c);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    fn cross(&mut self, p: [f64; 2], half: i64, c: [u8; 3]) {
        let (x, y) = (p[0].round() as i64, p[1].round() as i64);
        for d in -half..=half {
            self.set(x + d, y, c);
            self.set(x, y + d, c);
        }
    }

    fn ring(&mut self, p: [f64; 2], r: i64, c: [u8; 3]) {
        let (x, y) = (p[0].round() as i64, p[1].round() as i64);
        // Enough steps that consecutive points touch at this radius.
        let steps = (8 * r).max(8);
        for i in 0..steps {
            let a = i as f64 / steps as f64 * std::f64::consts::TAU;
            self.set(x + (r as f64 * a.cos()).round() as i64, y + (r as f64 * a.sin()).round() as i64, c);
        }
    }
}

fn write_png(file: &std::fs::File, path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<(), String> {
    let err = |e: png::EncodingError| format!("{}: {e}", path.display());
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(err)?;
    writer.write_image_data(rgb).map_err(err)?;
    writer.finish().map_err(err)
}
