//! Exact closest points between segments, planes and boxes: the primitives under the capsule distances.
//!
//! A capsule is a segment with a radius, so every capsule query is a segment query followed by
//! d = ‖p_a − p_b‖ − r_a − r_b. All functions are closed-form (no iteration, no tolerance loop), allocation-free
//! and work on `f64`; their results are checked against `parry3d-f64` and dense sampling in the tests.

use nalgebra::{Isometry3, Point3, Unit, Vector3};

/// Below this squared length (m²) a segment is treated as a point.
const DEGENERATE_LEN2_M2: f64 = 1e-24;

/// A segment from `a` to `b` (possibly a single point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// First end.
    pub a: Point3<f64>,
    /// Second end.
    pub b: Point3<f64>,
}

impl Segment {
    /// The segment from `a` to `b`.
    pub const fn new(a: Point3<f64>, b: Point3<f64>) -> Self {
        Self { a, b }
    }

    /// The point at parameter `t` ∈ [0, 1].
    pub fn at(&self, t: f64) -> Point3<f64> {
        self.a + (self.b - self.a) * t
    }

    /// The segment moved by `iso`.
    pub fn transformed(&self, iso: &Isometry3<f64>) -> Self {
        Self::new(iso * self.a, iso * self.b)
    }

    /// Parameter of the point of the segment closest to `p`.
    pub fn closest_parameter(&self, p: &Point3<f64>) -> f64 {
        let d = self.b - self.a;
        let len2 = d.norm_squared();
        if len2 <= DEGENERATE_LEN2_M2 {
            return 0.0;
        }
        ((p - self.a).dot(&d) / len2).clamp(0.0, 1.0)
    }

    /// The point of the segment closest to `p`.
    pub fn closest_point(&self, p: &Point3<f64>) -> Point3<f64> {
        self.at(self.closest_parameter(p))
    }
}

/// A capsule: every point within `radius_m` of a segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capsule {
    /// The axis.
    pub segment: Segment,
    /// Radius, m.
    pub radius_m: f64,
}

impl Capsule {
    /// The capsule around `a`–`b` with radius `radius_m`.
    pub const fn new(a: Point3<f64>, b: Point3<f64>, radius_m: f64) -> Self {
        Self { segment: Segment::new(a, b), radius_m }
    }

    /// The capsule moved by `iso`.
    pub fn transformed(&self, iso: &Isometry3<f64>) -> Self {
        Self { segment: self.segment.transformed(iso), radius_m: self.radius_m }
    }
}

/// A plane `normal · x = offset_m`; the solid side (the table, the outside of a workspace face) is
/// `normal · x < offset_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal, pointing to the free side.
    pub normal: Unit<Vector3<f64>>,
    /// Offset along the normal, m.
    pub offset_m: f64,
}

impl Plane {
    /// The plane through `point` with free-side normal `normal`.
    pub fn through(point: &Point3<f64>, normal: Unit<Vector3<f64>>) -> Self {
        Self { normal, offset_m: normal.dot(&point.coords) }
    }

    /// Signed distance of `p` (positive on the free side), m.
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset_m
    }

    /// The plane moved by `iso`.
    pub fn transformed(&self, iso: &Isometry3<f64>) -> Self {
        let normal = iso.rotation * self.normal;
        let point = iso * Point3::from(self.normal.into_inner() * self.offset_m);
        Self::through(&point, normal)
    }
}

/// A solid box: `world_T_box` places its centre and axes, `half_extents_m` its size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientedBox {
    /// The box frame (centre, axes) in the world.
    pub world_T_box: Isometry3<f64>,
    /// Half the edge length along each box axis, m.
    pub half_extents_m: Vector3<f64>,
}

/// Closest points between two shapes' cores (segment axes, plane, box surface).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoints {
    /// Witness on the first shape.
    pub p_a: Point3<f64>,
    /// Witness on the second shape.
    pub p_b: Point3<f64>,
    /// ‖p_a − p_b‖ (0 when the cores overlap), or the signed distance for planes, m.
    pub distance_m: f64,
}

/// Exact closest points between two segments.
///
/// f(s, t) = ‖s1(s) − s2(t)‖² is a convex quadratic on [0, 1]². For non-parallel axes its stationary point,
/// when inside the square, is the minimum; otherwise the minimum lies on the square's boundary, i.e. an end of
/// one segment against the other segment, and the closest of those four exact candidates is it. (Near-)parallel
/// axes, where the 2×2 system is ill-conditioned, always have an end among the optimal pairs.
pub fn closest_points_segment_segment(s1: &Segment, s2: &Segment) -> ClosestPoints {
    let d1 = s1.b - s1.a;
    let d2 = s2.b - s2.a;
    let r = s1.a - s2.a;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let b = d1.dot(&d2);
    let c = d1.dot(&r);
    let f = d2.dot(&r);
    let a_ok = a > DEGENERATE_LEN2_M2;
    let e_ok = e > DEGENERATE_LEN2_M2;

    if a_ok && e_ok {
        let denom = a * e - b * b;
        if denom > 1e-12 * a * e {
            let s = (b * f - c * e) / denom;
            let t = (a * f - b * c) / denom;
            if (0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t) {
                return pair(s1.at(s), s2.at(t));
            }
        }
    }

    // Boundary: (s, t) for each end against the other segment, compared by squared length of r + s·d1 − t·d2.
    let t_of = |num: f64| if e_ok { (num / e).clamp(0.0, 1.0) } else { 0.0 };
    let s_of = |num: f64| if a_ok { (num / a).clamp(0.0, 1.0) } else { 0.0 };
    let candidates = [(0.0, t_of(f)), (1.0, t_of(f + b)), (s_of(-c), 0.0), (s_of(b - c), 1.0)];
    let mut best = (0.0, 0.0);
    let mut best_d2 = f64::INFINITY;
    for (s, t) in candidates {
        let d2_st = (r + d1 * s - d2 * t).norm_squared();
        if d2_st < best_d2 {
            best_d2 = d2_st;
            best = (s, t);
        }
    }
    pair(s1.at(best.0), s2.at(best.1))
}

fn pair(p_a: Point3<f64>, p_b: Point3<f64>) -> ClosestPoints {
    ClosestPoints { p_a, p_b, distance_m: (p_a - p_b).norm() }
}

/// The point of a segment deepest towards the solid side of a plane, its foot on the plane, and its signed
/// distance (negative when the segment crosses into the solid side).
///
/// When both ends are equally deep (a segment parallel to the plane) the first end is the witness: every point
/// is equally close, and a fixed choice keeps the witness from jumping between ticks.
pub fn closest_points_segment_plane(s: &Segment, plane: &Plane) -> ClosestPoints {
    let da = plane.signed_distance(&s.a);
    let db = plane.signed_distance(&s.b);
    let (p, d) = if db < da { (s.b, db) } else { (s.a, da) };
    ClosestPoints { p_a: p, p_b: p - plane.normal.into_inner() * d, distance_m: d }
}

/// Closest point of the solid axis-aligned box [−h, h] to `p` (p itself when inside).
fn clamp_to_box(p: &Point3<f64>, h: &Vector3<f64>) -> Point3<f64> {
    Point3::new(p.x.clamp(-h.x, h.x), p.y.clamp(-h.y, h.y), p.z.clamp(-h.z, h.z))
}

/// The sub-interval [t0, t1] of [0, 1] where the segment lies inside the box [−h, h], if any (slab clipping).
fn segment_box_overlap(s: &Segment, h: &Vector3<f64>) -> Option<(f64, f64)> {
    let d = s.b - s.a;
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for k in 0..3 {
        let (o, dk, hk) = (s.a[k], d[k], h[k]);
        if dk.abs() <= 1e-300 {
            if o < -hk || o > hk {
                return None;
            }
        } else {
            let (mut ta, mut tb) = ((-hk - o) / dk, (hk - o) / dk);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
    }
    Some((t0, t1))
}

/// Exact closest points between a segment and a solid box (witness `p_a` on the segment, `p_b` on the box).
///
/// Overlapping case (slab clipping finds a part of the segment inside): distance 0, both witnesses at the
/// middle of that part. Disjoint case: in the box frame, dist²(s(t), box) = Σₖ (xₖ(t) − clamp(xₖ(t)))² is
/// piecewise quadratic in t, the pieces split where a coordinate crosses a face plane (≤ 6 breakpoints). Each
/// piece's quadratic is minimized in closed form on its interval, so the smallest of the ≤ 7 piece minima is
/// the exact minimum.
pub fn closest_points_segment_box(s: &Segment, obb: &OrientedBox) -> ClosestPoints {
    let local =
        Segment::new(obb.world_T_box.inverse_transform_point(&s.a), obb.world_T_box.inverse_transform_point(&s.b));
    let h = obb.half_extents_m;
    let best = if let Some((t0, t1)) = segment_box_overlap(&local, &h) {
        let p = local.at(0.5 * (t0 + t1));
        ClosestPoints { p_a: p, p_b: p, distance_m: 0.0 }
    } else {
        closest_points_segment_box_disjoint(&local, &h)
    };
    ClosestPoints { p_a: obb.world_T_box * best.p_a, p_b: obb.world_T_box * best.p_b, distance_m: best.distance_m }
}

/// The disjoint case of [`closest_points_segment_box`], in the box frame.
fn closest_points_segment_box_disjoint(local: &Segment, h: &Vector3<f64>) -> ClosestPoints {
    let p0 = local.a.coords;
    let d = local.b - local.a;
    // Breakpoints in (0, 1), plus both ends, sorted.
    let mut ts = [0.0_f64; 8];
    let mut n = 1;
    for k in 0..3 {
        if d[k] != 0.0 {
            for plane in [-h[k], h[k]] {
                let t = (plane - p0[k]) / d[k];
                if t > 0.0 && t < 1.0 {
                    ts[n] = t;
                    n += 1;
                }
            }
        }
    }
    ts[n] = 1.0;
    n += 1;
    ts[..n].sort_unstable_by(f64::total_cmp);

    let mut best_t = 0.0;
    let mut best_d2 = f64::INFINITY;
    for w in ts[..n].windows(2) {
        let (lo, hi) = (w[0], w[1]);
        // Which side of the box each coordinate is on is fixed inside the piece: read it at the middle.
        let mid = 0.5 * (lo + hi);
        let (mut qa, mut qb) = (0.0, 0.0);
        for k in 0..3 {
            let x = p0[k] + mid * d[k];
            let o = if x > h[k] {
                p0[k] - h[k]
            } else if x < -h[k] {
                p0[k] + h[k]
            } else {
                continue;
            };
            // (o + t·dₖ)² = o² + 2·o·dₖ·t + dₖ²·t²
            qa += d[k] * d[k];
            qb += o * d[k];
        }
        let t = if qa > 0.0 { (-qb / qa).clamp(lo, hi) } else { lo };
        let p = local.at(t);
        let d2 = (p - clamp_to_box(&p, h)).norm_squared();
        if d2 < best_d2 {
            best_d2 = d2;
            best_t = t;
        }
    }
    let p = local.at(best_t);
    pair(p, clamp_to_box(&p, h))
}

/// The outward unit normal of the box face nearest to `p_world` (used to orient a penetrating witness pair
/// when no earlier normal is known).
pub fn nearest_face_normal(obb: &OrientedBox, p_world: &Point3<f64>) -> Vector3<f64> {
    let p = obb.world_T_box.inverse_transform_point(p_world);
    let h = obb.half_extents_m;
    let mut best_axis = 0;
    let mut best_gap = f64::INFINITY;
    for k in 0..3 {
        let gap = h[k] - p[k].abs();
        if gap < best_gap {
            best_gap = gap;
            best_axis = k;
        }
    }
    let mut n = Vector3::zeros();
    n[best_axis] = if p[best_axis] >= 0.0 { 1.0 } else { -1.0 };
    obb.world_T_box.rotation * n
}

/// Below this witness separation (m) the normal is taken from the previous tick (SPEC §5).
pub const NORMAL_FALLBACK_M: f64 = 1e-9;

/// The separation of two capsules (or a capsule and an environment item) as the projection needs it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Separation {
    /// Witness on the first capsule's axis.
    pub p_a: Point3<f64>,
    /// Witness on the second shape's core (axis, plane, box surface).
    pub p_b: Point3<f64>,
    /// Unit normal from b towards a: d grows when a moves along it.
    pub normal: Vector3<f64>,
    /// Surface distance d = ‖p_a − p_b‖ − r_a − r_b (for planes: signed, negative inside the solid side), m.
    pub distance_m: f64,
}

/// (p_a − p_b) normalized; when the witnesses coincide (‖p_a − p_b‖ < [`NORMAL_FALLBACK_M`]), the previous
/// normal, else `guess`, else +z.
pub fn normal_or_fallback(
    p_a: &Point3<f64>,
    p_b: &Point3<f64>,
    previous: Option<Vector3<f64>>,
    guess: impl FnOnce() -> Vector3<f64>,
) -> Vector3<f64> {
    let d = p_a - p_b;
    let len = d.norm();
    if len >= NORMAL_FALLBACK_M {
        return d / len;
    }
    if let Some(n) = previous {
        return n;
    }
    let g = guess();
    let gl = g.norm();
    if gl > 1e-12 { g / gl } else { Vector3::z() }
}

/// Exact separation of two capsules. `previous_normal` orients axes that touch or cross.
pub fn capsule_capsule(a: &Capsule, b: &Capsule, previous_normal: Option<Vector3<f64>>) -> Separation {
    let cp = closest_points_segment_segment(&a.segment, &b.segment);
    let normal = normal_or_fallback(&cp.p_a, &cp.p_b, previous_normal, || a.segment.at(0.5) - b.segment.at(0.5));
    Separation { p_a: cp.p_a, p_b: cp.p_b, normal, distance_m: cp.distance_m - a.radius_m - b.radius_m }
}

/// Exact separation of a capsule from the free side of a plane; the normal is the plane's.
pub fn capsule_plane(a: &Capsule, plane: &Plane) -> Separation {
    let cp = closest_points_segment_plane(&a.segment, plane);
    Separation { p_a: cp.p_a, p_b: cp.p_b, normal: plane.normal.into_inner(), distance_m: cp.distance_m - a.radius_m }
}

/// Exact separation of a capsule from a solid box. `previous_normal` orients an axis that enters the box
/// (then d = −r); without one, the outward normal of the nearest face does.
pub fn capsule_box(a: &Capsule, obb: &OrientedBox, previous_normal: Option<Vector3<f64>>) -> Separation {
    let cp = closest_points_segment_box(&a.segment, obb);
    let normal = normal_or_fallback(&cp.p_a, &cp.p_b, previous_normal, || nearest_face_normal(obb, &cp.p_a));
    Separation { p_a: cp.p_a, p_b: cp.p_b, normal, distance_m: cp.distance_m - a.radius_m }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn consider(best: &mut ClosestPoints, candidate: ClosestPoints) {
        if candidate.distance_m < best.distance_m {
            *best = candidate;
        }
    }

    /// The 12 edges of the box [−h, h].
    fn box_edges(h: &Vector3<f64>) -> [Segment; 12] {
        let v = |sx: f64, sy: f64, sz: f64| Point3::new(sx * h.x, sy * h.y, sz * h.z);
        let mut edges = [Segment::new(Point3::origin(), Point3::origin()); 12];
        let mut n = 0;
        for (s1, s2) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            edges[n] = Segment::new(v(-1.0, s1, s2), v(1.0, s1, s2));
            edges[n + 1] = Segment::new(v(s1, -1.0, s2), v(s1, 1.0, s2));
            edges[n + 2] = Segment::new(v(s1, s2, -1.0), v(s1, s2, 1.0));
            n += 3;
        }
        edges
    }

    /// A second exact method for the disjoint case: an end against the box, or the segment against one of the
    /// 12 edges (a witness inside a face with the segment's witness inside the segment means the segment is
    /// parallel to the face and can slide to an end or over an edge at the same distance).
    fn segment_box_by_edges(local: &Segment, h: &Vector3<f64>) -> ClosestPoints {
        let mut best = pair(local.a, clamp_to_box(&local.a, h));
        consider(&mut best, pair(local.b, clamp_to_box(&local.b, h)));
        for edge in box_edges(h) {
            consider(&mut best, closest_points_segment_segment(local, &edge));
        }
        best
    }

    #[test]
    fn piecewise_box_distance_equals_the_edge_method() {
        let mut state = 0x1234_5678_u64;
        let mut unit = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut disjoint = 0;
        for _ in 0..20_000 {
            let h = Vector3::new(0.05 + unit().abs(), 0.05 + unit().abs(), 0.05 + unit().abs()) * 0.4;
            let s = Segment::new(Point3::new(unit(), unit(), unit()), Point3::new(unit(), unit(), unit()));
            if segment_box_overlap(&s, &h).is_some() {
                continue;
            }
            disjoint += 1;
            let a = closest_points_segment_box_disjoint(&s, &h);
            let b = segment_box_by_edges(&s, &h);
            assert!((a.distance_m - b.distance_m).abs() < 1e-14, "{s:?} {h:?}: {} vs {}", a.distance_m, b.distance_m);
        }
        assert!(disjoint > 5_000);
    }

    fn seg(a: [f64; 3], b: [f64; 3]) -> Segment {
        Segment::new(Point3::from(a), Point3::from(b))
    }

    #[test]
    fn crossing_and_parallel_segments() {
        let c = closest_points_segment_segment(
            &seg([-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
            &seg([0.0, -1.0, 0.5], [0.0, 1.0, 0.5]),
        );
        assert!((c.distance_m - 0.5).abs() < 1e-15);
        assert!((c.p_a - Point3::origin()).norm() < 1e-15);
        let p = closest_points_segment_segment(
            &seg([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
            &seg([0.5, 0.2, 0.0], [2.0, 0.2, 0.0]),
        );
        assert!((p.distance_m - 0.2).abs() < 1e-15);
        let pt = closest_points_segment_segment(
            &seg([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            &seg([1.0, -1.0, 0.0], [1.0, 1.0, 0.0]),
        );
        assert!((pt.distance_m - 1.0).abs() < 1e-15);
    }

    #[test]
    fn segment_box_overlap_and_edge_case() {
        let obb = OrientedBox { world_T_box: Isometry3::identity(), half_extents_m: Vector3::new(1.0, 1.0, 1.0) };
        let inside = closest_points_segment_box(&seg([-2.0, 0.0, 0.0], [2.0, 0.0, 0.0]), &obb);
        assert_eq!(inside.distance_m, 0.0);
        // Parallel to the top face, overhanging both sides: the optimum is over the face interior.
        let over = closest_points_segment_box(&seg([-3.0, 0.0, 1.5], [3.0, 0.0, 1.5]), &obb);
        assert!((over.distance_m - 0.5).abs() < 1e-15);
        let plane = Plane::through(&Point3::origin(), Vector3::z_axis());
        let c = closest_points_segment_plane(&seg([0.0, 0.0, 1.0], [0.0, 0.0, -0.5]), &plane);
        assert_eq!(c.distance_m, -0.5);
        assert_eq!(c.p_b, Point3::origin());
    }
}
