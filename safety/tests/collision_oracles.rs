//! Capsule, plane and box distances against `parry3d-f64` (an independent exact oracle) and dense sampling;
//! witness points lie on their shapes and the normals point the right way.
#![allow(non_snake_case)] // frame names: world_T_box

mod common;

use common::Rng;
use hvla_safety::collision::geometry::{
    Capsule, OrientedBox, Plane, Segment, Separation, capsule_box, capsule_capsule, capsule_plane,
    closest_points_segment_segment,
};
use nalgebra::{Isometry3, Point3, Unit, Vector3};
use parry3d_f64::query;
use parry3d_f64::shape::{Cuboid, HalfSpace, Segment as PSegment};

const PAIRS: usize = 20_000;
const ORACLE_TOL_M: f64 = 1e-9;
const SAMPLING_TOL_M: f64 = 1e-4;
/// Segment samples for the dense check: spacing below 1e-4 m on the ≤ 1.8 m test segments.
const SAMPLES: usize = 20_001;

/// Random segments, with the awkward cases over-represented: parallel, point-like, crossing.
fn segment_pair(rng: &mut Rng) -> (Segment, Segment) {
    let s1 = Segment::new(rng.point(0.5), rng.point(0.5));
    let s2 = match rng.below(10) {
        0 => {
            // Exactly parallel, overlapping or not.
            let off = rng.vector(0.2);
            let (t0, t1) = (rng.range(-0.5, 1.5), rng.range(-0.5, 1.5));
            Segment::new(s1.at(t0) + off, s1.at(t1) + off)
        }
        1 => {
            // Nearly parallel.
            let off = rng.vector(0.1);
            Segment::new(s1.a + off + rng.vector(1e-7), s1.b + off + rng.vector(1e-7))
        }
        2 => {
            let p = rng.point(0.5);
            Segment::new(p, p)
        }
        3 => {
            // Crossing s1.
            let p = s1.at(rng.unit());
            let d = rng.unit_vector() * rng.range(0.01, 0.5);
            Segment::new(p - d, p + d * rng.range(0.1, 1.0))
        }
        _ => Segment::new(rng.point(0.5), rng.point(0.5)),
    };
    (s1, s2)
}

fn psegment(s: &Segment) -> PSegment {
    PSegment::new(s.a, s.b)
}

fn random_box(rng: &mut Rng) -> OrientedBox {
    OrientedBox {
        world_T_box: rng.isometry(0.3),
        half_extents_m: Vector3::new(rng.range(0.02, 0.3), rng.range(0.02, 0.3), rng.range(0.02, 0.3)),
    }
}

fn random_plane(rng: &mut Rng) -> Plane {
    Plane { normal: Unit::new_normalize(rng.unit_vector()), offset_m: rng.range(-0.3, 0.3) }
}

fn parry_plane(plane: &Plane) -> (Isometry3<f64>, HalfSpace) {
    let pos = Isometry3::translation(
        plane.normal.x * plane.offset_m,
        plane.normal.y * plane.offset_m,
        plane.normal.z * plane.offset_m,
    );
    (pos, HalfSpace::new(plane.normal))
}

fn point_box_distance(p: &Point3<f64>, obb: &OrientedBox) -> f64 {
    let l = obb.world_T_box.inverse_transform_point(p);
    let h = obb.half_extents_m;
    let c = Point3::new(l.x.clamp(-h.x, h.x), l.y.clamp(-h.y, h.y), l.z.clamp(-h.z, h.z));
    (l - c).norm()
}

/// The witnesses are where they claim to be: p_a on a's axis, and d consistent with them.
fn assert_witnesses(sep: &Separation, a: &Capsule, r_b: f64) {
    assert!((a.segment.closest_point(&sep.p_a) - sep.p_a).norm() < 1e-12);
    assert!((sep.normal.norm() - 1.0).abs() < 1e-12);
    let core = (sep.p_a - sep.p_b).norm();
    assert!((core - a.radius_m - r_b - sep.distance_m).abs() < 1e-12 || sep.distance_m < -a.radius_m - r_b);
}

/// Moving a along −n by ε lowers d by at least ε (exactly ε for a plane); along +n never lowers it.
fn assert_normal_direction(sep: &Separation, a: &Capsule, recompute: &dyn Fn(&Capsule) -> Separation, exact: bool) {
    let eps = 1e-5;
    let shift = |s: f64| Capsule::new(a.segment.a + sep.normal * s, a.segment.b + sep.normal * s, a.radius_m);
    let closer = recompute(&shift(-eps)).distance_m;
    assert!(closer <= sep.distance_m - eps + 1e-12, "{} -> {}", sep.distance_m, closer);
    if exact {
        assert!((closer - (sep.distance_m - eps)).abs() < 1e-12);
    }
    let farther = recompute(&shift(eps)).distance_m;
    assert!(farther >= sep.distance_m - 1e-12, "{} -> {}", sep.distance_m, farther);
}

/// min over s of dist(s1(s), s2) by ternary search: that function is convex in s, so this converges to the
/// true minimum whatever the geometry (parallel or not), to rounding level after 200 steps.
fn refined_segment_distance(s1: &Segment, s2: &Segment) -> f64 {
    let f = |t: f64| {
        let p = s1.at(t);
        (s2.closest_point(&p) - p).norm()
    };
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..200 {
        let m1 = lo + (hi - lo) / 3.0;
        let m2 = hi - (hi - lo) / 3.0;
        if f(m1) <= f(m2) { hi = m2 } else { lo = m1 }
    }
    f(0.5 * (lo + hi)).min(f(0.0)).min(f(1.0))
}

fn angle_between(s1: &Segment, s2: &Segment) -> f64 {
    let (d1, d2) = (s1.b - s1.a, s2.b - s2.a);
    if d1.norm() < 1e-9 || d2.norm() < 1e-9 {
        return std::f64::consts::FRAC_PI_2;
    }
    let c = d1.dot(&d2).abs() / (d1.norm() * d2.norm());
    c.min(1.0).acos()
}

#[test]
fn capsule_capsule_matches_parry() {
    let mut rng = Rng::new(0x7061_7272_795f_7373);
    let id = Isometry3::identity();
    let mut worst = 0.0_f64;
    let mut parry_inexact = 0;
    for _ in 0..PAIRS {
        let (s1, s2) = segment_pair(&mut rng);
        let (r1, r2) = (rng.range(0.0, 0.05), rng.range(0.0, 0.05));
        let a = Capsule { segment: s1, radius_m: r1 };
        let b = Capsule { segment: s2, radius_m: r2 };
        let sep = capsule_capsule(&a, &b, None);
        let oracle = query::distance(&id, &psegment(&s1), &id, &psegment(&s2)).unwrap();
        let core = sep.distance_m + r1 + r2;
        let refined = refined_segment_distance(&s1, &s2);
        assert!((core - refined).abs() < 1e-12, "{s1:?} {s2:?}: {core} vs refined {refined}");
        if (core - oracle).abs() >= ORACLE_TOL_M {
            // parry treats nearly parallel segments as parallel (absolute threshold on the normal equations'
            // determinant) and then returns a pair slightly above the minimum; ours is below it, and equal to
            // the refined minimum just checked.
            assert!(core < oracle && angle_between(&s1, &s2) < 1e-5, "{s1:?} {s2:?}: {core} vs {oracle}");
            parry_inexact += 1;
        } else {
            worst = worst.max((core - oracle).abs());
        }
        assert_witnesses(&sep, &a, r2);
        assert!((s2.closest_point(&sep.p_b) - sep.p_b).norm() < 1e-12);
        if core > 1e-6 {
            assert_normal_direction(&sep, &a, &|moved| capsule_capsule(moved, &b, None), false);
        }
    }
    println!(
        "capsule–capsule vs parry over {PAIRS} pairs: worst {worst:.2e} m; {parry_inexact} nearly parallel pairs \
         where parry is above the refined minimum and ours is not"
    );
    assert!(parry_inexact < PAIRS / 20, "{parry_inexact}");
}

#[test]
fn capsule_plane_matches_parry() {
    let mut rng = Rng::new(0x7061_7272_795f_7068);
    let id = Isometry3::identity();
    let mut worst = 0.0_f64;
    for _ in 0..PAIRS {
        let plane = random_plane(&mut rng);
        let s = Segment::new(rng.point(0.5), rng.point(0.5));
        let a = Capsule { segment: s, radius_m: rng.range(0.0, 0.05) };
        let sep = capsule_plane(&a, &plane);
        let (pos, half_space) = parry_plane(&plane);
        let oracle = query::distance(&pos, &half_space, &id, &psegment(&s)).unwrap();
        let signed = sep.distance_m + a.radius_m;
        // parry reports 0 for penetration, where ours is the (negative) depth of the deepest end.
        worst = worst.max((signed.max(0.0) - oracle).abs());
        assert!((signed.max(0.0) - oracle).abs() < ORACLE_TOL_M, "{signed} vs {oracle}");
        assert_witnesses(&sep, &a, 0.0);
        assert!(plane.signed_distance(&sep.p_b).abs() < 1e-12);
        assert_eq!(sep.normal, plane.normal.into_inner());
        assert_normal_direction(&sep, &a, &|moved| capsule_plane(moved, &plane), true);
    }
    println!("capsule–plane vs parry over {PAIRS} pairs: worst {worst:.2e} m");
}

#[test]
fn capsule_box_matches_parry() {
    let mut rng = Rng::new(0x7061_7272_795f_6278);
    let id = Isometry3::identity();
    let mut worst = 0.0_f64;
    let mut overlapping = 0;
    for _ in 0..PAIRS {
        let obb = random_box(&mut rng);
        let s = Segment::new(rng.point(0.6), rng.point(0.6));
        let a = Capsule { segment: s, radius_m: rng.range(0.0, 0.05) };
        let sep = capsule_box(&a, &obb, None);
        let cuboid = Cuboid::new(obb.half_extents_m);
        let oracle = query::distance(&obb.world_T_box, &cuboid, &id, &psegment(&s)).unwrap();
        let core = sep.distance_m + a.radius_m;
        worst = worst.max((core - oracle).abs());
        assert!((core - oracle).abs() < ORACLE_TOL_M, "{s:?} {obb:?}: {core} vs {oracle}");
        assert_witnesses(&sep, &a, 0.0);
        // p_b is on the box: inside or on its surface (exactly the surface when disjoint).
        assert!(point_box_distance(&sep.p_b, &obb) < 1e-12);
        if core > 1e-6 {
            assert_normal_direction(&sep, &a, &|moved| capsule_box(moved, &obb, None), false);
        } else {
            overlapping += 1;
        }
    }
    assert!(overlapping > 100, "the sample must exercise overlap: {overlapping}");
    println!("capsule–box vs parry over {PAIRS} pairs: worst {worst:.2e} m ({overlapping} overlapping)");
}

#[test]
fn distances_match_dense_sampling() {
    let mut rng = Rng::new(0x6465_6e73_6521);
    for _ in 0..300 {
        let (s1, s2) = segment_pair(&mut rng);
        let obb = random_box(&mut rng);
        let plane = random_plane(&mut rng);
        let (mut seg_min, mut box_min, mut plane_min) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for k in 0..SAMPLES {
            let p = s1.at(k as f64 / (SAMPLES - 1) as f64);
            seg_min = seg_min.min((s2.closest_point(&p) - p).norm());
            box_min = box_min.min(point_box_distance(&p, &obb));
            plane_min = plane_min.min(plane.signed_distance(&p));
        }
        let a = Capsule { segment: s1, radius_m: 0.0 };
        for (exact, sampled) in [
            (closest_points_segment_segment(&s1, &s2).distance_m, seg_min),
            (capsule_box(&a, &obb, None).distance_m, box_min),
            (capsule_plane(&a, &plane).distance_m, plane_min),
        ] {
            // Never above a sampled pair, never far below the best one.
            assert!(exact <= sampled + 1e-12, "{exact} > {sampled}");
            assert!(sampled - exact < SAMPLING_TOL_M, "{exact} vs {sampled}");
        }
    }
}

#[test]
fn coincident_witnesses_take_the_previous_normal() {
    let x = Capsule::new(Point3::new(-1.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), 0.02);
    let y = Capsule::new(Point3::new(0.0, -1.0, 0.0), Point3::new(0.0, 1.0, 0.0), 0.03);
    let previous = Vector3::new(0.0, 0.0, -1.0);
    let sep = capsule_capsule(&x, &y, Some(previous));
    assert_eq!(sep.normal, previous);
    assert!((sep.distance_m + 0.05).abs() < 1e-15);
    // Without history: a unit vector all the same.
    assert!((capsule_capsule(&x, &y, None).normal.norm() - 1.0).abs() < 1e-12);

    let obb = OrientedBox { world_T_box: Isometry3::identity(), half_extents_m: Vector3::new(0.1, 0.1, 0.1) };
    let inside = Capsule::new(Point3::new(0.0, 0.0, 0.05), Point3::new(0.0, 0.0, 0.08), 0.01);
    let sep = capsule_box(&inside, &obb, Some(previous));
    assert_eq!(sep.normal, previous);
    assert!((sep.distance_m + 0.01).abs() < 1e-15);
    // Without history: the outward normal of the nearest face (+z here).
    assert_eq!(capsule_box(&inside, &obb, None).normal, Vector3::z());
}
