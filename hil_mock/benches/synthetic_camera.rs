//! Frame rate of the synthetic cameras: the three 640×480 views rendered one after another on one core (a bench binary, not a test).
//!
//! Run: `cargo bench -p hvla-hil-mock --bench synthetic_camera`. `HVLA_BENCH_SECONDS` changes the
//! 3 s of measurement; `HVLA_CAMERA_DUMP_DIR=DIR` also writes the three views at the reference
//! pose as binary PPM files (to look at them). The arms move through a fixed cycle of poses so
//! every frame differs; the frame hashes at the reference pose are printed (they must not change
//! between runs on one machine).

use std::time::Instant;

use hvla_drivers::camera::{CameraFrame, CameraName};
use hvla_hil_mock::camera::{ArmPoses, SceneRenderer, SyntheticSceneConfig, fnv1a64};

/// A reaching pose for both arms, gripper half open.
const REFERENCE: ArmPoses =
    ArmPoses { q_rad: [[0.2, 1.2, -1.0, 0.0, 0.6, 0.0], [-0.25, 1.0, -0.9, 0.3, 0.5, 0.4]], stroke_m: [0.04, 0.02] };

fn poses_at(k: usize) -> ArmPoses {
    let s = (k as f64 * 0.05).sin();
    let mut p = REFERENCE;
    for arm in 0..2 {
        p.q_rad[arm][0] += 0.3 * s;
        p.q_rad[arm][1] += 0.2 * s;
        p.q_rad[arm][2] -= 0.2 * s;
        p.q_rad[arm][4] += 0.3 * s;
    }
    p.stroke_m = [0.035 + 0.03 * s, 0.035 - 0.03 * s];
    p
}

fn write_ppm(path: &std::path::Path, frame: &CameraFrame) -> std::io::Result<()> {
    let mut bytes = format!("P6\n{} {}\n255\n", frame.width_px, frame.height_px).into_bytes();
    bytes.extend_from_slice(&frame.rgb);
    std::fs::write(path, bytes)
}

fn main() {
    let seconds: f64 = std::env::var("HVLA_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let mut renderer = SceneRenderer::new(SyntheticSceneConfig::default()).expect("default scene");
    let mut frames = CameraName::ALL.map(CameraFrame::new);

    for (camera, frame) in CameraName::ALL.into_iter().zip(frames.iter_mut()) {
        renderer.render(camera, &REFERENCE, frame);
        println!("{camera}: {}×{} px, fnv1a64 {:016x}", frame.width_px, frame.height_px, fnv1a64(&frame.rgb));
    }
    if let Ok(dir) = std::env::var("HVLA_CAMERA_DUMP_DIR") {
        for frame in &frames {
            let path = std::path::Path::new(&dir).join(format!("{}.ppm", frame.camera));
            write_ppm(&path, frame).expect("write the PPM");
            println!("wrote {}", path.display());
        }
    }

    // Warm-up: the buffers reach their size.
    for k in 0..5 {
        for (camera, frame) in CameraName::ALL.into_iter().zip(frames.iter_mut()) {
            renderer.render(camera, &poses_at(k), frame);
        }
    }
    let mut per_view_s = [0.0f64; 3];
    let mut worst_set_s = 0.0f64;
    let mut sets = 0usize;
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        let poses = poses_at(sets);
        let set_start = Instant::now();
        for (camera, frame) in CameraName::ALL.into_iter().zip(frames.iter_mut()) {
            let t0 = Instant::now();
            renderer.render(camera, &poses, frame);
            per_view_s[camera.index()] += t0.elapsed().as_secs_f64();
        }
        worst_set_s = worst_set_s.max(set_start.elapsed().as_secs_f64());
        sets += 1;
    }
    let elapsed = start.elapsed().as_secs_f64();
    println!(
        "synthetic_camera: {sets} sets of three 640×480 views in {elapsed:.2} s on one thread: {:.1} sets/s \
         (target ≥ 30), mean {:.2} ms per set, slowest {:.2} ms",
        sets as f64 / elapsed,
        elapsed / sets as f64 * 1e3,
        worst_set_s * 1e3
    );
    for camera in CameraName::ALL {
        println!("  {camera}: mean {:.2} ms per frame", per_view_s[camera.index()] / sets as f64 * 1e3);
    }
}
