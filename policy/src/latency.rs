//! Policy latency (trigger → hand-off, IK included) over the last queries, cold start excluded: the p95 the executor's trigger rule and the async check use.

use std::collections::VecDeque;

/// Latency window (SPEC section 5: "p95 latency (last 50, cold start excluded)").
#[derive(Clone, Debug)]
pub struct LatencyTracker {
    window: usize,
    cold_start: usize,
    skipped: usize,
    samples_ns: VecDeque<u64>,
    scratch: Vec<u64>,
}

impl LatencyTracker {
    /// Keeps the last `window` samples (at least 1) after skipping the first `cold_start` ones (the
    /// first queries pay for lazy initialization, CUDA kernels, connection set-up).
    pub fn new(window: usize, cold_start: usize) -> Self {
        let window = window.max(1);
        LatencyTracker {
            window,
            cold_start,
            skipped: 0,
            samples_ns: VecDeque::with_capacity(window),
            scratch: Vec::with_capacity(window),
        }
    }

    /// Records one successful query's latency.
    pub fn record(&mut self, latency_ns: u64) {
        if self.skipped < self.cold_start {
            self.skipped += 1;
            return;
        }
        if self.samples_ns.len() == self.window {
            self.samples_ns.pop_front();
        }
        self.samples_ns.push_back(latency_ns);
    }

    /// Samples in the window.
    pub fn len(&self) -> usize {
        self.samples_ns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples_ns.is_empty()
    }

    /// The nearest-rank percentile `p` ∈ (0, 100] of the window: the smallest sample with at least
    /// p % of the samples at or below it. `None` while the window is empty.
    pub fn percentile_ns(&mut self, p: f64) -> Option<u64> {
        if self.samples_ns.is_empty() {
            return None;
        }
        self.scratch.clear();
        self.scratch.extend(self.samples_ns.iter().copied());
        self.scratch.sort_unstable();
        let n = self.scratch.len();
        let rank = ((p / 100.0) * n as f64).ceil().clamp(1.0, n as f64) as usize;
        Some(self.scratch[rank - 1])
    }

    pub fn p50_ns(&mut self) -> Option<u64> {
        self.percentile_ns(50.0)
    }

    pub fn p95_ns(&mut self) -> Option<u64> {
        self.percentile_ns(95.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cold_start_is_excluded_and_window_slides() {
        let mut t = LatencyTracker::new(50, 1);
        t.record(10_000_000_000); // the cold start: ignored
        assert!(t.p95_ns().is_none());
        for i in 1..=100u64 {
            t.record(i);
        }
        assert_eq!(t.len(), 50);
        // Window holds 51..=100: nearest rank 25 → 75, rank 48 → 98.
        assert_eq!(t.p50_ns(), Some(75));
        assert_eq!(t.p95_ns(), Some(98));
    }

    #[test]
    fn one_sample() {
        let mut t = LatencyTracker::new(50, 0);
        t.record(42);
        assert_eq!((t.p50_ns(), t.p95_ns()), (Some(42), Some(42)));
    }
}
