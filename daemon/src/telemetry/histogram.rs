//! Latency histograms: exact Prometheus buckets beside an HdrHistogram for quantiles, all in nanoseconds.
//!
//! Prometheus wants cumulative counts at fixed upper bounds (`le`), which are exact only if every sample is
//! compared with every bound; HdrHistogram's buckets are 0.1 % wide, so reading `le` counts out of it would
//! count a sample slightly above a bound as below it. Both are kept: the bound counters (a few `u64`s, one binary
//! search per sample) for the exposition, the HdrHistogram for p50/p95/p99 in the snapshot and the status line,
//! in fixed memory however long the run.

use hdrhistogram::Histogram;
use serde::Serialize;

/// The largest value the quantile histogram resolves, ns (60 s); larger samples are clamped there for the
/// quantiles but counted exactly in `_sum`, `_count` and `+Inf`.
const QUANTILE_MAX_NS: u64 = 60_000_000_000;

/// Significant decimal digits of the quantile histogram (0.1 % resolution).
const QUANTILE_SIGFIG: u8 = 3;

/// One histogram of durations in nanoseconds.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    /// Upper bounds of the Prometheus buckets, ns, strictly increasing (`+Inf` is implicit).
    bounds_ns: Vec<u64>,
    /// Per bound, the samples ≤ that bound and > the previous one (made cumulative when read).
    per_bucket: Vec<u64>,
    count: u64,
    sum_ns: u128,
    quantiles: Histogram<u64>,
}

/// A histogram's state as plain data.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HistogramSnapshot {
    /// Samples recorded.
    pub count: u64,
    /// Their sum, ns (saturating at `u64::MAX`).
    pub sum_ns: u64,
    /// The smallest and largest sample, ns (to 0.1 %; the largest clamped at 60 s).
    pub min_ns: Option<u64>,
    pub max_ns: Option<u64>,
    /// Quantiles, ns (to 0.1 %).
    pub p50_ns: Option<u64>,
    pub p95_ns: Option<u64>,
    pub p99_ns: Option<u64>,
    /// Cumulative bucket counts, exact: samples ≤ `le_ns`. The `+Inf` bucket is `count`.
    pub buckets: Vec<BucketCount>,
}

/// One cumulative bucket.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BucketCount {
    /// The bucket's upper bound (inclusive), ns.
    pub le_ns: u64,
    /// Samples ≤ `le_ns`.
    pub count: u64,
}

impl HistogramSnapshot {
    /// Samples ≤ `le_ns` when `le_ns` is one of the bounds; `None` otherwise.
    pub fn bucket(&self, le_ns: u64) -> Option<u64> {
        self.buckets.iter().find(|b| b.le_ns == le_ns).map(|b| b.count)
    }
}

impl LatencyHistogram {
    /// A histogram with these bucket bounds, ns. Unsorted or repeated bounds are sorted and deduplicated, so any
    /// list is accepted.
    pub fn new(bounds_ns: &[u64]) -> Self {
        let mut bounds = bounds_ns.to_vec();
        bounds.sort_unstable();
        bounds.dedup();
        let per_bucket = vec![0; bounds.len()];
        // The bounds are constants (1 ns … 60 s, 3 digits) that HdrHistogram accepts; a failure would be a bug in
        // this file, not something a user or client can cause.
        let quantiles = Histogram::new_with_bounds(1, QUANTILE_MAX_NS, QUANTILE_SIGFIG)
            .expect("constant HdrHistogram bounds are valid");
        LatencyHistogram { bounds_ns: bounds, per_bucket, count: 0, sum_ns: 0, quantiles }
    }

    /// Records one sample, ns.
    pub fn record_ns(&mut self, value_ns: u64) {
        self.count += 1;
        self.sum_ns += u128::from(value_ns);
        // The first bound ≥ value: `partition_point` gives the count of bounds < value.
        let i = self.bounds_ns.partition_point(|&b| b < value_ns);
        if let Some(c) = self.per_bucket.get_mut(i) {
            *c += 1;
        }
        self.quantiles.saturating_record(value_ns);
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The bucket bounds, ns.
    pub fn bounds_ns(&self) -> &[u64] {
        &self.bounds_ns
    }

    /// The state as plain data.
    pub fn snapshot(&self) -> HistogramSnapshot {
        let mut cumulative = 0;
        let buckets = self
            .bounds_ns
            .iter()
            .zip(&self.per_bucket)
            .map(|(&le_ns, &n)| {
                cumulative += n;
                BucketCount { le_ns, count: cumulative }
            })
            .collect();
        let q = |p: f64| (self.count > 0).then(|| self.quantiles.value_at_quantile(p));
        HistogramSnapshot {
            count: self.count,
            sum_ns: u64::try_from(self.sum_ns).unwrap_or(u64::MAX),
            min_ns: (self.count > 0).then(|| self.quantiles.min()),
            max_ns: (self.count > 0).then(|| self.quantiles.max()),
            p50_ns: q(0.50),
            p95_ns: q(0.95),
            p99_ns: q(0.99),
            buckets,
        }
    }
}

/// Bounds for computation times (tick compute, QP solve, Ruckig update), ns: 10 µs … 20 ms; the tick's budget
/// is 5 ms at 200 Hz.
pub const COMPUTE_BOUNDS_NS: &[u64] = &[
    10_000, 25_000, 50_000, 100_000, 250_000, 500_000, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 5_000_000,
    10_000_000, 20_000_000,
];

/// Bounds for the policy's trigger → hand-off latency, ns: 10 ms … 5 s.
pub const POLICY_LATENCY_BOUNDS_NS: &[u64] = &[
    10_000_000,
    25_000_000,
    50_000_000,
    75_000_000,
    100_000_000,
    150_000_000,
    200_000_000,
    300_000_000,
    500_000_000,
    1_000_000_000,
    2_000_000_000,
    5_000_000_000,
];

/// Bounds for the loop period around a nominal one, ns: ±2 %, ±10 %, then overruns of 1.5× to 10× (a missed
/// tick shows as 2×).
pub fn period_bounds_ns(nominal_ns: u64) -> Vec<u64> {
    const FACTORS_PERMILLE: [u64; 11] = [500, 900, 980, 1_020, 1_100, 1_500, 2_000, 3_000, 5_000, 10_000, 100_000];
    FACTORS_PERMILLE.iter().map(|f| nominal_ns.saturating_mul(*f) / 1_000).collect()
}
