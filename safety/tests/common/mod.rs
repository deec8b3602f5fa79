//! Shared helpers for the safety integration tests: a seeded generator and model loading.
#![allow(dead_code)]

use hvla_safety::kinematics::{ArmModel, JOINT_COUNT, KinematicsConfig, ZeroVariant, bundled_urdf_path};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// SplitMix64: tiny, seeded, deterministic, so every run tests the same configurations.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    pub fn vector(&mut self, half: f64) -> Vector3<f64> {
        Vector3::new(self.range(-half, half), self.range(-half, half), self.range(-half, half))
    }

    pub fn point(&mut self, half: f64) -> Point3<f64> {
        Point3::from(self.vector(half))
    }

    pub fn unit_vector(&mut self) -> Vector3<f64> {
        loop {
            let v = self.vector(1.0);
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return v / n;
            }
        }
    }

    pub fn isometry(&mut self, half: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.vector(half)),
            UnitQuaternion::from_scaled_axis(self.unit_vector() * self.range(0.0, std::f64::consts::PI)),
        )
    }

    /// A joint vector inside the model's limits, widened by `margin_rad` on each side.
    pub fn joints(&mut self, model: &ArmModel, margin_rad: f64) -> [f64; JOINT_COUNT] {
        let l = model.limits();
        std::array::from_fn(|i| self.range(l.lower_rad[i] - margin_rad, l.upper_rad[i] + margin_rad))
    }
}

pub fn model(variant: ZeroVariant) -> ArmModel {
    ArmModel::from_urdf_file(bundled_urdf_path(), variant, &KinematicsConfig::default())
        .expect("the project URDF asset loads")
}
