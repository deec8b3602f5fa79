//! CogACT's adaptive action ensemble (`sim_cogact/adaptive_ensemble.py`, `hvla-model.md` §3): each step's action is a cosine-weighted average of what the last K chunks predicted for it.
//!
//! At each query the new chunk is pushed (the oldest dropped past K). The chunk predicted j
//! queries ago contributes its row j; the reference r is the newest chunk's row 0; weights are
//! exp(α·cos(a_j, r)) with cos = ⟨a_j, r⟩/(‖a_j‖‖r‖ + 1e-7), normalized to sum to 1. The cosine
//! and the average run over the full vector, grippers included, in un-normalized units.

use std::collections::VecDeque;

use crate::{CHUNK_STEPS, DualVector};

/// CogACT's epsilon in the cosine's denominator.
pub const COS_EPS: f64 = 1e-7;

/// The ensembler's state: the last `horizon` chunks.
#[derive(Clone, Debug)]
pub struct AdaptiveEnsembler {
    horizon: usize,
    alpha: f64,
    history: VecDeque<[DualVector; CHUNK_STEPS]>,
}

impl AdaptiveEnsembler {
    /// `horizon` K in 1..=16 (a chunk has no row K−1 otherwise); α = 0.1 in every CogACT setup.
    pub fn new(horizon: usize, alpha: f64) -> Option<Self> {
        ((1..=CHUNK_STEPS).contains(&horizon) && alpha.is_finite()).then(|| AdaptiveEnsembler {
            horizon,
            alpha,
            history: VecDeque::with_capacity(horizon),
        })
    }

    /// Forgets every chunk (a new episode).
    pub fn reset(&mut self) {
        self.history.clear();
    }

    /// Pushes the newest chunk and returns the ensembled action for the current step.
    pub fn push(&mut self, chunk: &[DualVector; CHUNK_STEPS]) -> DualVector {
        if self.history.len() == self.horizon {
            self.history.pop_front();
        }
        self.history.push_back(*chunk);
        let n = self.history.len();
        // Oldest first: the chunk at index i was predicted n−1−i queries ago.
        let preds: Vec<&DualVector> = self.history.iter().enumerate().map(|(i, c)| &c[n - 1 - i]).collect();
        let r = preds[n - 1];
        let norm = |v: &DualVector| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let r_norm = norm(r);
        let weights: Vec<f64> = preds
            .iter()
            .map(|a| {
                let dot: f64 = a.iter().zip(r).map(|(x, y)| x * y).sum();
                (self.alpha * dot / (norm(a) * r_norm + COS_EPS)).exp()
            })
            .collect();
        let total: f64 = weights.iter().sum();
        let mut out = [0.0; crate::ACTION_DIM];
        for (a, w) in preds.iter().zip(&weights) {
            for (o, x) in out.iter_mut().zip(a.iter()) {
                *o += w / total * x;
            }
        }
        out
    }
}
