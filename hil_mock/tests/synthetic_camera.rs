//! The synthetic cameras: pixel-identical frames for the same poses, gripper markers where FK puts them, frame timing on the simulated clock, and dead cameras as errors.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use hvla_drivers::camera::{Camera, CameraError, CameraFrame, CameraName};
use hvla_drivers::time::{Clock, MonoTime, SimClock};
use hvla_hil_mock::camera::{
    ArmPoseSource, ArmPoses, CameraMount, SceneRenderer, SyntheticCamera, SyntheticSceneConfig, fnv1a64,
};
use hvla_safety::kinematics::{ArmModel, KinematicsConfig, LinkId, ZeroVariant, bundled_urdf_path};
use nalgebra::Point3;

/// Poses that move every joint and both grippers; each keeps both markers in `cam_high`'s view,
/// unoccluded (checked below by the marker's pixel area; found by a seeded scan of random poses).
const POSES: [ArmPoses; 4] = [
    ArmPoses { q_rad: [[0.2, 1.2, -1.0, 0.0, 0.6, 0.0], [-0.25, 1.0, -0.9, 0.3, 0.5, 0.4]], stroke_m: [0.04, 0.02] },
    ArmPoses {
        q_rad: [[0.296, 0.752, -0.655, -0.203, -0.189, -1.274], [-0.377, 1.156, -0.685, -0.292, -0.198, 0.819]],
        stroke_m: [0.041, 0.03],
    },
    ArmPoses {
        q_rad: [[-0.068, 1.458, -1.746, -0.655, 0.425, -0.931], [0.339, 0.731, -0.503, -0.661, 0.448, 1.372]],
        stroke_m: [0.006, 0.026],
    },
    ArmPoses {
        q_rad: [[0.378, 1.694, -0.525, 0.673, 0.573, 1.18], [-0.687, 1.798, -1.129, 0.62, 0.54, 1.474]],
        stroke_m: [0.001, 0.07],
    },
];

fn render_all(renderer: &mut SceneRenderer, poses: &[ArmPoses]) -> Vec<u64> {
    let mut frame = CameraFrame::new(CameraName::High);
    let mut hashes = Vec::new();
    for p in poses {
        for camera in CameraName::ALL {
            renderer.render(camera, p, &mut frame);
            hashes.push(fnv1a64(&frame.rgb));
        }
    }
    hashes
}

#[test]
fn frames_are_pixel_identical_for_the_same_poses() {
    let mut a = SceneRenderer::new(SyntheticSceneConfig::default()).unwrap();
    let first = render_all(&mut a, &POSES);
    // The same renderer again (no state carried between frames), a fresh one on another thread,
    // and the poses in reverse order.
    assert_eq!(render_all(&mut a, &POSES), first);
    let other = std::thread::spawn(|| {
        let mut b = SceneRenderer::new(SyntheticSceneConfig::default()).unwrap();
        render_all(&mut b, &POSES)
    })
    .join()
    .unwrap();
    assert_eq!(other, first);
    let reversed: Vec<ArmPoses> = POSES.iter().rev().copied().collect();
    let mut back = render_all(&mut a, &reversed);
    back.reverse();
    let mut expect = first.clone();
    // Reversing pose order reverses the per-pose groups; compare pose by pose.
    for (i, chunk) in expect.chunks_mut(3).enumerate() {
        let mut got = back[i * 3..i * 3 + 3].to_vec();
        got.reverse();
        assert_eq!(got, chunk.to_vec(), "pose {i}");
    }
    // Different poses give different pictures in every view.
    for c in 0..3 {
        assert_ne!(first[c], first[3 + c], "camera {c}");
    }
}

/// Pixels of one marker colour: a hue nothing else in the scene has (shading only scales it).
fn marker_pixels(frame: &CameraFrame, arm: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for v in 0..frame.height_px {
        for u in 0..frame.width_px {
            let [r, g, b] = frame.pixel(u, v).unwrap();
            let (r, g, b) = (r as i32, g as i32, b as i32);
            let is = match arm {
                0 => r > 60 && b > 60 && g < 20 && (r - b).abs() < 8,
                _ => g > 60 && b > 60 && r < 20 && (g - b).abs() < 8,
            };
            if is {
                out.push((u as f64, v as f64));
            }
        }
    }
    out
}

#[test]
fn gripper_markers_project_where_fk_says_they_are() {
    let config = SyntheticSceneConfig::default();
    let CameraMount::World { cam_T_world } = config.views[CameraName::High.index()].mount else {
        panic!("cam_high is fixed in the default scene");
    };
    let intr = config.views[CameraName::High.index()].intrinsics;
    // FK straight from the arm model and the config's numbers, not through the renderer.
    let model =
        ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default()).unwrap();
    let mut renderer = SceneRenderer::new(config.clone()).unwrap();
    let mut frame = CameraFrame::new(CameraName::High);
    for (k, poses) in POSES.iter().enumerate() {
        renderer.render(CameraName::High, poses, &mut frame);
        for arm in 0..2 {
            let frames = model.frames(&poses.q_rad[arm], &config.world_T_base[arm]);
            let marker_world = frames.world_T(LinkId::Link6) * Point3::from(config.marker_link6_m);
            let marker_cam = cam_T_world * marker_world;
            let [u, v] = intr.project(&marker_cam).unwrap();
            let pixels = marker_pixels(&frame, arm);
            let n = pixels.len() as f64;
            // A sphere's image is (nearly) a disc of radius f·r/z: all of it must be visible.
            let r_px = intr.fx_px * config.marker_radius_m / marker_cam.z;
            let area = std::f64::consts::PI * r_px * r_px;
            let (cu, cv) = pixels.iter().fold((0.0, 0.0), |(a, b), (u, v)| (a + u / n, b + v / n));
            eprintln!(
                "pose {k} arm {arm}: {n} px (disc {area:.0}), centroid ({cu:.2}, {cv:.2}) vs FK ({u:.2}, {v:.2})"
            );
            assert!(n > 0.85 * area && n < 1.15 * area, "pose {k} arm {arm}: {n} marker pixels, a disc has {area:.0}");
            let err = ((cu - u).powi(2) + (cv - v).powi(2)).sqrt();
            assert!(
                err < 1.0,
                "pose {k} arm {arm}: marker centroid ({cu:.2}, {cv:.2}) is {err:.2} px from FK ({u:.2}, {v:.2})"
            );
        }
    }
}

#[test]
fn a_synthetic_camera_delivers_frames_on_the_simulated_clock() {
    let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
    let source: Arc<dyn ArmPoseSource> = Arc::new(POSES[0]);
    let mut cam =
        SyntheticCamera::new(CameraName::LeftWrist, SyntheticSceneConfig::default(), source, clock.clone()).unwrap();
    assert_eq!(cam.name(), CameraName::LeftWrist);
    assert_eq!(cam.resolution(), (640, 480));
    let mut frame = CameraFrame::new(CameraName::High);
    // Upper bounds only: a due frame comes at once, long before these timeouts.
    cam.next_frame(&mut frame, Duration::from_secs(10)).unwrap();
    assert_eq!((frame.camera, frame.sequence, frame.stamp), (CameraName::LeftWrist, 0, clock.now()));
    assert!(frame.is_consistent() && frame.width_px == 640);
    let first_hash = fnv1a64(&frame.rgb);
    let buffer = frame.rgb.as_ptr();
    // The next frame is due 1/30 s later; before that the camera has nothing.
    let e = cam.next_frame(&mut frame, Duration::from_millis(5)).unwrap_err();
    assert!(matches!(e, CameraError::Timeout { camera: CameraName::LeftWrist, .. }), "{e}");
    clock.advance(Duration::from_millis(34));
    cam.next_frame(&mut frame, Duration::from_secs(10)).unwrap();
    assert_eq!(frame.sequence, 1);
    assert_eq!(frame.rgb.as_ptr(), buffer, "the pixel buffer is reused");
    assert_eq!(fnv1a64(&frame.rgb), first_hash, "same poses, same picture");

    // The camera_stop fault: nothing comes, however long the clock runs.
    cam.stop_handle().store(true, Ordering::Release);
    clock.advance(Duration::from_secs(1));
    let e = cam.next_frame(&mut frame, Duration::from_millis(5)).unwrap_err();
    assert!(e.to_string().contains("cam_left_wrist: no frame within 0.005 s"), "{e}");
    cam.stop_handle().store(false, Ordering::Release);
    cam.next_frame(&mut frame, Duration::from_secs(10)).unwrap();
    assert_eq!(frame.sequence, 2, "no frames counted while stopped");
}

struct DeadWorld;

impl ArmPoseSource for DeadWorld {
    fn arm_poses(&self) -> Result<ArmPoses, String> {
        Err("the simulation ended".into())
    }
}

#[test]
fn a_camera_whose_source_is_gone_reports_it() {
    let clock = SimClock::new(MonoTime::ZERO);
    let mut cam =
        SyntheticCamera::new(CameraName::High, SyntheticSceneConfig::default(), Arc::new(DeadWorld), clock).unwrap();
    let mut frame = CameraFrame::new(CameraName::High);
    let e = cam.next_frame(&mut frame, Duration::from_secs(10)).unwrap_err();
    assert_eq!(e, CameraError::Disconnected { camera: CameraName::High, reason: "the simulation ended".into() });
}

#[test]
fn the_world_is_a_pose_source() {
    use hvla_hil_mock::faults::{ArmName, FaultSchedule};
    use hvla_hil_mock::world::{World, WorldConfig};
    let clock = SimClock::new(MonoTime::ZERO);
    let mut world = World::new(WorldConfig::default(), clock.clone() as Arc<dyn Clock>, FaultSchedule::default());
    world.follower_mut(ArmName::Right).unwrap().q_rad = [0.1, 0.2, -0.3, 0.0, 0.0, 0.0];
    let world = Mutex::new(world);
    let poses = world.arm_poses().unwrap();
    assert_eq!(poses.q_rad, [[0.0; 6], [0.1, 0.2, -0.3, 0.0, 0.0, 0.0]]);
    assert_eq!(poses.stroke_m, [0.0; 2]);
}
