//! Opening the three cameras for `hvla run` and `hvla teleop`: hil_mock's renderer of the simulated workcell on in-process buses, UVC cameras through V4L2 (`[cameras] backend = "v4l2"`, feature `camera-v4l`) on real ones.

use std::sync::{Arc, Mutex};

use hvla_drivers::camera::{Camera, CameraName};
use hvla_drivers::time::Clock;
use hvla_hil_mock::camera::{SyntheticCamera, SyntheticSceneConfig};
use hvla_hil_mock::world::World;

use crate::config::{CameraBackend, Config};

/// Opens `camera` as the config says, rendering at `fps` when synthetic (`world`: the in-process world the
/// renderer reads the arms from).
pub fn open_camera(
    config: &Config,
    camera: CameraName,
    world: Option<&Arc<Mutex<World>>>,
    clock: Arc<dyn Clock>,
    fps: f64,
) -> Result<Box<dyn Camera>, String> {
    match (config.cameras.backend, world) {
        (CameraBackend::Synthetic, Some(world)) => {
            let mut scene = SyntheticSceneConfig { fps, ..SyntheticSceneConfig::default() };
            scene.world_T_base = config.workcell().world_T_base;
            // `[cameras]` width/height scale the simulated views (same field of view): a small machine records
            // 3 × 160×120 where 3 × 640×480 would take a core.
            for view in &mut scene.views {
                let i = &mut view.intrinsics;
                let (sx, sy) = (
                    f64::from(config.cameras.width_px) / f64::from(i.width_px),
                    f64::from(config.cameras.height_px) / f64::from(i.height_px),
                );
                (i.fx_px, i.cx_px, i.fy_px, i.cy_px) = (i.fx_px * sx, i.cx_px * sx, i.fy_px * sy, i.cy_px * sy);
                (i.width_px, i.height_px) = (config.cameras.width_px, config.cameras.height_px);
            }
            let cam = SyntheticCamera::new(camera, scene, world.clone(), clock).map_err(|e| e.to_string())?;
            Ok(Box::new(cam))
        }
        (CameraBackend::Synthetic, None) => Err(format!(
            "{}: the synthetic camera renders the in-process simulated arms only; on real buses set [cameras] \
             backend = \"v4l2\" and each camera's device (serial:…, port:… or a /dev/v4l path)",
            camera.as_str()
        )),
        (CameraBackend::V4l2, _) => open_v4l(config, camera),
    }
}

#[cfg(feature = "camera-v4l")]
fn open_v4l(config: &Config, camera: CameraName) -> Result<Box<dyn Camera>, String> {
    use hvla_drivers::camera::format::FormatRequest;
    use hvla_drivers::camera::select::DeviceSelector;
    use hvla_drivers::camera::v4l::{V4lCamera, V4lConfig};
    let c = &config.cameras;
    let device = c.device(camera).ok_or_else(|| {
        format!(
            "[cameras] {} is not set: give its device (`hvla`'s v4l_probe example lists them: serial:…, port:…)",
            camera.as_str()
        )
    })?;
    let selector = DeviceSelector::parse(device).map_err(|e| format!("[cameras] {}: {e}", camera.as_str()))?;
    let mut v = V4lConfig::new(camera, selector);
    v.format = FormatRequest {
        width_px: c.width_px,
        height_px: c.height_px,
        fps: c.fps,
        min_fps: c.fps,
        ..FormatRequest::default()
    };
    v.controls.lock_after_frames = c.lock_after_frames;
    Ok(Box::new(V4lCamera::open(v).map_err(|e| e.to_string())?))
}

#[cfg(not(feature = "camera-v4l"))]
fn open_v4l(_config: &Config, camera: CameraName) -> Result<Box<dyn Camera>, String> {
    Err(format!(
        "{}: [cameras] backend = \"v4l2\" needs an hvla built with V4L2 support: `cargo build --release -p \
         hvla-daemon --features camera-v4l` (Debian: apt install libclang-dev first)",
        camera.as_str()
    ))
}
