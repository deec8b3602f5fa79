//! Synthetic cameras: `cam_high` and the two wrist cameras rendered from the simulated arms' joint angles, behind `hvla_drivers::camera::Camera`.
//!
//! The scene: a checkered table top, a few coloured objects (spheres and boxes), both arms as
//! hvla's collision capsules (links, gripper body, fingers placed by the gripper stroke), and one
//! marker sphere per gripper in a colour nothing else has (magenta on the left, cyan on the right),
//! at a fixed offset in the flange (link6) frame, for calibration tests. Poses come from hvla's URDF
//! chain (`safety::kinematics::ArmModel`) and `CollisionScene::posed_capsules`, so "where FK says
//! the marker is" is one line of the same model.
//!
//! The renderer casts one ray per pixel centre through the pinhole (`u = fx·x/z + cx`, OpenCV
//! axes: x right, y down, z forward; pixel (u, v) has its centre at integer coordinates) and keeps
//! the nearest hit; shading is Lambert from one fixed light plus ambient, no shadows, no
//! anti-aliasing. It is deterministic: plain `f32` arithmetic in a fixed order, ties go to the
//! first primitive, no threads, no randomness, so the same poses give the same bytes. To be fast
//! enough (SPEC section 7: ≥ 30 fps for the three views on one core) it bins every primitive into
//! 16×16-pixel tiles by its projected bounding box, so a pixel tests only the few primitives whose
//! box covers its tile; the table is one plane test per pixel. Rays have z = 1, so a hit's `t` is
//! its depth in metres.
//!
//! Wrist cameras ride on their gripper: `cam_T_world = (world_T_link6(q) · link6_T_cam)⁻¹`.

use core::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hvla_drivers::camera::{Camera, CameraError, CameraFrame, CameraName};
use hvla_drivers::time::{Clock, MonoTime};
use hvla_safety::collision::{CollisionConfig, CollisionScene};
use hvla_safety::kinematics::{ArmModel, ArmSide, KinematicsConfig, LinkId, ZeroVariant, bundled_urdf_path};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::contact::default_world_T_base;
use crate::faults::ArmName;
use crate::world::World;

/// Tile edge in pixels for binning primitives.
const TILE_PX: usize = 16;

/// A pinhole camera's intrinsics (no distortion: the synthetic image is the undistorted one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx_px: f64,
    pub fy_px: f64,
    /// Principal point; pixel (u, v) has its centre at (u, v).
    pub cx_px: f64,
    pub cy_px: f64,
    pub width_px: u32,
    pub height_px: u32,
}

impl Intrinsics {
    /// 640×480 with a 65° horizontal field of view (the Orbbec DABAI's RGB stream size).
    pub const DEFAULT_640X480: Intrinsics =
        Intrinsics { fx_px: 500.0, fy_px: 500.0, cx_px: 319.5, cy_px: 239.5, width_px: 640, height_px: 480 };

    /// Where a point in the camera frame lands, `[u, v]` in pixels; `None` behind the camera.
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<[f64; 2]> {
        (p_cam.z > 1e-9)
            .then(|| [self.fx_px * p_cam.x / p_cam.z + self.cx_px, self.fy_px * p_cam.y / p_cam.z + self.cy_px])
    }

    fn check(&self, camera: CameraName) -> Result<(), CameraError> {
        let bad = |reason: String| Err(CameraError::Config { camera, reason });
        let finite = [self.fx_px, self.fy_px, self.cx_px, self.cy_px].iter().all(|v| v.is_finite());
        if !finite || self.fx_px <= 0.0 || self.fy_px <= 0.0 {
            return bad(format!("intrinsics fx_px {} fy_px {} must be positive and finite", self.fx_px, self.fy_px));
        }
        if self.width_px == 0 || self.height_px == 0 || self.width_px > 8192 || self.height_px > 8192 {
            return bad(format!("size {}×{} px must be 1–8192 on each side", self.width_px, self.height_px));
        }
        Ok(())
    }
}

/// Where a camera is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraMount {
    /// Fixed in the workcell (the third-person camera): the world in the camera frame.
    World { cam_T_world: Isometry3<f64> },
    /// On a gripper: the camera in the arm's flange (link6) frame.
    Gripper { arm: ArmSide, link6_T_cam: Isometry3<f64> },
}

/// One camera of the scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewConfig {
    pub intrinsics: Intrinsics,
    pub mount: CameraMount,
    /// Nothing nearer than this is drawn, m.
    pub near_m: f64,
}

/// A coloured object on the table, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SceneObject {
    Sphere {
        center_m: [f64; 3],
        radius_m: f64,
        rgb: [u8; 3],
    },
    /// A box turned by `yaw_rad` about the world z.
    Box {
        center_m: [f64; 3],
        half_extents_m: [f64; 3],
        yaw_rad: f64,
        rgb: [u8; 3],
    },
}

/// The table top: the rectangle `x_range_m × y_range_m` of the plane z = `height_m` (world),
/// checkered in `square_m` squares so that motion and depth are visible.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableSurface {
    pub height_m: f64,
    pub x_range_m: [f64; 2],
    pub y_range_m: [f64; 2],
    pub square_m: f64,
    pub rgb: [[u8; 3]; 2],
}

/// Everything the synthetic cameras show, and the three cameras.
#[derive(Debug, Clone)]
pub struct SyntheticSceneConfig {
    /// Each arm's base in the world (left, right): the mock's layout by default.
    pub world_T_base: [Isometry3<f64>; 2],
    /// The arms' J2/J3 zero (the firmware's; S-V1.8-6 by default).
    pub zero_variant: ZeroVariant,
    /// The capsules drawn: hvla's collision geometry by default (the arms are drawn as hvla sees them).
    pub collision: CollisionConfig,
    pub table: TableSurface,
    pub objects: Vec<SceneObject>,
    /// Marker sphere centre in the flange (link6) frame, m.
    pub marker_link6_m: [f64; 3],
    pub marker_radius_m: f64,
    /// Left, right. Saturated magenta and cyan: no other surface has these hues.
    pub marker_rgb: [[u8; 3]; 2],
    /// The arm links, alternating per link so that the joints are visible.
    pub link_rgb: [[u8; 3]; 2],
    pub gripper_rgb: [u8; 3],
    pub background_rgb: [u8; 3],
    /// Direction towards the light, world frame (normalized on use).
    pub light_dir_world: [f64; 3],
    pub ambient: f64,
    /// Indexed by [`CameraName::index`]: `cam_high`, `cam_left_wrist`, `cam_right_wrist`.
    pub views: [ViewConfig; 3],
    /// Frames per second each camera delivers.
    pub fps: f64,
}

/// A camera at `eye_m` looking at `target_m` (world), OpenCV axes (y down, world z up): its `cam_T_world`.
pub fn look_at_cam_T_world(eye_m: [f64; 3], target_m: [f64; 3]) -> Isometry3<f64> {
    let eye = Vector3::from(eye_m);
    let z = (Vector3::from(target_m) - eye).normalize();
    let down = -Vector3::z();
    let y = (down - z * down.dot(&z)).normalize();
    let x = y.cross(&z);
    let world_R_cam = Rotation3::from_basis_unchecked(&[x, y, z]);
    let world_T_cam =
        Isometry3::from_parts(Translation3::from(eye), UnitQuaternion::from_rotation_matrix(&world_R_cam));
    world_T_cam.inverse()
}

/// The default wrist camera: 8.5 cm off the flange axis on its −x side, in the flange plane, looking
/// along the flange z (the gripper's pointing direction), tilted 12° towards the axis so the fingers
/// and what they reach for are in view below the image centre. Image down = flange +x (towards the axis).
pub fn default_link6_T_wrist_cam() -> Isometry3<f64> {
    let x_c = -Vector3::y();
    let y_c = Vector3::x();
    let z_c = Vector3::z();
    let link6_R_cam0 = Rotation3::from_basis_unchecked(&[x_c, y_c, z_c]);
    // Rx(−θ) turns the optical axis towards +y_c (= flange +x).
    let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), -12f64.to_radians());
    Isometry3::from_parts(
        Translation3::new(-0.085, 0.0, 0.0),
        UnitQuaternion::from_rotation_matrix(&(link6_R_cam0 * tilt)),
    )
}

impl Default for SyntheticSceneConfig {
    fn default() -> Self {
        let wrist = |arm| ViewConfig {
            intrinsics: Intrinsics::DEFAULT_640X480,
            mount: CameraMount::Gripper { arm, link6_T_cam: default_link6_T_wrist_cam() },
            near_m: 0.01,
        };
        SyntheticSceneConfig {
            world_T_base: default_world_T_base(),
            // S-V1.8-6 (the mock's default firmware) is past S-V1.6-3: the shifted J2/J3 zero.
            zero_variant: ZeroVariant::Shifted2Deg,
            collision: CollisionConfig::default(),
            table: TableSurface {
                height_m: 0.0,
                x_range_m: [-0.35, 0.9],
                y_range_m: [-0.8, 0.8],
                square_m: 0.1,
                rgb: [[186, 160, 122], [150, 124, 90]],
            },
            objects: vec![
                SceneObject::Box {
                    center_m: [0.42, 0.12, 0.03],
                    half_extents_m: [0.03, 0.03, 0.03],
                    yaw_rad: 0.3,
                    rgb: [200, 40, 40],
                },
                SceneObject::Box {
                    center_m: [0.38, -0.18, 0.04],
                    half_extents_m: [0.05, 0.025, 0.04],
                    yaw_rad: -0.5,
                    rgb: [40, 160, 40],
                },
                SceneObject::Sphere { center_m: [0.5, -0.02, 0.035], radius_m: 0.035, rgb: [230, 200, 30] },
                SceneObject::Sphere { center_m: [0.3, 0.35, 0.025], radius_m: 0.025, rgb: [40, 40, 200] },
            ],
            marker_link6_m: [0.075, 0.0, 0.065],
            marker_radius_m: 0.015,
            marker_rgb: [[255, 0, 255], [0, 255, 255]],
            link_rgb: [[205, 205, 210], [120, 120, 130]],
            gripper_rgb: [45, 45, 50],
            background_rgb: [30, 32, 36],
            light_dir_world: [-0.3, 0.2, 1.0],
            ambient: 0.35,
            views: [
                ViewConfig {
                    intrinsics: Intrinsics::DEFAULT_640X480,
                    mount: CameraMount::World { cam_T_world: look_at_cam_T_world([-0.4, 0.0, 0.95], [0.3, 0.0, 0.0]) },
                    near_m: 0.05,
                },
                wrist(ArmSide::Left),
                wrist(ArmSide::Right),
            ],
            fps: 30.0,
        }
    }
}

/// The followers as the cameras see them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPoses {
    /// Joint angles, firmware coordinates, left then right.
    pub q_rad: [[f64; 6]; 2],
    /// Gripper openings, m.
    pub stroke_m: [f64; 2],
}

impl ArmPoses {
    /// Both arms at the rest pose, grippers closed.
    pub const REST: ArmPoses = ArmPoses { q_rad: [[0.0; 6]; 2], stroke_m: [0.0; 2] };
}

// ---------------------------------------------------------------------------------------------------------------
// Geometry in the camera frame (f32)
// ---------------------------------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct V3 {
    x: f32,
    y: f32,
    z: f32,
}

impl V3 {
    const fn new(x: f32, y: f32, z: f32) -> V3 {
        V3 { x, y, z }
    }
    fn from_point(p: &Point3<f64>) -> V3 {
        V3::new(p.x as f32, p.y as f32, p.z as f32)
    }
    fn from_vector(v: &Vector3<f64>) -> V3 {
        V3::new(v.x as f32, v.y as f32, v.z as f32)
    }
    #[inline(always)]
    fn dot(self, o: V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline(always)]
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
    #[inline(always)]
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
    #[inline(always)]
    fn scale(self, s: f32) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
    fn min(self, o: V3) -> V3 {
        V3::new(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }
    fn max(self, o: V3) -> V3 {
        V3::new(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }
}

/// A primitive in the camera frame, with what its hit test needs precomputed. Rays start at the
/// camera centre (the origin) with direction `d = (x, y, 1)`.
#[derive(Debug, Clone, Copy)]
enum Shape {
    /// Axis `pa → pa + ba`, radius `r`; `c_cyl = |ba|²(|pa|² − r²) − (ba·pa)²` (the constant of the
    /// cylinder quadratic), `baoa = −ba·pa`.
    Capsule { pa: V3, ba: V3, baba: f32, baoa: f32, c_cyl: f32, r: f32 },
    /// Centre `c`; `cst = |c|² − r²`.
    Sphere { c: V3, cst: f32, r: f32 },
    /// A box: `axes` are its unit axes in the camera frame, `o_b` the camera centre in box
    /// coordinates, `c` the box centre in the camera frame.
    Box { axes: [V3; 3], o_b: V3, half: V3, c: V3 },
}

#[derive(Debug, Clone, Copy)]
struct Prim {
    shape: Shape,
    rgb: [f32; 3],
}

#[inline(always)]
fn sphere_t(c: V3, cst: f32, d: V3, dd: f32) -> f32 {
    // |t·d − c|² = r²  →  dd·t² − 2(d·c)t + cst = 0; the nearer root.
    let b = d.dot(c);
    let h = b * b - dd * cst;
    if h < 0.0 {
        return f32::INFINITY;
    }
    (b - h.sqrt()) / dd
}

impl Shape {
    /// Depth of the nearest hit along `d` (`dd = d·d`), or infinity.
    #[inline(always)]
    fn hit(&self, d: V3, dd: f32) -> f32 {
        match *self {
            Shape::Capsule { pa, ba, baba, baoa, c_cyl, r } => {
                // Infinite cylinder: baba·|t·d − pa|² − (ba·(t·d − pa))² = r²·baba.
                let bard = ba.dot(d);
                let rdoa = -pa.dot(d);
                let a = baba * dd - bard * bard;
                let b = baba * rdoa - bard * baoa;
                let h = b * b - a * c_cyl;
                if h < 0.0 {
                    // Nowhere within r of the axis line: the caps are inside the cylinder, missed too.
                    return f32::INFINITY;
                }
                let cap_r2 = r * r;
                if a > 1e-9 * baba * dd {
                    let t = (-b - h.sqrt()) / a;
                    let y = baoa + t * bard;
                    if y > 0.0 && y < baba {
                        return t;
                    }
                    // The near hit is beyond an end: it is on that end's cap.
                    let c = if y <= 0.0 { pa } else { pa.add(ba) };
                    sphere_t(c, c.dot(c) - cap_r2, d, dd)
                } else {
                    // The ray runs along the axis: whichever cap comes first.
                    let pb = pa.add(ba);
                    sphere_t(pa, pa.dot(pa) - cap_r2, d, dd).min(sphere_t(pb, pb.dot(pb) - cap_r2, d, dd))
                }
            }
            Shape::Sphere { c, cst, .. } => sphere_t(c, cst, d, dd),
            Shape::Box { axes, o_b, half, .. } => {
                let db = [axes[0].dot(d), axes[1].dot(d), axes[2].dot(d)];
                let ob = [o_b.x, o_b.y, o_b.z];
                let hb = [half.x, half.y, half.z];
                let mut t_near = f32::NEG_INFINITY;
                let mut t_far = f32::INFINITY;
                for i in 0..3 {
                    if db[i].abs() < 1e-12 {
                        if ob[i].abs() > hb[i] {
                            return f32::INFINITY;
                        }
                        continue;
                    }
                    let inv = 1.0 / db[i];
                    let (t0, t1) = ((-hb[i] - ob[i]) * inv, (hb[i] - ob[i]) * inv);
                    let (t0, t1) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
                    t_near = t_near.max(t0);
                    t_far = t_far.min(t1);
                }
                if t_near <= t_far && t_near > 0.0 { t_near } else { f32::INFINITY }
            }
        }
    }

    /// The outward unit normal at the hit point `p` (camera frame).
    fn normal(&self, p: V3) -> V3 {
        match *self {
            Shape::Capsule { pa, ba, baba, r, .. } => {
                let s = (p.sub(pa).dot(ba) / baba).clamp(0.0, 1.0);
                p.sub(pa.add(ba.scale(s))).scale(1.0 / r)
            }
            Shape::Sphere { c, r, .. } => p.sub(c).scale(1.0 / r),
            Shape::Box { axes, o_b, half, .. } => {
                let q = [o_b.x + axes[0].dot(p), o_b.y + axes[1].dot(p), o_b.z + axes[2].dot(p)];
                let hb = [half.x, half.y, half.z];
                let mut best = 0;
                let mut best_v = -1.0f32;
                for i in 0..3 {
                    let v = (q[i] / hb[i]).abs();
                    if v > best_v {
                        best_v = v;
                        best = i;
                    }
                }
                axes[best].scale(q[best].signum())
            }
        }
    }

    /// Whether the primitive lies entirely on the negative side of the plane through the camera
    /// centre with unit normal `n` (conservative: `false` when unsure).
    #[inline]
    fn outside(&self, n: V3) -> bool {
        match *self {
            Shape::Capsule { pa, ba, r, .. } => n.dot(pa).max(n.dot(pa.add(ba))) < -r,
            Shape::Sphere { c, r, .. } => n.dot(c) < -r,
            Shape::Box { axes, half, c, .. } => {
                n.dot(c) + n.dot(axes[0]).abs() * half.x + n.dot(axes[1]).abs() * half.y + n.dot(axes[2]).abs() * half.z
                    < 0.0
            }
        }
    }

    /// An axis-aligned box around the primitive (camera frame).
    fn bounds(&self) -> (V3, V3) {
        match *self {
            Shape::Capsule { pa, ba, r, .. } => {
                let pb = pa.add(ba);
                let rr = V3::new(r, r, r);
                (pa.min(pb).sub(rr), pa.max(pb).add(rr))
            }
            Shape::Sphere { c, r, .. } => {
                let rr = V3::new(r, r, r);
                (c.sub(rr), c.add(rr))
            }
            Shape::Box { axes, half, c, .. } => {
                let ext = |k: fn(V3) -> f32| {
                    k(axes[0]).abs() * half.x + k(axes[1]).abs() * half.y + k(axes[2]).abs() * half.z
                };
                let e = V3::new(ext(|v| v.x), ext(|v| v.y), ext(|v| v.z));
                (c.sub(e), c.add(e))
            }
        }
    }
}

fn capsule(pa: V3, pb: V3, r: f32) -> Shape {
    let ba = pb.sub(pa);
    let baba = ba.dot(ba);
    if baba < 1e-12 {
        return Shape::Sphere { c: pa, cst: pa.dot(pa) - r * r, r };
    }
    let baoa = -ba.dot(pa);
    let c_cyl = baba * (pa.dot(pa) - r * r) - baoa * baoa;
    Shape::Capsule { pa, ba, baba, baoa, c_cyl, r }
}

fn rgb_f(rgb: [u8; 3]) -> [f32; 3] {
    rgb.map(|c| c as f32)
}

fn to_u8(rgb: [f32; 3]) -> [u8; 3] {
    rgb.map(|c| (c + 0.5).clamp(0.0, 255.0) as u8)
}

/// `floor` for the checker pattern without a libm call (the x86-64 baseline has no SSE4.1 `roundss`).
#[inline(always)]
fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x { i - 1 } else { i }
}

// ---------------------------------------------------------------------------------------------------------------
// The renderer
// ---------------------------------------------------------------------------------------------------------------

/// Renders the three views of one scene. Holds its scratch buffers, so rendering allocates only
/// until the first frame of each size.
pub struct SceneRenderer {
    config: SyntheticSceneConfig,
    model: ArmModel,
    scene: CollisionScene,
    prims: Vec<Prim>,
    /// Per tile, the indices of the primitives whose projected box touches it (in primitive order).
    tiles: Vec<Vec<u16>>,
    /// Per tile column, its left and right frustum planes; per tile row, its top and bottom ones.
    col_planes: Vec<[V3; 2]>,
    row_planes: Vec<[V3; 2]>,
    xs: Vec<f32>,
    ys: Vec<f32>,
}

impl fmt::Debug for SceneRenderer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SceneRenderer").field("objects", &self.config.objects.len()).finish_non_exhaustive()
    }
}

impl SceneRenderer {
    /// Loads the arm model (the bundled URDF) and checks the scene.
    pub fn new(config: SyntheticSceneConfig) -> Result<SceneRenderer, CameraError> {
        let cfg_err = |camera, reason: String| CameraError::Config { camera, reason };
        for camera in CameraName::ALL {
            let view = &config.views[camera.index()];
            view.intrinsics.check(camera)?;
            if !(view.near_m.is_finite() && view.near_m > 0.0) {
                return Err(cfg_err(camera, format!("near_m {} must be positive", view.near_m)));
            }
        }
        if !(config.fps.is_finite() && config.fps > 0.0 && config.fps <= 1000.0) {
            return Err(cfg_err(CameraName::High, format!("fps {} must be in (0, 1000]", config.fps)));
        }
        let model = ArmModel::from_urdf_file(bundled_urdf_path(), config.zero_variant, &KinematicsConfig::default())
            .map_err(|e| cfg_err(CameraName::High, format!("the arm model did not load: {e}")))?;
        let scene = CollisionScene::new(&config.collision, &model)
            .map_err(|e| cfg_err(CameraName::High, format!("the capsule geometry is invalid: {e}")))?;
        Ok(SceneRenderer {
            config,
            model,
            scene,
            prims: Vec::new(),
            tiles: Vec::new(),
            col_planes: Vec::new(),
            row_planes: Vec::new(),
            xs: Vec::new(),
            ys: Vec::new(),
        })
    }

    pub fn config(&self) -> &SyntheticSceneConfig {
        &self.config
    }

    /// The flange (link6) of `arm` in the world at `poses`.
    pub fn world_T_link6(&self, arm: ArmSide, poses: &ArmPoses) -> Isometry3<f64> {
        let world_T_base = &self.config.world_T_base[arm.index()];
        world_T_base * self.model.base_T_flange(&poses.q_rad[arm.index()])
    }

    /// The world in `camera`'s frame at `poses` (wrist cameras move with their gripper).
    pub fn cam_T_world(&self, camera: CameraName, poses: &ArmPoses) -> Isometry3<f64> {
        match self.config.views[camera.index()].mount {
            CameraMount::World { cam_T_world } => cam_T_world,
            CameraMount::Gripper { arm, link6_T_cam } => (self.world_T_link6(arm, poses) * link6_T_cam).inverse(),
        }
    }

    /// The centre of `arm`'s gripper marker in the world.
    pub fn marker_world(&self, arm: ArmSide, poses: &ArmPoses) -> Point3<f64> {
        self.world_T_link6(arm, poses) * Point3::from(self.config.marker_link6_m)
    }

    /// Renders `camera` at `poses` into `frame` (resized to the camera's size; `stamp` and
    /// `sequence` are the caller's).
    pub fn render(&mut self, camera: CameraName, poses: &ArmPoses, frame: &mut CameraFrame) {
        let view = self.config.views[camera.index()];
        let intr = view.intrinsics;
        let (w, h) = (intr.width_px as usize, intr.height_px as usize);
        frame.camera = camera;
        frame.resize(intr.width_px, intr.height_px);
        let cam_T_world = self.cam_T_world(camera, poses);
        self.build_prims(&cam_T_world, poses);

        // Ray directions: pixel (u, v) → ((u − cx)/fx, (v − cy)/fy, 1).
        self.xs.clear();
        self.xs.extend((0..w).map(|u| ((u as f64 - intr.cx_px) / intr.fx_px) as f32));
        self.ys.clear();
        self.ys.extend((0..h).map(|v| ((v as f64 - intr.cy_px) / intr.fy_px) as f32));

        // Each tile's frustum: the planes through the camera centre and its outermost pixel
        // centres, widened by half a pixel against rounding; normals point into the tile.
        let (tw, th) = (w.div_ceil(TILE_PX), h.div_ceil(TILE_PX));
        let plane = |a: f64, b: f64, c: f64| {
            let n = (a * a + b * b + c * c).sqrt();
            V3::new((a / n) as f32, (b / n) as f32, (c / n) as f32)
        };
        self.col_planes.clear();
        self.col_planes.extend((0..tw).map(|tu| {
            let x_l = (tu as f64 * TILE_PX as f64 - 0.5 - intr.cx_px) / intr.fx_px;
            let x_r = (((tu + 1) * TILE_PX).min(w) as f64 - 0.5 - intr.cx_px) / intr.fx_px;
            [plane(1.0, 0.0, -x_l), plane(-1.0, 0.0, x_r)]
        }));
        self.row_planes.clear();
        self.row_planes.extend((0..th).map(|tv| {
            let y_t = (tv as f64 * TILE_PX as f64 - 0.5 - intr.cy_px) / intr.fy_px;
            let y_b = (((tv + 1) * TILE_PX).min(h) as f64 - 0.5 - intr.cy_px) / intr.fy_px;
            [plane(0.0, 1.0, -y_t), plane(0.0, -1.0, y_b)]
        }));

        // Bin the primitives into tiles by their projected bounds (the bounds clipped to z ≥ near:
        // the projection of a box in front of the camera lies inside the hull of its corners).
        if self.tiles.len() < tw * th {
            self.tiles.resize_with(tw * th, Vec::new);
        }
        for t in &mut self.tiles[..tw * th] {
            t.clear();
        }
        let near = view.near_m as f32;
        for (i, p) in self.prims.iter().enumerate() {
            let (lo, hi) = p.shape.bounds();
            if hi.z < near {
                continue;
            }
            let z_lo = lo.z.max(near);
            let (mut u0, mut u1, mut v0, mut v1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
            for z in [z_lo, hi.z] {
                for x in [lo.x, hi.x] {
                    let u = intr.fx_px * (x / z) as f64 + intr.cx_px;
                    u0 = u0.min(u);
                    u1 = u1.max(u);
                }
                for y in [lo.y, hi.y] {
                    let v = intr.fy_px * (y / z) as f64 + intr.cy_px;
                    v0 = v0.min(v);
                    v1 = v1.max(v);
                }
            }
            // One pixel of margin for rounding; then the tiles the rectangle touches.
            if u1 < -1.0 || v1 < -1.0 || u0 > w as f64 || v0 > h as f64 {
                continue;
            }
            let tu0 = ((u0 - 1.0).max(0.0) as usize / TILE_PX).min(tw - 1);
            let tu1 = ((u1 + 1.0).max(0.0) as usize / TILE_PX).min(tw - 1);
            let tv0 = ((v0 - 1.0).max(0.0) as usize / TILE_PX).min(th - 1);
            let tv1 = ((v1 + 1.0).max(0.0) as usize / TILE_PX).min(th - 1);
            // The rectangle of a slanted or near capsule is much larger than the capsule: keep a
            // tile only if the primitive reaches into the tile's frustum (its four side planes).
            for tv in tv0..=tv1 {
                let [top, bottom] = self.row_planes[tv];
                if p.shape.outside(top) || p.shape.outside(bottom) {
                    continue;
                }
                for tu in tu0..=tu1 {
                    let [left, right] = self.col_planes[tu];
                    if !p.shape.outside(left) && !p.shape.outside(right) {
                        self.tiles[tv * tw + tu].push(i as u16);
                    }
                }
            }
        }

        // The table plane in the camera frame: n_c·p = k (n_c = R_cw·e_z, k = h − (world_T_cam).z).
        let world_T_cam = cam_T_world.inverse();
        let n_c = V3::from_vector(&(cam_T_world.rotation * Vector3::z()));
        let table = self.config.table;
        let k_table = (table.height_m - world_T_cam.translation.z) as f32;
        let world_R_cam = world_T_cam.rotation.to_rotation_matrix();
        let r0 = V3::from_vector(&world_R_cam.matrix().row(0).transpose());
        let r1 = V3::from_vector(&world_R_cam.matrix().row(1).transpose());
        let (tx, ty) = (world_T_cam.translation.x as f32, world_T_cam.translation.y as f32);
        let [x_lo, x_hi] = table.x_range_m.map(|v| v as f32);
        let [y_lo, y_hi] = table.y_range_m.map(|v| v as f32);
        let inv_square = (1.0 / table.square_m.max(1e-3)) as f32;
        let light_w = Vector3::from(self.config.light_dir_world).normalize();
        let light_c = V3::from_vector(&(cam_T_world.rotation * light_w));
        let ambient = self.config.ambient as f32;
        let diffuse = 1.0 - ambient;
        let table_shade = ambient + diffuse * (light_w.z as f32).max(0.0);
        // The table is flat and lit from one direction: its two colours are constants.
        let table_rgb = table.rgb.map(|c| to_u8(rgb_f(c).map(|v| v * table_shade)));
        let background = self.config.background_rgb;
        let (n_x, r0_x, r1_x) = (n_c.x, r0.x, r1.x);

        let rgb = &mut frame.rgb;
        for tv in 0..th {
            let v_range = tv * TILE_PX..((tv + 1) * TILE_PX).min(h);
            for tu in 0..tw {
                let list = self.tiles[tv * tw + tu].as_slice();
                let u_range = tu * TILE_PX..((tu + 1) * TILE_PX).min(w);
                for v in v_range.clone() {
                    let y = self.ys[v];
                    // n_c·d, r0·d and r1·d are linear along a row: d = (x, y, 1).
                    let n_row = n_c.y * y + n_c.z;
                    let r0_row = r0.y * y + r0.z;
                    let r1_row = r1.y * y + r1.z;
                    let start = (v * w + u_range.start) * 3;
                    let row_px = &mut rgb[start..start + u_range.len() * 3];
                    let xs = &self.xs[u_range.clone()];
                    for (px, &x) in row_px.chunks_exact_mut(3).zip(xs) {
                        let mut best_t = f32::INFINITY;
                        let mut best = usize::MAX;
                        if !list.is_empty() {
                            let d = V3::new(x, y, 1.0);
                            let dd = d.dot(d);
                            for &pi in list {
                                let t = self.prims[pi as usize].shape.hit(d, dd);
                                if t >= near && t < best_t {
                                    best_t = t;
                                    best = pi as usize;
                                }
                            }
                        }
                        let denom = n_x * x + n_row;
                        if denom < -1e-6 {
                            let t = k_table / denom;
                            if t >= near && t < best_t {
                                let xw = t * (r0_x * x + r0_row) + tx;
                                let yw = t * (r1_x * x + r1_row) + ty;
                                if xw >= x_lo && xw <= x_hi && yw >= y_lo && yw <= y_hi {
                                    let check = (floor_i32(xw * inv_square) + floor_i32(yw * inv_square)) & 1;
                                    px.copy_from_slice(&table_rgb[check as usize]);
                                    continue;
                                }
                            }
                        }
                        if best == usize::MAX {
                            px.copy_from_slice(&background);
                            continue;
                        }
                        let prim = &self.prims[best];
                        let n = prim.shape.normal(V3::new(x, y, 1.0).scale(best_t));
                        let shade = ambient + diffuse * n.dot(light_c).max(0.0);
                        px.copy_from_slice(&to_u8(prim.rgb.map(|c| c * shade)));
                    }
                }
            }
        }
    }

    /// The scene's primitives in the camera frame at `poses`.
    fn build_prims(&mut self, cam_T_world: &Isometry3<f64>, poses: &ArmPoses) {
        self.prims.clear();
        let frames = [
            self.model.frames(&poses.q_rad[0], &self.config.world_T_base[0]),
            self.model.frames(&poses.q_rad[1], &self.config.world_T_base[1]),
        ];
        let posed = self.scene.posed_capsules(&frames, &poses.stroke_m);
        let to_cam = |p: &Point3<f64>| V3::from_point(&(cam_T_world * p));
        for arm in ArmSide::BOTH {
            for (body, c) in posed.capsules[arm.index()].iter().enumerate() {
                if c.radius_m <= 0.0 {
                    continue; // a model without fingers gives zero-radius placeholders
                }
                // Bodies 0..7 are links, 7 the gripper body, 8 and 9 the fingers.
                let rgb = if body >= 7 { self.config.gripper_rgb } else { self.config.link_rgb[body % 2] };
                self.prims.push(Prim {
                    shape: capsule(to_cam(&c.segment.a), to_cam(&c.segment.b), c.radius_m as f32),
                    rgb: rgb_f(rgb),
                });
            }
            let marker = frames[arm.index()].world_T(LinkId::Link6) * Point3::from(self.config.marker_link6_m);
            let c = to_cam(&marker);
            let r = self.config.marker_radius_m as f32;
            self.prims.push(Prim {
                shape: Shape::Sphere { c, cst: c.dot(c) - r * r, r },
                rgb: rgb_f(self.config.marker_rgb[arm.index()]),
            });
        }
        for object in &self.config.objects {
            let prim = match *object {
                SceneObject::Sphere { center_m, radius_m, rgb } => {
                    let c = to_cam(&Point3::from(center_m));
                    let r = radius_m as f32;
                    Prim { shape: Shape::Sphere { c, cst: c.dot(c) - r * r, r }, rgb: rgb_f(rgb) }
                }
                SceneObject::Box { center_m, half_extents_m, yaw_rad, rgb } => {
                    let world_R_box = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
                    let cam_R_box = cam_T_world.rotation * world_R_box;
                    let axes = [Vector3::x(), Vector3::y(), Vector3::z()].map(|a| V3::from_vector(&(cam_R_box * a)));
                    let c_cam = cam_T_world * Point3::from(center_m);
                    // The camera centre in box coordinates: Rᵀ(0 − c).
                    let o = cam_R_box.inverse() * (-c_cam.coords);
                    Prim {
                        shape: Shape::Box {
                            axes,
                            o_b: V3::from_vector(&o),
                            half: V3::from_vector(&Vector3::from(half_extents_m)),
                            c: V3::from_point(&c_cam),
                        },
                        rgb: rgb_f(rgb),
                    }
                }
            };
            self.prims.push(prim);
        }
    }
}

/// FNV-1a over bytes: a stable frame hash for determinism checks (the standard library's hasher
/// may change between Rust versions).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

// ---------------------------------------------------------------------------------------------------------------
// The camera
// ---------------------------------------------------------------------------------------------------------------

/// Where a synthetic camera gets the arms' poses.
pub trait ArmPoseSource: Send + Sync {
    /// The followers' joint angles and gripper strokes now, or why there are none.
    fn arm_poses(&self) -> Result<ArmPoses, String>;
}

impl ArmPoseSource for Mutex<World> {
    fn arm_poses(&self) -> Result<ArmPoses, String> {
        let world = self.lock().map_err(|_| "the simulated world's thread panicked".to_string())?;
        let arm =
            |name: ArmName| world.follower(name).ok_or_else(|| format!("the world has no {} follower", name.as_str()));
        let (left, right) = (arm(ArmName::Left)?, arm(ArmName::Right)?);
        Ok(ArmPoses { q_rad: [left.q_rad, right.q_rad], stroke_m: [left.stroke_m, right.stroke_m] })
    }
}

/// Fixed poses (tests, benches).
impl ArmPoseSource for ArmPoses {
    fn arm_poses(&self) -> Result<ArmPoses, String> {
        Ok(*self)
    }
}

/// One synthetic camera: renders its view of the source's poses at the configured fps on `clock`.
pub struct SyntheticCamera {
    camera: CameraName,
    renderer: SceneRenderer,
    source: Arc<dyn ArmPoseSource>,
    clock: Arc<dyn Clock>,
    period: Duration,
    next_due: Option<MonoTime>,
    sequence: u64,
    stopped: Arc<AtomicBool>,
}

impl fmt::Debug for SyntheticCamera {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SyntheticCamera")
            .field("camera", &self.camera)
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

impl SyntheticCamera {
    pub fn new(
        camera: CameraName,
        config: SyntheticSceneConfig,
        source: Arc<dyn ArmPoseSource>,
        clock: Arc<dyn Clock>,
    ) -> Result<SyntheticCamera, CameraError> {
        let period = Duration::from_secs_f64(1.0 / config.fps);
        let renderer = SceneRenderer::new(config)?;
        Ok(SyntheticCamera {
            camera,
            renderer,
            source,
            clock,
            period,
            next_due: None,
            sequence: 0,
            stopped: Arc::new(AtomicBool::new(false)),
        })
    }

    /// Set it to make the camera deliver nothing (the `camera_stop` fault): `next_frame` times out.
    pub fn stop_handle(&self) -> Arc<AtomicBool> {
        self.stopped.clone()
    }
}

impl Camera for SyntheticCamera {
    fn name(&self) -> CameraName {
        self.camera
    }

    fn resolution(&self) -> (u32, u32) {
        let i = self.renderer.config.views[self.camera.index()].intrinsics;
        (i.width_px, i.height_px)
    }

    fn next_frame(&mut self, frame: &mut CameraFrame, timeout: Duration) -> Result<(), CameraError> {
        let deadline = Instant::now() + timeout;
        loop {
            let now = self.clock.now();
            let due = *self.next_due.get_or_insert(now);
            if now >= due && !self.stopped.load(Ordering::Acquire) {
                let poses = self
                    .source
                    .arm_poses()
                    .map_err(|reason| CameraError::Disconnected { camera: self.camera, reason })?;
                self.renderer.render(self.camera, &poses, frame);
                frame.stamp = now;
                frame.sequence = self.sequence;
                self.sequence += 1;
                // Keep the frame grid; after a stall (a slow reader) start a new one instead of bursting.
                let next = due + self.period;
                self.next_due = Some(if next > now { next } else { now + self.period });
                return Ok(());
            }
            let wall_now = Instant::now();
            if wall_now >= deadline {
                return Err(CameraError::Timeout { camera: self.camera, waited: timeout });
            }
            // On the wall clock this sleeps until the frame is due; a simulated clock moves when
            // another thread advances it, so look again within a millisecond.
            let until_due = due.saturating_since(now).min(Duration::from_millis(1));
            std::thread::sleep(until_due.max(Duration::from_micros(50)).min(deadline - wall_now));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_hits_match_the_closed_form_on_the_axis() {
        // A capsule across the view at depth 1 m, radius 0.1: the centre ray hits at 0.9 m.
        let s = capsule(V3::new(-0.5, 0.0, 1.0), V3::new(0.5, 0.0, 1.0), 0.1);
        let d = V3::new(0.0, 0.0, 1.0);
        assert!((s.hit(d, 1.0) - 0.9).abs() < 1e-6);
        // Every hit lies on the surface: 0.1 from the axis segment (body and caps).
        for x in [0.0f32, 0.3, 0.45, 0.5, 0.55, 0.58] {
            let d = V3::new(x, 0.02, 1.0);
            let t = s.hit(d, d.dot(d));
            let p = d.scale(t);
            let on_axis = V3::new(p.x.clamp(-0.5, 0.5), 0.0, 1.0);
            let dist = p.sub(on_axis).dot(p.sub(on_axis)).sqrt();
            assert!((dist - 0.1).abs() < 1e-5, "ray x {x}: {dist} from the axis");
        }
        assert_eq!(s.hit(V3::new(0.7, 0.0, 1.0), 1.49), f32::INFINITY);
        // Along the axis: the first cap.
        let s = capsule(V3::new(0.0, 0.0, 1.0), V3::new(0.0, 0.0, 2.0), 0.1);
        assert!((s.hit(V3::new(0.0, 0.0, 1.0), 1.0) - 0.9).abs() < 1e-6);
        // A degenerate capsule is a sphere.
        assert!(matches!(capsule(V3::new(0.0, 0.0, 1.0), V3::new(0.0, 0.0, 1.0), 0.1), Shape::Sphere { .. }));
    }

    #[test]
    fn boxes_are_hit_on_their_near_face_with_its_normal() {
        let axes = [V3::new(1.0, 0.0, 0.0), V3::new(0.0, 1.0, 0.0), V3::new(0.0, 0.0, 1.0)];
        // Centre (0, 0, 2), half extents 0.5: o_b = −c.
        let b =
            Shape::Box { axes, o_b: V3::new(0.0, 0.0, -2.0), half: V3::new(0.5, 0.5, 0.5), c: V3::new(0.0, 0.0, 2.0) };
        let d = V3::new(0.0, 0.0, 1.0);
        let t = b.hit(d, 1.0);
        assert!((t - 1.5).abs() < 1e-6);
        assert_eq!(b.normal(d.scale(t)), V3::new(0.0, 0.0, -1.0));
        assert_eq!(b.hit(V3::new(1.0, 0.0, 1.0), 2.0), f32::INFINITY);
        let (lo, hi) = b.bounds();
        assert_eq!((lo, hi), (V3::new(-0.5, -0.5, 1.5), V3::new(0.5, 0.5, 2.5)));
    }

    #[test]
    fn look_at_uses_opencv_axes() {
        // Looking along world +x from above the origin: image right is world −y, image down world −z.
        let cam_T_world = look_at_cam_T_world([0.0, 0.0, 1.0], [1.0, 0.0, 1.0]);
        let p = cam_T_world * Point3::new(1.0, -0.1, 0.9);
        assert!((p.z - 1.0).abs() < 1e-12 && (p.x - 0.1).abs() < 1e-12 && (p.y - 0.1).abs() < 1e-12, "{p}");
    }

    #[test]
    fn bad_intrinsics_are_config_errors() {
        let mut config = SyntheticSceneConfig::default();
        config.views[1].intrinsics.fx_px = 0.0;
        let e = SceneRenderer::new(config).unwrap_err();
        assert_eq!(e.camera(), CameraName::LeftWrist);
        assert!(e.to_string().contains("fx_px"), "{e}");
    }
}
