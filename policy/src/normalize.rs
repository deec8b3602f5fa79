//! q01/q99 normalization with masks, and un-normalization with gripper thresholding (CogACT's BOUNDS_Q99, `hvla-model.md` §1.6).
//!
//! Normalize, where the mask is true: `a_n = clip(2·(a − q01)/(q99 − q01 + 1e-8) − 1, −1, 1)`;
//! dimensions whose recorded min equals max are forced to 0; unmasked dimensions pass through.
//! Un-normalize: clip every dimension to [−1, 1]; binarize each gripper index (`< threshold` → 0,
//! else 1); where the mask is true, `a = ½(a_n + 1)(q99 − q01) + q01`. The grippers are never
//! normalized (their mask is false), so they stay absolute 0/1.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::{ACTION_DIM, DualVector};

/// CogACT's epsilon in the normalization denominator (kept so parity with training is exact).
pub const NORM_EPS: f64 = 1e-8;

/// Statistics for one 14-D quantity (state, key-action or action), as the contract stores them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormStats {
    /// 1st percentile per dimension.
    pub q01: [f64; ACTION_DIM],
    /// 99th percentile per dimension.
    pub q99: [f64; ACTION_DIM],
    /// Which dimensions are normalized (false for the grippers).
    pub mask: [bool; ACTION_DIM],
    /// Recorded minimum per dimension; with `max`, marks the constant dimensions (forced to 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<[f64; ACTION_DIM]>,
    /// Recorded maximum per dimension.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<[f64; ACTION_DIM]>,
}

/// Statistics that cannot be used.
#[derive(Clone, Debug, PartialEq)]
pub enum NormError {
    /// A statistic is NaN or infinite.
    NonFinite { what: &'static str, index: usize, value: f64 },
    /// q01 > q99 on a masked dimension.
    Inverted { index: usize, q01: f64, q99: f64 },
    /// Only one of `min` / `max` given.
    MinMaxPair,
    /// A gripper dimension is masked (would be normalized), though grippers stay absolute 0/1.
    GripperMasked { index: usize },
}

impl fmt::Display for NormError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NormError::NonFinite { what, index, value } => {
                write!(f, "{what}[{index}] = {value} is not finite; regenerate the statistics from the dataset")
            }
            NormError::Inverted { index, q01, q99 } => {
                write!(f, "q01[{index}] = {q01} is above q99[{index}] = {q99}; the statistics are corrupt or swapped")
            }
            NormError::MinMaxPair => write!(f, "give both `min` and `max`, or neither"),
            NormError::GripperMasked { index } => write!(
                f,
                "mask[{index}] is true but index {index} is a gripper; grippers are not normalized \
                 (set it to false, or fix the gripper indices)"
            ),
        }
    }
}

impl std::error::Error for NormError {}

impl NormStats {
    /// Checks the statistics: finite, q01 ≤ q99 where masked, min/max paired, grippers unmasked.
    pub fn validate(&self, gripper_indices: &[usize]) -> Result<(), NormError> {
        let arrays: [(&'static str, Option<&[f64; ACTION_DIM]>); 4] = [
            ("q01", Some(&self.q01)),
            ("q99", Some(&self.q99)),
            ("min", self.min.as_ref()),
            ("max", self.max.as_ref()),
        ];
        for (what, values) in arrays {
            if let Some(values) = values {
                for (index, &value) in values.iter().enumerate() {
                    if !value.is_finite() {
                        return Err(NormError::NonFinite { what, index, value });
                    }
                }
            }
        }
        if self.min.is_some() != self.max.is_some() {
            return Err(NormError::MinMaxPair);
        }
        for i in 0..ACTION_DIM {
            if self.mask[i] && self.q01[i] > self.q99[i] {
                return Err(NormError::Inverted { index: i, q01: self.q01[i], q99: self.q99[i] });
            }
        }
        for &g in gripper_indices {
            if g < ACTION_DIM && self.mask[g] {
                return Err(NormError::GripperMasked { index: g });
            }
        }
        Ok(())
    }

    /// Whether dimension `i` was constant in the data (min == max): normalized to 0.
    fn constant(&self, i: usize) -> bool {
        match (&self.min, &self.max) {
            (Some(min), Some(max)) => min[i] == max[i],
            _ => false,
        }
    }

    /// Into the model's normalized space.
    pub fn normalize(&self, x: &DualVector) -> DualVector {
        let mut out = *x;
        for i in 0..ACTION_DIM {
            if self.mask[i] {
                let scaled = 2.0 * (x[i] - self.q01[i]) / (self.q99[i] - self.q01[i] + NORM_EPS) - 1.0;
                out[i] = scaled.clamp(-1.0, 1.0);
            }
            if self.constant(i) {
                out[i] = 0.0;
            }
        }
        out
    }

    /// Back into physical units: clip all to [−1, 1], binarize the grippers at `gripper_threshold`,
    /// rescale the masked dimensions.
    pub fn unnormalize(&self, x_n: &DualVector, gripper_indices: &[usize], gripper_threshold: f64) -> DualVector {
        let mut out = [0.0; ACTION_DIM];
        for i in 0..ACTION_DIM {
            // NaN survives clamp; validation downstream names it.
            let a = x_n[i].clamp(-1.0, 1.0);
            out[i] = if self.mask[i] { 0.5 * (a + 1.0) * (self.q99[i] - self.q01[i]) + self.q01[i] } else { a };
        }
        for &g in gripper_indices {
            if g < ACTION_DIM && !out[g].is_nan() {
                out[g] = if out[g] < gripper_threshold { 0.0 } else { 1.0 };
            }
        }
        out
    }

    /// [`NormStats::normalize`] for every row of a chunk.
    pub fn normalize_rows<const N: usize>(&self, rows: &[DualVector; N]) -> [DualVector; N] {
        rows.map(|r| self.normalize(&r))
    }

    /// [`NormStats::unnormalize`] for every row of a chunk.
    pub fn unnormalize_rows<const N: usize>(
        &self,
        rows: &[DualVector; N],
        gripper_indices: &[usize],
        gripper_threshold: f64,
    ) -> [DualVector; N] {
        rows.map(|r| self.unnormalize(&r, gripper_indices, gripper_threshold))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GRIPPER_INDICES;

    fn stats() -> NormStats {
        let mut mask = [true; 14];
        mask[6] = false;
        mask[13] = false;
        NormStats { q01: [-1.0; 14], q99: [3.0; 14], mask, min: None, max: None }
    }

    #[test]
    fn normalize_maps_q01_q99_to_minus_one_one_and_clips() {
        let s = stats();
        let mut x = [1.0; 14];
        x[0] = -1.0;
        x[1] = 3.0;
        x[2] = 10.0;
        let n = s.normalize(&x);
        assert!((n[0] + 1.0).abs() < 1e-8 && (n[1] - 1.0).abs() < 1e-8 && n[2] == 1.0);
        assert!(n[3].abs() < 1e-8);
        assert_eq!(n[6], 1.0, "gripper passes through");
    }

    #[test]
    fn unnormalize_thresholds_grippers() {
        let s = stats();
        let mut x = [0.0; 14];
        x[6] = 0.49;
        x[13] = 0.5;
        let u = s.unnormalize(&x, &GRIPPER_INDICES, 0.5);
        assert_eq!((u[6], u[13]), (0.0, 1.0));
        assert!((u[0] - 1.0).abs() < 1e-12);
        x[6] = 7.0;
        assert_eq!(s.unnormalize(&x, &GRIPPER_INDICES, 0.5)[6], 1.0);
    }

    #[test]
    fn constant_dimensions_go_to_zero() {
        let mut s = stats();
        let mut min = [-1.0; 14];
        let max = [3.0; 14];
        min[4] = 3.0;
        s.min = Some(min);
        s.max = Some(max);
        assert_eq!(s.normalize(&[2.0; 14])[4], 0.0);
    }

    #[test]
    fn validation_names_the_problem() {
        let mut s = stats();
        s.mask[6] = true;
        assert_eq!(s.validate(&GRIPPER_INDICES), Err(NormError::GripperMasked { index: 6 }));
        let mut s = stats();
        s.q01[2] = 5.0;
        assert!(matches!(s.validate(&GRIPPER_INDICES), Err(NormError::Inverted { index: 2, .. })));
        let mut s = stats();
        s.q99[3] = f64::NAN;
        assert!(s.validate(&GRIPPER_INDICES).unwrap_err().to_string().contains("q99[3]"));
    }
}
