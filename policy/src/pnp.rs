//! Camera extrinsics from 2D–3D correspondences (PnP): `cam_T_world` from points and their pixels, and the two-arm problem that also finds the right base relative to the left.
//!
//! The paper's self-calibration (`hvla-paper.tex`, "Camera Calibration and Self-Calibration"): gripper
//! points from forward kinematics in each arm's base frame, the same points clicked in the third-person
//! image, one PnP. Conventions are [`crate::action`]'s: `a_T_b` maps coordinates in `b` to `a`, camera axes
//! are OpenCV's (x right, y down, z forward), and pixel (u, v) has its centre at integer (u, v).
//!
//! # Method
//! 1. **Checks** before any arithmetic: finite inputs, at least [`MIN_POINTS_PER_SET`] points per set, and a
//!    spread in all three directions (the smallest standard deviation of the points at least
//!    [`MIN_THICKNESS_RATIO`] of the largest). Each failure is its own [`PnpError`], never a panic.
//! 2. **Initial guess**: the DLT on undistorted normalized image coordinates, with the 3D points centred and
//!    scaled first (Hartley's normalization, so the 12-column system is well conditioned), the 3×3 part
//!    projected onto the nearest rotation. Why DLT and not EPnP: the gripper points of a calibration run span
//!    a volume (a flat set is refused above anyway, where EPnP's planar case would matter), the DLT is a
//!    single SVD, and the refinement below removes its bias; EPnP would be three times the code for a
//!    starting point the refinement does not need.
//! 3. **Refinement**: Levenberg–Marquardt on the pixel reprojection error, analytic Jacobian (pinhole, and
//!    plumb-bob distortion when given), pose updates `T ← Exp(δ)·T` on the left. Written here rather than
//!    taken from the `levenberg-marquardt` crate: its current release builds on nalgebra 0.34 while the
//!    workspace is on 0.33 (two nalgebras in the daemon), and the problem is at most 12 unknowns whose normal
//!    equations are a 12×12 Cholesky solve, about 60 lines.
//!
//! # The two-arm problem
//! World = the left base. Unknowns: `cam_T_world` (6) and `left_base_T_right_base` (6); a left point
//! projects through `cam_T_world`, a right point through `cam_T_world · left_base_T_right_base`. Nothing
//! else ties the arms together, so the least-squares optimum equals two single-arm PnPs composed (the
//! Jacobian is block-diagonal in `(cam_T_left, cam_T_right)`); solving it jointly gives one result with
//! per-arm residuals, and is the place a shared constraint (both bases on the table plane) would go.

use core::fmt;

use nalgebra::{DMatrix, DVector, Isometry3, Matrix2x3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::Arm;

/// Fewest points accepted per set (per arm): the DLT needs 6 for its 11 degrees of freedom.
pub const MIN_POINTS_PER_SET: usize = 6;
/// A set whose smallest standard deviation (along its principal axes) is below this fraction of its largest
/// is flat (coplanar) or, with two small ones, a line: the pose is then ill-determined by a DLT.
pub const MIN_THICKNESS_RATIO: f64 = 0.02;
/// Refinement iterations at most; from the DLT's guess it converges in well under 20.
pub const MAX_ITERATIONS: usize = 100;

/// Plumb-bob (OpenCV / ROS `plumb_bob`) distortion of normalized coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlumbBob {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

/// Pinhole intrinsics, px: `u = fx·x_d + cx`, `v = fy·y_d + cy` with `(x_d, y_d)` the (distorted)
/// normalized coordinates. No distortion: the pixels are of an undistorted image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeIntrinsics {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub distortion: Option<PlumbBob>,
}

impl PinholeIntrinsics {
    /// Undistorted intrinsics.
    pub const fn new(fx_px: f64, fy_px: f64, cx_px: f64, cy_px: f64) -> Self {
        PinholeIntrinsics { fx_px, fy_px, cx_px, cy_px, distortion: None }
    }

    fn check(&self) -> Result<(), PnpError> {
        let mut values = vec![self.fx_px, self.fy_px, self.cx_px, self.cy_px];
        if let Some(d) = self.distortion {
            values.extend([d.k1, d.k2, d.p1, d.p2, d.k3]);
        }
        if values.iter().any(|v| !v.is_finite()) || self.fx_px <= 0.0 || self.fy_px <= 0.0 {
            return Err(PnpError::InvalidIntrinsics {
                reason: format!(
                    "fx_px {} and fy_px {} must be positive, and every intrinsic and distortion value finite",
                    self.fx_px, self.fy_px
                ),
            });
        }
        Ok(())
    }

    /// Distorted normalized coordinates of undistorted ones, and their 2×2 Jacobian.
    fn distort(&self, x: f64, y: f64) -> ([f64; 2], [[f64; 2]; 2]) {
        let Some(d) = self.distortion else { return ([x, y], [[1.0, 0.0], [0.0, 1.0]]) };
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
        // d(radial)/d(r²).
        let dr = d.k1 + r2 * (2.0 * d.k2 + 3.0 * d.k3 * r2);
        let xd = x * radial + 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
        let dxx = radial + 2.0 * x * x * dr + 2.0 * d.p1 * y + 6.0 * d.p2 * x;
        let dxy = 2.0 * x * y * dr + 2.0 * d.p1 * x + 2.0 * d.p2 * y;
        let dyy = radial + 2.0 * y * y * dr + 6.0 * d.p1 * y + 2.0 * d.p2 * x;
        ([xd, yd], [[dxx, dxy], [dxy, dyy]])
    }

    /// Where a point in the camera frame lands, `[u, v]` px; `None` on or behind the image plane.
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<[f64; 2]> {
        self.project_with_jacobian(p_cam).map(|(uv, _)| uv)
    }

    /// The pixel and d(u, v)/d(p_cam).
    fn project_with_jacobian(&self, p: &Point3<f64>) -> Option<([f64; 2], Matrix2x3<f64>)> {
        if p.z <= 0.0 {
            return None;
        }
        let iz = 1.0 / p.z;
        let (x, y) = (p.x * iz, p.y * iz);
        let ([xd, yd], jd) = self.distort(x, y);
        // d(x, y)/d(p) = [[1/z, 0, −x/z], [0, 1/z, −y/z]].
        let jn = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
        let jd = nalgebra::Matrix2::new(jd[0][0], jd[0][1], jd[1][0], jd[1][1]);
        let jf = nalgebra::Matrix2::new(self.fx_px, 0.0, 0.0, self.fy_px);
        Some(([self.fx_px * xd + self.cx_px, self.fy_px * yd + self.cy_px], jf * jd * jn))
    }

    /// Undistorted normalized coordinates of a pixel (fixed-point iteration, as OpenCV's `undistortPoints`).
    pub fn normalized(&self, pixel_px: [f64; 2]) -> [f64; 2] {
        let xd = (pixel_px[0] - self.cx_px) / self.fx_px;
        let yd = (pixel_px[1] - self.cy_px) / self.fy_px;
        let Some(d) = self.distortion else { return [xd, yd] };
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
            let dx = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
            let dy = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        [x, y]
    }
}

/// One correspondence: a point in its set's frame (the world, or an arm's base) and where it is seen, px.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub point_m: Point3<f64>,
    pub pixel_px: [f64; 2],
}

/// Which points a [`PnpError`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointSet {
    /// The one set of [`solve_pnp`].
    Points,
    /// One arm's set of [`solve_two_arm_pnp`].
    Arm(Arm),
}

impl fmt::Display for PointSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PointSet::Points => f.write_str("the points"),
            PointSet::Arm(arm) => write!(f, "the {arm} arm's points"),
        }
    }
}

/// Why no pose was estimated. Each says what to change.
#[derive(Clone, Debug, PartialEq)]
pub enum PnpError {
    /// fx/fy not positive, or a value not finite.
    InvalidIntrinsics { reason: String },
    /// A point or pixel is NaN or infinite.
    NonFinite { set: PointSet, index: usize },
    /// Fewer than [`MIN_POINTS_PER_SET`] points.
    TooFewPoints { set: PointSet, got: usize, need: usize },
    /// The points lie (nearly) on a line: standard deviations along the principal axes, largest first, m.
    Collinear { set: PointSet, spread_m: [f64; 3] },
    /// The points lie (nearly) in a plane: standard deviations along the principal axes, largest first, m.
    Coplanar { set: PointSet, spread_m: [f64; 3] },
    /// The pose that fits the pixels puts a point on or behind the camera: the pixels cannot come from a
    /// camera looking at these points (a mirrored or mismatched set).
    BehindCamera { set: PointSet, index: usize, depth_m: f64 },
    /// The refinement did not reach a finite minimum.
    NotConverged { iterations: usize, rms_px: f64 },
}

impl fmt::Display for PnpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PnpError::InvalidIntrinsics { reason } => {
                write!(f, "invalid camera intrinsics: {reason}; check the calibration's cam_high section")
            }
            PnpError::NonFinite { set, index } => write!(
                f,
                "{set}: correspondence {index} has a NaN or infinite coordinate; fix or remove it (a missing \
                 click or a failed FK)"
            ),
            PnpError::TooFewPoints { set, got, need } => write!(
                f,
                "{set}: {got} correspondence(s), at least {need} are needed (collect 15 or more, spread over the \
                 workspace)"
            ),
            PnpError::Collinear { set, spread_m } => write!(
                f,
                "{set} lie on a line (spread {:.4} / {:.4} / {:.4} m along their principal axes): the pose is not \
                 determined; move the gripper to points spread in all three directions",
                spread_m[0], spread_m[1], spread_m[2]
            ),
            PnpError::Coplanar { set, spread_m } => write!(
                f,
                "{set} lie in a plane (spread {:.4} / {:.4} / {:.4} m along their principal axes; the thinnest must \
                 be at least {MIN_THICKNESS_RATIO} of the widest): add points above and below that plane",
                spread_m[0], spread_m[1], spread_m[2]
            ),
            PnpError::BehindCamera { set, index, depth_m } => write!(
                f,
                "{set}: correspondence {index} would lie {depth_m:.3} m along the optical axis (not in front of the \
                 camera): the pixels do not match the points; check the arm labels and that u is the column, v the row"
            ),
            PnpError::NotConverged { iterations, rms_px } => write!(
                f,
                "the refinement did not converge after {iterations} iterations (RMS {rms_px} px): check for \
                 mislabelled or grossly wrong correspondences"
            ),
        }
    }
}

impl std::error::Error for PnpError {}

/// Reprojection errors of one set, px.
#[derive(Clone, Debug, PartialEq)]
pub struct Residuals {
    /// |projected − observed| per correspondence, in input order.
    pub errors_px: Vec<f64>,
    /// Root mean square of `errors_px`.
    pub rms_px: f64,
    /// The largest of `errors_px`.
    pub max_px: f64,
}

impl Residuals {
    fn new(errors_px: Vec<f64>) -> Residuals {
        let rms_px = (errors_px.iter().map(|e| e * e).sum::<f64>() / errors_px.len().max(1) as f64).sqrt();
        let max_px = errors_px.iter().copied().fold(0.0, f64::max);
        Residuals { errors_px, rms_px, max_px }
    }
}

/// [`solve_pnp`]'s result.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpSolution {
    /// The points' frame in the camera frame.
    pub cam_T_world: Isometry3<f64>,
    pub residuals: Residuals,
    /// Refinement iterations used.
    pub iterations: usize,
}

/// [`solve_two_arm_pnp`]'s result. World = the left base.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoArmSolution {
    /// The left base in the camera frame.
    pub cam_T_world: Isometry3<f64>,
    /// The right base in the left base's frame.
    pub left_base_T_right_base: Isometry3<f64>,
    /// Per arm, `[left, right]`.
    pub residuals: [Residuals; 2],
    pub iterations: usize,
}

/// `cam_T_world` from correspondences in the world frame.
pub fn solve_pnp(points: &[Correspondence], intrinsics: &PinholeIntrinsics) -> Result<PnpSolution, PnpError> {
    intrinsics.check()?;
    check_set(points, PointSet::Points)?;
    let guess = dlt(points, intrinsics, PointSet::Points)?;
    let obs: Vec<Obs> = points.iter().map(|c| Obs { c: *c, via_right: false }).collect();
    let (poses, iterations) = refine(&obs, intrinsics, [guess, Isometry3::identity()], false)?;
    let [cam_T_world, _] = poses;
    check_depths(points, &cam_T_world, PointSet::Points)?;
    let residuals = Residuals::new(obs.iter().map(|o| reprojection_error(o, &poses, intrinsics)).collect());
    Ok(PnpSolution { cam_T_world, residuals, iterations })
}

/// `cam_T_world` (world = left base) and `left_base_T_right_base` from both arms' correspondences, each in
/// its own arm's base frame.
pub fn solve_two_arm_pnp(
    left: &[Correspondence],
    right: &[Correspondence],
    intrinsics: &PinholeIntrinsics,
) -> Result<TwoArmSolution, PnpError> {
    intrinsics.check()?;
    let (set_l, set_r) = (PointSet::Arm(Arm::Left), PointSet::Arm(Arm::Right));
    check_set(left, set_l)?;
    check_set(right, set_r)?;
    let cam_T_left = dlt(left, intrinsics, set_l)?;
    let cam_T_right = dlt(right, intrinsics, set_r)?;
    let obs: Vec<Obs> = left
        .iter()
        .map(|c| Obs { c: *c, via_right: false })
        .chain(right.iter().map(|c| Obs { c: *c, via_right: true }))
        .collect();
    let (poses, iterations) = refine(&obs, intrinsics, [cam_T_left, cam_T_left.inverse() * cam_T_right], true)?;
    let [cam_T_world, left_base_T_right_base] = poses;
    check_depths(left, &cam_T_world, set_l)?;
    check_depths(right, &(cam_T_world * left_base_T_right_base), set_r)?;
    let errors: Vec<f64> = obs.iter().map(|o| reprojection_error(o, &poses, intrinsics)).collect();
    let (errors_l, errors_r) = errors.split_at(left.len());
    Ok(TwoArmSolution {
        cam_T_world,
        left_base_T_right_base,
        residuals: [Residuals::new(errors_l.to_vec()), Residuals::new(errors_r.to_vec())],
        iterations,
    })
}

/// Finite values, enough points, a spread in three directions.
fn check_set(points: &[Correspondence], set: PointSet) -> Result<(), PnpError> {
    for (index, c) in points.iter().enumerate() {
        if !(c.point_m.coords.iter().all(|v| v.is_finite()) && c.pixel_px.iter().all(|v| v.is_finite())) {
            return Err(PnpError::NonFinite { set, index });
        }
    }
    if points.len() < MIN_POINTS_PER_SET {
        return Err(PnpError::TooFewPoints { set, got: points.len(), need: MIN_POINTS_PER_SET });
    }
    let spread_m = spread(points);
    if spread_m[1] < MIN_THICKNESS_RATIO * spread_m[0] || spread_m[0] == 0.0 {
        return Err(PnpError::Collinear { set, spread_m });
    }
    if spread_m[2] < MIN_THICKNESS_RATIO * spread_m[0] {
        return Err(PnpError::Coplanar { set, spread_m });
    }
    Ok(())
}

/// Standard deviations of the points along their principal axes, largest first, m.
fn spread(points: &[Correspondence]) -> [f64; 3] {
    let n = points.len() as f64;
    let mean = points.iter().map(|c| c.point_m.coords).sum::<Vector3<f64>>() / n;
    let cov =
        points.iter().map(|c| (c.point_m.coords - mean) * (c.point_m.coords - mean).transpose()).sum::<Matrix3<f64>>()
            / n;
    let mut ev: Vec<f64> = cov.symmetric_eigenvalues().iter().map(|v| v.max(0.0).sqrt()).collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    [ev[0], ev[1], ev[2]]
}

/// Every point in front of the camera at `cam_T_set`.
fn check_depths(points: &[Correspondence], cam_T_set: &Isometry3<f64>, set: PointSet) -> Result<(), PnpError> {
    for (index, c) in points.iter().enumerate() {
        let depth_m = (cam_T_set * c.point_m).z;
        if depth_m <= 0.0 {
            return Err(PnpError::BehindCamera { set, index, depth_m });
        }
    }
    Ok(())
}

/// The DLT on normalized coordinates with the 3D points centred and scaled (see the module doc).
fn dlt(points: &[Correspondence], intrinsics: &PinholeIntrinsics, set: PointSet) -> Result<Isometry3<f64>, PnpError> {
    let n = points.len();
    let centre = points.iter().map(|c| c.point_m.coords).sum::<Vector3<f64>>() / n as f64;
    let scale = (points.iter().map(|c| (c.point_m.coords - centre).norm_squared()).sum::<f64>() / n as f64).sqrt();
    let mut a = DMatrix::<f64>::zeros(2 * n, 12);
    for (i, c) in points.iter().enumerate() {
        let p = (c.point_m.coords - centre) / scale;
        let h = [p.x, p.y, p.z, 1.0];
        let [x, y] = intrinsics.normalized(c.pixel_px);
        for k in 0..4 {
            a[(2 * i, k)] = h[k];
            a[(2 * i, 8 + k)] = -x * h[k];
            a[(2 * i + 1, 4 + k)] = h[k];
            a[(2 * i + 1, 8 + k)] = -y * h[k];
        }
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t.as_ref().ok_or(PnpError::NotConverged { iterations: 0, rms_px: f64::NAN })?;
    let (smallest, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .fold((0, f64::INFINITY), |best, (i, &s)| if s < best.1 { (i, s) } else { best });
    let row = v_t.row(smallest);
    let mut p = nalgebra::Matrix3x4::from_fn(|r, k| row[4 * r + k]);
    // The null vector's sign is arbitrary: choose the one that puts most points in front of the camera.
    let in_front = points
        .iter()
        .filter(|c| {
            let q = (c.point_m.coords - centre) / scale;
            p[(2, 0)] * q.x + p[(2, 1)] * q.y + p[(2, 2)] * q.z + p[(2, 3)] > 0.0
        })
        .count();
    if 2 * in_front < n {
        p = -p;
    }
    let m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    let m_svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (m_svd.u, m_svd.v_t) else {
        return Err(PnpError::Coplanar { set, spread_m: spread(points) });
    };
    let mut fix = Matrix3::identity();
    fix[(2, 2)] = (u * v_t).determinant().signum();
    let rotation = u * fix * v_t;
    let lambda = m_svd.singular_values.mean();
    if !(lambda.is_finite() && lambda > 0.0) {
        return Err(PnpError::Coplanar { set, spread_m: spread(points) });
    }
    // p = μ·[s·R | R·c + t] with λ = μ·s (see the module doc).
    let t = p.column(3) * (scale / lambda) - rotation * centre;
    let rotation = UnitQuaternion::from_matrix(&rotation);
    let pose = Isometry3::from_parts(Translation3::from(t), rotation);
    check_depths(points, &pose, set)?;
    Ok(pose)
}

/// One observation of the refinement: through `cam_T_world`, or through `cam_T_world · left_base_T_right_base`.
#[derive(Clone, Copy, Debug)]
struct Obs {
    c: Correspondence,
    via_right: bool,
}

fn reprojection_error(o: &Obs, poses: &[Isometry3<f64>; 2], intrinsics: &PinholeIntrinsics) -> f64 {
    let p_world = if o.via_right { poses[1] * o.c.point_m } else { o.c.point_m };
    match intrinsics.project(&(poses[0] * p_world)) {
        Some([u, v]) => (u - o.c.pixel_px[0]).hypot(v - o.c.pixel_px[1]),
        None => f64::INFINITY,
    }
}

/// Residuals (projected − observed, px) and their Jacobian with respect to the left-multiplied pose
/// updates `[δ_cam; δ_right]`, each `[ω; v]`. `None` when a point is behind the camera.
fn linearize(
    obs: &[Obs],
    intrinsics: &PinholeIntrinsics,
    poses: &[Isometry3<f64>; 2],
    unknowns: usize,
) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let mut r = DVector::zeros(2 * obs.len());
    let mut j = DMatrix::zeros(2 * obs.len(), unknowns);
    let cam_R = poses[0].rotation.to_rotation_matrix().into_inner();
    for (i, o) in obs.iter().enumerate() {
        let p_world = if o.via_right { poses[1] * o.c.point_m } else { o.c.point_m };
        let p_cam = poses[0] * p_world;
        let ([u, v], jp) = intrinsics.project_with_jacobian(&p_cam)?;
        r[2 * i] = u - o.c.pixel_px[0];
        r[2 * i + 1] = v - o.c.pixel_px[1];
        // d p_cam / d(ω, v) of Exp(δ)·T at δ = 0 is [−[p_cam]×, I].
        let j_cam = jp * (-p_cam.coords.cross_matrix());
        j.view_mut((2 * i, 0), (2, 3)).copy_from(&j_cam);
        j.view_mut((2 * i, 3), (2, 3)).copy_from(&jp);
        if o.via_right && unknowns == 12 {
            let jw = jp * cam_R;
            j.view_mut((2 * i, 6), (2, 3)).copy_from(&(jw * (-p_world.coords.cross_matrix())));
            j.view_mut((2 * i, 9), (2, 3)).copy_from(&jw);
        }
    }
    Some((r, j))
}

/// `Exp(δ)·T` with δ = [ω; v]: R ← Exp(ω)·R, t ← Exp(ω)·t + v.
fn update(pose: &Isometry3<f64>, delta: &[f64]) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
    let t = rot * pose.translation.vector + Vector3::new(delta[3], delta[4], delta[5]);
    Isometry3::from_parts(Translation3::from(t), rot * pose.rotation)
}

/// Levenberg–Marquardt (Marquardt's diagonal scaling, Nielsen's damping update) from `poses`.
fn refine(
    obs: &[Obs],
    intrinsics: &PinholeIntrinsics,
    mut poses: [Isometry3<f64>; 2],
    two_arm: bool,
) -> Result<([Isometry3<f64>; 2], usize), PnpError> {
    let unknowns = if two_arm { 12 } else { 6 };
    let rms = |r: &DVector<f64>| (r.norm_squared() / obs.len() as f64).sqrt();
    let Some((mut r, mut j)) = linearize(obs, intrinsics, &poses, unknowns) else {
        return Err(PnpError::NotConverged { iterations: 0, rms_px: f64::NAN });
    };
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut nu = 2.0;
    let mut iterations = 0;
    while iterations < MAX_ITERATIONS {
        iterations += 1;
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        if g.amax() < 1e-14 * (1.0 + cost) {
            break;
        }
        let mut a = jtj.clone();
        for k in 0..unknowns {
            a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= nu;
            nu *= 2.0;
            continue;
        };
        let delta = chol.solve(&(-&g));
        let candidate = [
            update(&poses[0], &delta.as_slice()[0..6]),
            match two_arm {
                true => update(&poses[1], &delta.as_slice()[6..12]),
                false => poses[1],
            },
        ];
        let step_small = delta.amax() < 1e-15 * (1.0 + poses[0].translation.vector.amax());
        match linearize(obs, intrinsics, &candidate, unknowns) {
            Some((r_new, j_new)) if r_new.norm_squared() <= cost => {
                let cost_new = r_new.norm_squared();
                let gained = cost - cost_new;
                poses = candidate;
                (r, j) = (r_new, j_new);
                cost = cost_new;
                lambda = (lambda / 3.0).max(1e-12);
                nu = 2.0;
                if step_small || gained <= 1e-16 * cost || cost < 1e-28 {
                    break;
                }
            }
            _ => {
                if step_small {
                    break;
                }
                lambda *= nu;
                nu *= 2.0;
            }
        }
    }
    if !cost.is_finite() {
        return Err(PnpError::NotConverged { iterations, rms_px: rms(&r) });
    }
    Ok((poses, iterations))
}
