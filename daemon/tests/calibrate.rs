//! `hvla calibrate` end to end: the synthetic `cam_high` renders both arms' gripper markers at ≥ 30 configurations, the markers are found by colour in the images, PnP recovers the camera and the right base within 2 mm / 0.2°; the CLI writes a calibration.toml that keeps its comments and loads back; the click helper answers plain HTTP.

#![allow(non_snake_case)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

use hvla_daemon::calibrate_cmd::annotate::{Session, serve};
use hvla_daemon::calibrate_cmd::{MarkerModel, calibration_hash, parse_correspondences};
use hvla_daemon::config::{Config, DEFAULT_CALIBRATION_TOML, DEFAULT_CONFIG_TOML};
use hvla_drivers::camera::{CameraFrame, CameraName};
use hvla_hil_mock::camera::{ArmPoses, SceneRenderer, SyntheticSceneConfig};
use hvla_policy::pnp::{Correspondence, PinholeIntrinsics, solve_two_arm_pnp};
use hvla_safety::kinematics::{ArmModel, ArmSide, KinematicsConfig, ZeroVariant, bundled_urdf_path};
use nalgebra::{Isometry3, Point3};

fn scratch() -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "hvla-calibrate-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("create a scratch folder");
    dir
}

/// splitmix64: a seeded, portable generator (the test needs only uniform numbers).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The marker's pixel centroid, found by colour alone: the marker colours are saturated magenta (left) and
/// cyan (right), which no other surface has. `None` unless the blob is a whole disc (not cut by an edge of
/// the image or an occluding link): a clipped blob's centroid is not the marker's centre, and a person
/// annotating would skip it too.
fn marker_centroid(frame: &CameraFrame, arm: ArmSide) -> Option<[f64; 2]> {
    let (w, h) = (frame.width_px as usize, frame.height_px as usize);
    let (mut n, mut su, mut sv) = (0usize, 0.0, 0.0);
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
    for v in 0..h {
        for u in 0..w {
            let p = &frame.rgb[(v * w + u) * 3..][..3];
            let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
            let hit = match arm {
                ArmSide::Left => r > 60 && b > 60 && g < 20 && (r - b).abs() < 20,
                ArmSide::Right => g > 60 && b > 60 && r < 20 && (g - b).abs() < 20,
            };
            if hit {
                n += 1;
                su += u as f64;
                sv += v as f64;
                (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
            }
        }
    }
    if n < 30 || u0 == 0 || v0 == 0 || u1 + 1 == w || v1 + 1 == h {
        return None;
    }
    let (bw, bh) = ((u1 - u0 + 1) as f64, (v1 - v0 + 1) as f64);
    let fill = n as f64 / (std::f64::consts::FRAC_PI_4 * bw * bh);
    let centroid = [su / n as f64, sv / n as f64];
    let box_centre = [(u0 + u1) as f64 / 2.0, (v0 + v1) as f64 / 2.0];
    let symmetric = (centroid[0] - box_centre[0]).abs() < 0.5 && (centroid[1] - box_centre[1]).abs() < 0.5;
    ((bw - bh).abs() <= 2.0 && fill > 0.92 && symmetric).then_some(centroid)
}

/// Both arms' correspondences from rendered images, each point by FK in its own base frame, with the line of
/// a correspondences file for each.
struct Rendered {
    sets: [Vec<Correspondence>; 2],
    lines: Vec<String>,
    truth_cam_T_left_base: Isometry3<f64>,
    truth_left_base_T_right_base: Isometry3<f64>,
    scene: SyntheticSceneConfig,
}

fn render_correspondences(configurations: usize) -> Rendered {
    let scene = SyntheticSceneConfig::default();
    let model = ArmModel::from_urdf_file(bundled_urdf_path(), scene.zero_variant, &KinematicsConfig::default())
        .expect("the bundled URDF loads");
    let limits = *model.limits();
    let mut renderer = SceneRenderer::new(scene.clone()).expect("the default scene is valid");
    let mut frame = CameraFrame::new(CameraName::High);
    let mut rng = Rng(2026);
    // Joint ranges that keep the gripper over the table in front of its base (all inside the limits).
    let ranges = [[-0.7, 0.7], [0.3, 1.9], [-2.1, -0.5], [-1.0, 1.0], [-1.0, 1.0], [-1.6, 1.6]];
    let mut sets: [Vec<Correspondence>; 2] = [vec![], vec![]];
    let mut lines = Vec::new();
    let mut attempts = 0;
    while sets.iter().any(|s| s.len() < configurations) {
        attempts += 1;
        assert!(attempts < 2000, "only {} / {} visible markers after {attempts} poses", sets[0].len(), sets[1].len());
        let mut q_rad = [[0.0; 6]; 2];
        for q in &mut q_rad {
            for j in 0..6 {
                let [lo, hi] = ranges[j];
                q[j] = (lo + (hi - lo) * rng.uniform()).clamp(limits.lower_rad[j], limits.upper_rad[j]);
            }
        }
        let poses = ArmPoses { q_rad, stroke_m: [0.0; 2] };
        // Above the table: a marker below it is drawn (the table is a surface, not a solid) but unreachable.
        if ArmSide::BOTH.iter().any(|&arm| renderer.marker_world(arm, &poses).z < 0.05) {
            continue;
        }
        renderer.render(CameraName::High, &poses, &mut frame);
        for arm in ArmSide::BOTH {
            let Some(pixel_px) = marker_centroid(&frame, arm) else { continue };
            if sets[arm.index()].len() >= configurations {
                continue;
            }
            let q = q_rad[arm.index()];
            let point_m = model.base_T_flange(&q) * Point3::from(scene.marker_link6_m);
            sets[arm.index()].push(Correspondence { point_m, pixel_px });
            let name = if arm == ArmSide::Left { "left" } else { "right" };
            lines.push(format!(
                r#"{{"arm": "{name}", "u_px": {}, "v_px": {}, "q_rad": {:?}, "image": "pose_{attempts:04}.png"}}"#,
                pixel_px[0], pixel_px[1], q
            ));
        }
    }
    let hvla_hil_mock::camera::CameraMount::World { cam_T_world } = scene.views[CameraName::High.index()].mount else {
        panic!("cam_high is fixed in the world");
    };
    let [world_T_left, world_T_right] = scene.world_T_base;
    Rendered {
        sets,
        lines,
        truth_cam_T_left_base: cam_T_world * world_T_left,
        truth_left_base_T_right_base: world_T_left.inverse() * world_T_right,
        scene,
    }
}

fn pose_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let dt = (estimate.translation.vector - truth.translation.vector).norm();
    (dt, (estimate.rotation * truth.rotation.inverse()).angle())
}

fn spread_m(points: &[Correspondence]) -> [f64; 3] {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for c in points {
        for k in 0..3 {
            lo[k] = lo[k].min(c.point_m[k]);
            hi[k] = hi[k].max(c.point_m[k]);
        }
    }
    [0, 1, 2].map(|k| hi[k] - lo[k])
}

#[test]
fn markers_found_in_rendered_images_give_the_camera_and_the_right_base_within_2_mm_and_0_2_deg() {
    let r = render_correspondences(40);
    for (arm, set) in ["left", "right"].iter().zip(&r.sets) {
        let s = spread_m(set);
        println!("{arm}: {} points spanning {:.3} / {:.3} / {:.3} m (base x / y / z)", set.len(), s[0], s[1], s[2]);
        assert!(s.iter().all(|&d| d >= 0.3), "{arm} arm's points span only {s:?} m");
    }
    let i = r.scene.views[CameraName::High.index()].intrinsics;
    let intrinsics = PinholeIntrinsics::new(i.fx_px, i.fy_px, i.cx_px, i.cy_px);
    let s = solve_two_arm_pnp(&r.sets[0], &r.sets[1], &intrinsics).expect("PnP solves");
    let (ct, cr) = pose_error(&s.cam_T_world, &r.truth_cam_T_left_base);
    let (rt, rr) = pose_error(&s.left_base_T_right_base, &r.truth_left_base_T_right_base);
    println!(
        "rendered 640×480, f = 500 px: RMS {:.3} / {:.3} px (max {:.3} / {:.3}); cam_T_world off by {:.3} mm / \
         {:.4}°, left_base_T_right_base off by {:.3} mm / {:.4}°",
        s.residuals[0].rms_px,
        s.residuals[1].rms_px,
        s.residuals[0].max_px,
        s.residuals[1].max_px,
        ct * 1e3,
        cr.to_degrees(),
        rt * 1e3,
        rr.to_degrees()
    );
    assert!(ct < 2e-3 && cr.to_degrees() < 0.2, "cam_T_world off by {ct} m, {}°", cr.to_degrees());
    assert!(rt < 2e-3 && rr.to_degrees() < 0.2, "right base off by {rt} m, {}°", rr.to_degrees());
}

fn hvla(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hvla")).arg("calibrate").args(args).output().expect("run hvla calibrate")
}

/// A config folder: the default config and a calibration whose camera and right base are wrong.
fn config_dir() -> (PathBuf, PathBuf) {
    let dir = scratch();
    std::fs::write(dir.join("hvla.toml"), DEFAULT_CONFIG_TOML).unwrap();
    let wrong = DEFAULT_CALIBRATION_TOML
        .replace("translation_m = [0.0, 0.24151675120601052, 1.0020826607056397]", "translation_m = [0.05, 0.2, 1.1]")
        .replace("translation_m = [0.0, -0.3, 0.0]", "translation_m = [0.02, -0.33, 0.01]");
    assert_ne!(wrong, DEFAULT_CALIBRATION_TOML, "the shipped calibration changed: update this test's edits");
    std::fs::write(dir.join("calibration.toml"), wrong).unwrap();
    (dir.join("hvla.toml"), dir.join("calibration.toml"))
}

#[test]
fn the_cli_writes_a_calibration_that_keeps_its_comments_and_loads_back() {
    let r = render_correspondences(30);
    let (config_path, cal_path) = config_dir();
    let corr = config_path.with_file_name("correspondences.jsonl");
    std::fs::write(&corr, format!("# rendered by daemon/tests/calibrate.rs\n{}\n", r.lines.join("\n"))).unwrap();
    let marker = r.scene.marker_link6_m.map(|v| v.to_string()).join(",");
    let args = [config_path.to_str().unwrap(), corr.to_str().unwrap(), "--marker-flange-m", marker.as_str()];

    // --dry-run prints and writes nothing.
    let before = std::fs::read_to_string(&cal_path).unwrap();
    let out = hvla(&[&args[..], &["--dry-run"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(std::fs::read_to_string(&cal_path).unwrap(), before);

    let out = hvla(&args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "stdout:\n{stdout}\nstderr:\n{}", String::from_utf8_lossy(&out.stderr));
    println!("{stdout}");
    assert!(stdout.contains("left arm: 30 points, RMS") && stdout.contains("right arm: 30 points, RMS"), "{stdout}");
    assert!(stdout.contains("pose_"), "per-point lines name their image: {stdout}");

    let written = std::fs::read_to_string(&cal_path).unwrap();
    for comment in
        ["# The left arm (as seen from behind the robot) at world y = +0.3 m.", "# hil_mock's synthetic 640×480"]
    {
        assert!(written.contains(comment), "lost the comment {comment:?}:\n{written}");
    }
    assert!(written.contains("fx_px = 500.0"), "other keys kept:\n{written}");
    let loaded = Config::load(&config_path).expect("the written calibration loads");
    // The left base (the world's definition) is kept; the camera and the right base are recovered.
    assert_eq!(loaded.world_T_base(ArmSide::Left), r.scene.world_T_base[0]);
    let (ct, cr) = pose_error(&loaded.cam_T_world(), &(r.truth_cam_T_left_base * r.scene.world_T_base[0].inverse()));
    let (rt, rr) = pose_error(&loaded.world_T_base(ArmSide::Right), &r.scene.world_T_base[1]);
    println!(
        "after hvla calibrate: cam_T_world off by {:.3} mm / {:.4}°, right base by {:.3} mm / {:.4}°",
        ct * 1e3,
        cr.to_degrees(),
        rt * 1e3,
        rr.to_degrees()
    );
    assert!(ct < 2e-3 && cr.to_degrees() < 0.2 && rt < 2e-3 && rr.to_degrees() < 0.2);
    let hash = calibration_hash(&loaded);
    assert!(stdout.contains(&format!("calibration_hash {hash}")), "{stdout}");
    assert_eq!(hash.len(), "sha256:".len() + 64);
    assert_ne!(hash, calibration_hash(&Config::default_in_process()), "a changed calibration changes the hash");
}

#[test]
fn the_hash_follows_the_values_not_the_file_text() {
    let (config_path, cal_path) = config_dir();
    let a = calibration_hash(&Config::load(&config_path).unwrap());
    let text = std::fs::read_to_string(&cal_path).unwrap();
    std::fs::write(&cal_path, format!("# a new comment\n{text}")).unwrap();
    assert_eq!(calibration_hash(&Config::load(&config_path).unwrap()), a);
    std::fs::write(&cal_path, text.replace("fx_px = 500.0", "fx_px = 500.5")).unwrap();
    assert_ne!(calibration_hash(&Config::load(&config_path).unwrap()), a);
}

#[test]
fn bad_correspondence_lines_are_named() {
    let (config_path, _) = config_dir();
    let corr = config_path.with_file_name("bad.jsonl");
    std::fs::write(
        &corr,
        "{\"arm\": \"left\", \"u_px\": 1, \"v_px\": 2}\n\
         {\"arm\": \"middle\", \"u_px\": 1, \"v_px\": 2, \"point_base_m\": [0, 0, 0]}\n\
         {\"arm\": \"left\", \"u_px\": 1, \"v_px\": 2, \"q_rad\": [0, 90, 0, 0, 0, 0]}\n",
    )
    .unwrap();
    let out = hvla(&[config_path.to_str().unwrap(), corr.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("line 1") && stderr.contains("neither q_rad nor point_base_m"), "{stderr}");
    assert!(stderr.contains("line 2") && stderr.contains("\"middle\""), "{stderr}");
    assert!(stderr.contains("line 3") && stderr.contains("q_rad[1] = 90"), "{stderr}");

    // Too few points: PnP's named error reaches the user.
    std::fs::write(&corr, "{\"arm\": \"left\", \"u_px\": 1, \"v_px\": 2, \"point_base_m\": [0.3, 0, 0.2]}\n").unwrap();
    let out = hvla(&[config_path.to_str().unwrap(), corr.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("at least 6"), "{stderr}");
}

/// One HTTP/1.1 request; the status and body.
fn http(addr: SocketAddr, method: &str, path: &str, body: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(s, "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Length: {}\r\n\r\n{body}", body.len()).unwrap();
    let mut reply = Vec::new();
    s.read_to_end(&mut reply).unwrap();
    let split = reply.windows(4).position(|w| w == b"\r\n\r\n").expect("a response head");
    let head = String::from_utf8_lossy(&reply[..split]).to_string();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, reply[split + 4..].to_vec())
}

#[test]
fn the_click_helper_serves_the_images_and_records_clicks() {
    let dir = scratch();
    let png = b"\x89PNG\r\n\x1a\n not really an image, the server does not decode it";
    std::fs::write(dir.join("pose 1.png"), png).unwrap();
    std::fs::write(dir.join("pose_2.png"), png).unwrap();
    std::fs::write(dir.join("notes.txt"), "not listed").unwrap();
    let q_left = [0.1, 0.8, -1.2, 0.0, 0.3, 0.0];
    std::fs::write(
        dir.join("pose 1.png.json"),
        format!(r#"{{"q_rad": {{"left": {q_left:?}, "right": [0, 0.8, -1.2, 0, 0.3, 0]}}}}"#),
    )
    .unwrap();
    let session = Session::new(&dir, None).unwrap();
    let out_path = session.out_path().to_path_buf();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::spawn(move || serve(&listener, &session));

    let (status, page) = http(addr, "GET", "/", "");
    let page = String::from_utf8(page).unwrap();
    assert_eq!(status, 200);
    assert!(page.contains("/image/pose%201.png") && page.contains("/image/pose_2.png"), "{page}");
    assert!(!page.contains("notes.txt"));
    assert_eq!(http(addr, "GET", "/image/pose%201.png", ""), (200, png.to_vec()));
    assert_eq!(http(addr, "GET", "/image/notes.txt", "").0, 404);
    assert_eq!(http(addr, "GET", "/image/..%2Fcorrespondences.jsonl", "").0, 404);

    let (status, line) =
        http(addr, "POST", "/click", r#"{"image": "pose 1.png", "arm": "left", "u_px": 10.5, "v_px": 20.25}"#);
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&line));
    let (status, _) = http(addr, "POST", "/click", r#"{"image": "pose_2.png", "arm": "right", "u_px": 3, "v_px": 4}"#);
    assert_eq!(status, 200);
    let (status, why) = http(addr, "POST", "/click", r#"{"image": "pose_2.png", "arm": "up", "u_px": 3, "v_px": 4}"#);
    assert_eq!(status, 400);
    assert!(String::from_utf8_lossy(&why).contains("\"up\""));
    assert_eq!(http(addr, "POST", "/click", r#"{"image": "missing.png", "arm": "left", "u_px": 3, "v_px": 4}"#).0, 400);

    // The file is what `hvla calibrate` reads: the first line with the left arm's angles from the sidecar,
    // the second without (it has no sidecar), which the solver names.
    let text = std::fs::read_to_string(&out_path).unwrap();
    assert_eq!(text.lines().count(), 2, "{text}");
    let model =
        ArmModel::from_urdf_file(bundled_urdf_path(), ZeroVariant::Shifted2Deg, &KinematicsConfig::default()).unwrap();
    let marker = MarkerModel { model: &model, marker_flange_m: [0.0, 0.0, 0.145] };
    let first = parse_correspondences(text.lines().next().unwrap(), &marker).unwrap();
    assert_eq!(first.len(), 1);
    assert_eq!(first[0].correspondence.pixel_px, [10.5, 20.25]);
    assert_eq!(first[0].image.as_deref(), Some("pose 1.png"));
    let expected = model.base_T_ee(&q_left).translation.vector;
    assert!((first[0].correspondence.point_m.coords - expected).norm() < 1e-12);
    let e = parse_correspondences(&text, &marker).unwrap_err();
    assert!(e.contains("line 2 (image pose_2.png): neither q_rad nor point_base_m"), "{e}");
}

#[test]
fn the_click_helper_refuses_a_non_loopback_address() {
    let dir = scratch();
    let out = hvla(&["annotate", dir.to_str().unwrap(), "--listen", "0.0.0.0:0"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("not a loopback address"), "{stderr}");
}

#[test]
fn intrinsics_come_from_their_own_file_or_a_calibration_file() {
    use hvla_daemon::calibrate_cmd::read_intrinsics;
    let dir = scratch();
    let own = dir.join("intrinsics.toml");
    std::fs::write(
        &own,
        "fx_px = 610.5\nfy_px = 611\ncx_px = 320.1\ncy_px = 241.7\n[distortion]\nk1 = -0.1\nk2 = 0.02\np1 = 0.001\np2 = 0.0\n",
    )
    .unwrap();
    let i = read_intrinsics(&own).unwrap();
    assert_eq!((i.fx_px, i.fy_px, i.cx_px, i.cy_px), (610.5, 611.0, 320.1, 241.7));
    let d = i.distortion.expect("the [distortion] table");
    assert_eq!((d.k1, d.k2, d.p1, d.p2, d.k3), (-0.1, 0.02, 0.001, 0.0, 0.0));

    let (_, cal_path) = config_dir();
    let i = read_intrinsics(&cal_path).unwrap();
    assert_eq!((i.fx_px, i.fy_px, i.cx_px, i.cy_px, i.distortion), (500.0, 500.0, 319.5, 239.5, None));

    std::fs::write(&own, "fx_px = 610.5\nfocal = 3\n").unwrap();
    let e = read_intrinsics(&own).unwrap_err();
    assert!(e.contains("not an intrinsics file") && e.contains("fy_px"), "{e}");
}
