//! PnP (`policy::pnp`): exact recovery, the 2 mm / 0.2° bound under 1 px noise over 100 seeded trials, distortion, the two-arm problem against two single-arm solves, and every named degenerate input.

#![allow(non_snake_case)]

use hvla_policy::Arm;
use hvla_policy::pnp::{Correspondence, PinholeIntrinsics, PlumbBob, PnpError, PointSet, solve_pnp, solve_two_arm_pnp};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// hil_mock's `cam_high`: 640×480, f = 500 px.
const INTRINSICS: PinholeIntrinsics = PinholeIntrinsics::new(500.0, 500.0, 319.5, 239.5);
const WIDTH_PX: f64 = 640.0;
const HEIGHT_PX: f64 = 480.0;

/// A camera at `eye` (world) looking at `target`, OpenCV axes, world z up.
fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let down = -Vector3::z();
    let y = (down - z * down.dot(&z)).normalize();
    let x = y.cross(&z);
    let world_R_cam = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(Translation3::from(eye), UnitQuaternion::from_rotation_matrix(&world_R_cam)).inverse()
}

/// The workcell of the trials: world = the left base; the right base 0.6 m to its right, turned 3° and
/// raised 1 cm (so the solve cannot lean on a symmetric layout); the camera behind and above, looking
/// down at the arms' reach.
struct Truth {
    cam_T_world: Isometry3<f64>,
    left_base_T_right_base: Isometry3<f64>,
}

fn truth() -> Truth {
    let left_base_T_right_base = Isometry3::from_parts(
        Translation3::new(0.01, -0.6, 0.01),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 3f64.to_radians()),
    );
    Truth {
        cam_T_world: look_at(Vector3::new(-0.4, -0.3, 0.95), Vector3::new(0.35, -0.3, 0.1)),
        left_base_T_right_base,
    }
}

fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// Box–Muller: one standard normal sample.
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = uniform(rng).max(1e-300);
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `n` points in the arm's reach (its base frame: x 0.15–0.55, y ±0.2, z 0.05–0.40 m, so ≥ 0.35 m per axis),
/// each seen in the image, with `noise_px` Gaussian pixel noise per coordinate.
fn arm_points(
    rng: &mut ChaCha8Rng,
    n: usize,
    cam_T_base: &Isometry3<f64>,
    intrinsics: &PinholeIntrinsics,
    noise_px: f64,
) -> Vec<Correspondence> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let p = Point3::new(0.15 + 0.4 * uniform(rng), -0.2 + 0.4 * uniform(rng), 0.05 + 0.35 * uniform(rng));
        let Some([u, v]) = intrinsics.project(&(cam_T_base * p)) else { continue };
        if !(0.0..WIDTH_PX).contains(&u) || !(0.0..HEIGHT_PX).contains(&v) {
            continue;
        }
        out.push(Correspondence { point_m: p, pixel_px: [u + noise_px * gaussian(rng), v + noise_px * gaussian(rng)] });
    }
    out
}

/// Translation error (m) and rotation error (rad) of an estimate.
fn pose_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    let dt = (estimate.translation.vector - truth.translation.vector).norm();
    let dr = (estimate.rotation * truth.rotation.inverse()).angle();
    (dt, dr)
}

fn p95(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    // Nearest rank.
    values[((0.95 * values.len() as f64).ceil() as usize).max(1) - 1]
}

fn both_arms(rng: &mut ChaCha8Rng, n: usize, noise_px: f64) -> (Truth, Vec<Correspondence>, Vec<Correspondence>) {
    let t = truth();
    let left = arm_points(rng, n, &t.cam_T_world, &INTRINSICS, noise_px);
    let right = arm_points(rng, n, &(t.cam_T_world * t.left_base_T_right_base), &INTRINSICS, noise_px);
    (t, left, right)
}

#[test]
fn exact_correspondences_recover_both_poses_to_1e_9() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (t, left, right) = both_arms(&mut rng, 30, 0.0);
    let s = solve_two_arm_pnp(&left, &right, &INTRINSICS).unwrap();
    let (dt, dr) = pose_error(&s.cam_T_world, &t.cam_T_world);
    assert!(dt < 1e-9 && dr < 1e-9, "cam_T_world off by {dt:e} m, {dr:e} rad");
    let (dt, dr) = pose_error(&s.left_base_T_right_base, &t.left_base_T_right_base);
    assert!(dt < 1e-9 && dr < 1e-9, "left_base_T_right_base off by {dt:e} m, {dr:e} rad");
    for r in &s.residuals {
        assert_eq!(r.errors_px.len(), 30);
        assert!(r.rms_px < 1e-9 && r.max_px < 1e-9, "{r:?}");
    }
    // One arm alone.
    let s = solve_pnp(&left, &INTRINSICS).unwrap();
    let (dt, dr) = pose_error(&s.cam_T_world, &t.cam_T_world);
    assert!(dt < 1e-9 && dr < 1e-9, "single-arm cam_T_world off by {dt:e} m, {dr:e} rad");
}

/// p95 over `trials` seeded trials of the translation (m) and rotation (deg) errors of `cam_T_world` and
/// `left_base_T_right_base`, and of the larger per-arm RMS (px).
fn noisy_trials(seed: u64, trials: usize, points: usize, noise_px: f64) -> [f64; 5] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut errors: [Vec<f64>; 5] = Default::default();
    for _ in 0..trials {
        let (t, left, right) = both_arms(&mut rng, points, noise_px);
        let s = solve_two_arm_pnp(&left, &right, &INTRINSICS).unwrap();
        let (dt, dr) = pose_error(&s.cam_T_world, &t.cam_T_world);
        let (rt, rr) = pose_error(&s.left_base_T_right_base, &t.left_base_T_right_base);
        for (e, v) in errors.iter_mut().zip([dt, dr.to_degrees(), rt, rr.to_degrees()]) {
            e.push(v);
        }
        errors[4].push(s.residuals[0].rms_px.max(s.residuals[1].rms_px));
    }
    let p = errors.map(p95);
    println!(
        "{trials} trials, {points} points per arm, {noise_px} px noise: p95 cam_T_world {:.3} mm / {:.4}°, \
         left_base_T_right_base {:.3} mm / {:.4}°, p95 RMS {:.3} px",
        p[0] * 1e3,
        p[1],
        p[2] * 1e3,
        p[3],
        p[4]
    );
    p
}

// What 2 mm / 0.2° at the 95th percentile takes, in this geometry (f = 500 px, the arms' reach 1.0–1.3 m
// from the camera): the error is the information in the pixels, not the solver (the refined RMS is the
// noise's), and it falls as noise/√N. 30 points per arm with 1 px noise give about 6 mm / 0.5° on
// `cam_T_world` and 9 mm / 0.8° on the right base; the bound needs either sub-pixel pixels (a marker's colour
// centroid, ~0.1 px, as in daemon/tests/calibrate.rs) or many more clicks (800 per arm at 1 px: about
// 1.3 mm / 0.09° and 1.7 mm / 0.15°).

#[test]
fn thirty_points_with_a_tenth_of_a_pixel_stay_within_2_mm_and_0_2_deg() {
    let [ct, cr, rt, rr, _] = noisy_trials(19, 100, 30, 0.1);
    assert!(ct < 2e-3 && cr < 0.2, "cam_T_world p95 {ct} m, {cr}°");
    assert!(rt < 2e-3 && rr < 0.2, "left_base_T_right_base p95 {rt} m, {rr}°");
}

#[test]
fn one_pixel_noise_reaches_2_mm_and_0_2_deg_with_800_points_per_arm() {
    let [ct, cr, rt, rr, rms] = noisy_trials(20, 100, 800, 1.0);
    assert!(ct < 2e-3 && cr < 0.2, "cam_T_world p95 {ct} m, {cr}°");
    assert!(rt < 2e-3 && rr < 0.2, "left_base_T_right_base p95 {rt} m, {rr}°");
    // At the optimum the residual is the noise's: √2 px per point for 1 px per coordinate.
    assert!((rms - 2f64.sqrt()).abs() < 0.1, "RMS {rms} px");
}

/// The Cramér–Rao bound of one point configuration: the expected squared errors
/// `[|δt_cam|², |δθ_cam|², |δt_right|², |δθ_right|²]` of any unbiased estimator under `noise_px` Gaussian
/// noise per pixel coordinate, from the Fisher information σ⁻²·JᵀJ of the pixels with respect to the 12
/// pose parameters (rotation `R ← Exp(θ)·R`, translation `t ← t + δt`; Jacobian by central differences).
fn cramer_rao(t: &Truth, left: &[Correspondence], right: &[Correspondence], noise_px: f64) -> [f64; 4] {
    let perturbed = |x: &[f64; 12]| {
        let pose = |p: &Isometry3<f64>, d: &[f64]| {
            Isometry3::from_parts(
                Translation3::from(p.translation.vector + Vector3::new(d[3], d[4], d[5])),
                UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])) * p.rotation,
            )
        };
        let cam = pose(&t.cam_T_world, &x[0..6]);
        let lr = pose(&t.left_base_T_right_base, &x[6..12]);
        let mut px = Vec::new();
        for c in left {
            px.extend(INTRINSICS.project(&(cam * c.point_m)).unwrap());
        }
        for c in right {
            px.extend(INTRINSICS.project(&(cam * lr * c.point_m)).unwrap());
        }
        px
    };
    let rows = 2 * (left.len() + right.len());
    let mut j = nalgebra::DMatrix::<f64>::zeros(rows, 12);
    let h = 1e-6;
    for k in 0..12 {
        let (mut plus, mut minus) = ([0.0; 12], [0.0; 12]);
        plus[k] = h;
        minus[k] = -h;
        let (a, b) = (perturbed(&plus), perturbed(&minus));
        for r in 0..rows {
            j[(r, k)] = (a[r] - b[r]) / (2.0 * h);
        }
    }
    let cov = (j.transpose() * &j).try_inverse().expect("the Fisher information is invertible") * noise_px.powi(2);
    let block = |i: usize| (i..i + 3).map(|k| cov[(k, k)]).sum::<f64>();
    [block(3), block(0), block(9), block(6)]
}

/// Over `trials` seeded trials of 30 points per arm: the mean squared errors `[|δt_cam|², |δθ_cam|², |δt_right|²,
/// |δθ_right|²]` of the solver, and the mean of each trial's Cramér–Rao bound.
fn mean_square_errors_and_bound(seed: u64, trials: usize, noise_px: f64) -> ([f64; 4], [f64; 4]) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut measured, mut bound) = ([0.0; 4], [0.0; 4]);
    for _ in 0..trials {
        let (t, left, right) = both_arms(&mut rng, 30, noise_px);
        let s = solve_two_arm_pnp(&left, &right, &INTRINSICS).unwrap();
        let (dt, dr) = pose_error(&s.cam_T_world, &t.cam_T_world);
        let (rt, rr) = pose_error(&s.left_base_T_right_base, &t.left_base_T_right_base);
        for (m, e) in measured.iter_mut().zip([dt, dr, rt, rr]) {
            *m += e * e / trials as f64;
        }
        for (b, c) in bound.iter_mut().zip(cramer_rao(&t, &left, &right, noise_px)) {
            *b += c / trials as f64;
        }
    }
    (measured, bound)
}

#[test]
fn thirty_points_with_one_pixel_noise_reach_the_cramer_rao_bound() {
    // The brief's case, 30 points per arm with 1 px: the p95 is printed, and the mean squared errors over the
    // trials are held to the Cramér–Rao bound of each trial's points: the solver's errors are the pixels'
    // information limit (an estimator that stops short of the optimum, or lands elsewhere, is above it).
    let [ct, cr, rt, rr, rms] = noisy_trials(21, 100, 30, 1.0);
    assert!(ct < 8e-3 && cr < 0.7, "cam_T_world p95 {ct} m, {cr}°");
    assert!(rt < 12e-3 && rr < 1.05, "left_base_T_right_base p95 {rt} m, {rr}°");
    assert!(rms < 1.8, "RMS {rms} px");

    let trials = 400;
    let (measured, bound) = mean_square_errors_and_bound(22, trials, 1.0);
    let ratio: Vec<f64> = measured.iter().zip(&bound).map(|(m, b)| m / b).collect();
    println!(
        "{trials} trials, 30 points per arm, 1 px: RMS error / Cramér–Rao RMS bound: cam_T_world {:.2} mm / {:.2} mm, \
         {:.3}° / {:.3}°; right base {:.2} mm / {:.2} mm, {:.3}° / {:.3}° (mean-square ratios {ratio:.2?})",
        measured[0].sqrt() * 1e3,
        bound[0].sqrt() * 1e3,
        measured[1].sqrt().to_degrees(),
        bound[1].sqrt().to_degrees(),
        measured[2].sqrt() * 1e3,
        bound[2].sqrt() * 1e3,
        measured[3].sqrt().to_degrees(),
        bound[3].sqrt().to_degrees(),
    );
    // A mean of 400 squared errors scatters by about ±7 % (more for the heavy-tailed depth; seeds 22, 23, 26
    // gave 0.90–1.14): 0.8–1.25 holds an efficient estimator.
    for (name, r) in ["cam translation", "cam rotation", "right translation", "right rotation"].iter().zip(&ratio) {
        assert!((0.8..1.25).contains(r), "{name}: mean-square error {r:.2}× the Cramér–Rao bound");
    }
}

#[test]
fn the_joint_solve_equals_two_single_arm_solves_composed() {
    // With nothing tying the arms together the joint optimum is the two separate optima (module doc).
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (_, left, right) = both_arms(&mut rng, 20, 1.0);
    let joint = solve_two_arm_pnp(&left, &right, &INTRINSICS).unwrap();
    let cam_T_left = solve_pnp(&left, &INTRINSICS).unwrap().cam_T_world;
    let cam_T_right = solve_pnp(&right, &INTRINSICS).unwrap().cam_T_world;
    let (dt, dr) = pose_error(&joint.cam_T_world, &cam_T_left);
    assert!(dt < 1e-8 && dr < 1e-8, "{dt:e} m, {dr:e} rad");
    let (dt, dr) = pose_error(&joint.left_base_T_right_base, &(cam_T_left.inverse() * cam_T_right));
    assert!(dt < 1e-8 && dr < 1e-8, "{dt:e} m, {dr:e} rad");
}

#[test]
fn plumb_bob_distortion_is_modelled() {
    let intrinsics = PinholeIntrinsics {
        distortion: Some(PlumbBob { k1: -0.12, k2: 0.05, p1: 0.001, p2: -0.0015, k3: -0.01 }),
        ..INTRINSICS
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let t = truth();
    let points = arm_points(&mut rng, 30, &t.cam_T_world, &intrinsics, 0.0);
    let s = solve_pnp(&points, &intrinsics).unwrap();
    let (dt, dr) = pose_error(&s.cam_T_world, &t.cam_T_world);
    assert!(dt < 1e-9 && dr < 1e-9, "off by {dt:e} m, {dr:e} rad");
    // The same pixels read as undistorted give a worse fit: the model is doing something.
    let s = solve_pnp(&points, &INTRINSICS).unwrap();
    assert!(s.residuals.rms_px > 0.5, "distortion ignored yet RMS {} px", s.residuals.rms_px);
    // Undistortion inverts distortion.
    let p = Point3::new(0.3, -0.2, 1.0);
    let uv = intrinsics.project(&p).unwrap();
    let [x, y] = intrinsics.normalized(uv);
    assert!((x - 0.3).abs() < 1e-10 && (y + 0.2).abs() < 1e-10, "{x} {y}");
}

#[test]
fn degenerate_inputs_are_named_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (t, left, right) = both_arms(&mut rng, 12, 0.0);
    let left_set = PointSet::Arm(Arm::Left);
    let right_set = PointSet::Arm(Arm::Right);

    // Fewer than 6 points on one arm.
    let e = solve_two_arm_pnp(&left[..5], &right, &INTRINSICS).unwrap_err();
    assert_eq!(e, PnpError::TooFewPoints { set: left_set, got: 5, need: 6 });
    assert!(e.to_string().contains("at least 6"), "{e}");

    // NaN pixel and NaN point.
    let mut bad = right.clone();
    bad[3].pixel_px[1] = f64::NAN;
    assert_eq!(
        solve_two_arm_pnp(&left, &bad, &INTRINSICS).unwrap_err(),
        PnpError::NonFinite { set: right_set, index: 3 }
    );
    let mut bad = left.clone();
    bad[0].point_m.x = f64::INFINITY;
    assert_eq!(solve_pnp(&bad, &INTRINSICS).unwrap_err(), PnpError::NonFinite { set: PointSet::Points, index: 0 });

    // Coplanar: every right point at one height.
    let cam_T_right = t.cam_T_world * t.left_base_T_right_base;
    let flat: Vec<Correspondence> = right
        .iter()
        .map(|c| {
            let p = Point3::new(c.point_m.x, c.point_m.y, 0.2);
            Correspondence { point_m: p, pixel_px: INTRINSICS.project(&(cam_T_right * p)).unwrap() }
        })
        .collect();
    let e = solve_two_arm_pnp(&left, &flat, &INTRINSICS).unwrap_err();
    assert!(matches!(e, PnpError::Coplanar { set, .. } if set == right_set), "{e:?}");
    assert!(e.to_string().contains("above and below"), "{e}");

    // Collinear: points along one line.
    let line: Vec<Correspondence> = (0..10)
        .map(|i| {
            let p = Point3::new(0.2 + 0.03 * i as f64, 0.01 * i as f64, 0.1 + 0.02 * i as f64);
            Correspondence { point_m: p, pixel_px: INTRINSICS.project(&(t.cam_T_world * p)).unwrap() }
        })
        .collect();
    assert!(matches!(solve_pnp(&line, &INTRINSICS).unwrap_err(), PnpError::Collinear { set: PointSet::Points, .. }));

    // Behind the camera: pixels that a pinhole would give only if some points lay behind it (x/z with z < 0),
    // i.e. pixels that no camera in front of all the points can produce.
    let behind_T_world = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.2), UnitQuaternion::identity());
    let mixed: Vec<Correspondence> = (0..12)
        .map(|i| {
            let p = Point3::new(0.05 * (i % 3) as f64, 0.07 * (i % 4) as f64 - 0.1, -0.4 + 0.06 * i as f64 + 0.013);
            let q = behind_T_world * p;
            let pixel_px = [500.0 * q.x / q.z + 319.5, 500.0 * q.y / q.z + 239.5];
            Correspondence { point_m: p, pixel_px }
        })
        .collect();
    let e = solve_pnp(&mixed, &INTRINSICS).unwrap_err();
    assert!(matches!(e, PnpError::BehindCamera { set: PointSet::Points, depth_m, .. } if depth_m <= 0.0), "{e:?}");
    assert!(e.to_string().contains("check the arm labels"), "{e}");

    // Intrinsics.
    let zero_f = PinholeIntrinsics { fx_px: 0.0, ..INTRINSICS };
    assert!(matches!(solve_pnp(&left, &zero_f).unwrap_err(), PnpError::InvalidIntrinsics { .. }));
    let nan_k = PinholeIntrinsics {
        distortion: Some(PlumbBob { k1: f64::NAN, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 }),
        ..INTRINSICS
    };
    assert!(matches!(solve_pnp(&left, &nan_k).unwrap_err(), PnpError::InvalidIntrinsics { .. }));
}
