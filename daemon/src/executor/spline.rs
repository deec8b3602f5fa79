//! One chunk's joint reference on the chunk clock: the cubic Hermite through its waypoints at their due times (SPEC §5).
//!
//! Knot 0 is the joint state at t_obs (position and *measured* velocity), knots 1…16 are the prepared
//! waypoints, knot j due `j/action_hz` after knot 0 on the chunk clock. Interior tangents are
//! Fritsch–Carlson monotone, so between two waypoints the reference never leaves the interval they
//! span; the last tangent is the one-sided difference (async, ensemble) or 0 (sync: the chunk ends at
//! rest). Before knot 0 the spline is its first waypoint, after knot 16 it holds its last waypoint
//! with zero velocity.

use hvla_policy::CHUNK_STEPS;
use hvla_policy::handoff::PreparedChunk;

use super::TWO_ARM_JOINTS;

/// Knots of one chunk: step 0 (the joint state at t_obs) and steps 1…16.
pub const KNOTS: usize = CHUNK_STEPS + 1;

/// The tangent at the last waypoint (SPEC §5: "step 16 = one-sided difference (async) or 0 (sync)").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EndTangent {
    /// (q₁₆ − q₁₅)·action_hz: the chunk ends moving, the next one takes over (async, ensemble).
    OneSided,
    /// 0: the chunk decelerates to rest at its last waypoint (sync).
    Zero,
}

/// A chunk's reference as a function of chunk-clock time (ns in the caller's frame; the executor
/// uses ns since its clock's epoch). Fixed size: building one in place allocates nothing.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkSpline {
    seq: u64,
    obs_id: u64,
    t_obs_ns: u64,
    /// Chunk-clock time of knot 0, ns.
    start_ns: f64,
    /// 1/action_hz, ns.
    step_ns: f64,
    action_hz: f64,
    q_rad: [[f64; TWO_ARM_JOINTS]; KNOTS],
    /// dq/dτ at each knot, rad per second of chunk time.
    m_rad_s: [[f64; TWO_ARM_JOINTS]; KNOTS],
    /// Gripper command of steps 1…16, `[left, right]` (1 open).
    gripper: [[f64; 2]; CHUNK_STEPS],
}

/// Why a chunk cannot be turned into a reference (reason `chunk_invalid`).
pub fn check_chunk(chunk: &PreparedChunk) -> Result<(), &'static str> {
    if !(chunk.action_hz.is_finite() && chunk.action_hz > 0.0) {
        return Err("action_hz is not a finite number > 0");
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    for arm in 0..2 {
        if !finite(&chunk.joints_at_obs.q_rad[arm]) || !finite(&chunk.joints_at_obs.qd_rad_s[arm]) {
            return Err("the joint state at t_obs is not finite");
        }
        if !chunk.q_rad[arm].iter().all(|w| finite(w)) {
            return Err("a joint waypoint is not finite");
        }
        if !finite(&chunk.gripper[arm]) {
            return Err("a gripper command is not finite");
        }
    }
    Ok(())
}

impl ChunkSpline {
    /// An empty spline (a buffer slot before its first chunk): holds 0 everywhere.
    pub const EMPTY: ChunkSpline = ChunkSpline {
        seq: 0,
        obs_id: 0,
        t_obs_ns: 0,
        start_ns: 0.0,
        step_ns: 1.0,
        action_hz: 1e9,
        q_rad: [[0.0; TWO_ARM_JOINTS]; KNOTS],
        m_rad_s: [[0.0; TWO_ARM_JOINTS]; KNOTS],
        gripper: [[0.0; 2]; CHUNK_STEPS],
    };

    /// The spline of `chunk` with knot 0 at chunk-clock time `start_ns`. The chunk must pass
    /// [`check_chunk`] (a non-finite value would propagate).
    pub fn new(chunk: &PreparedChunk, start_ns: f64, end: EndTangent) -> ChunkSpline {
        let mut s = ChunkSpline::EMPTY;
        s.fill(chunk, start_ns, end);
        s
    }

    /// Rebuilds this spline in place (no allocation; what the executor does per accepted chunk).
    pub fn fill(&mut self, chunk: &PreparedChunk, start_ns: f64, end: EndTangent) {
        self.seq = chunk.seq;
        self.obs_id = chunk.obs_id;
        self.t_obs_ns = chunk.t_obs_ns;
        self.start_ns = start_ns;
        self.action_hz = chunk.action_hz;
        self.step_ns = 1e9 / chunk.action_hz;
        for arm in 0..2 {
            for i in 0..6 {
                let j = arm * 6 + i;
                self.q_rad[0][j] = chunk.joints_at_obs.q_rad[arm][i];
                for step in 1..KNOTS {
                    self.q_rad[step][j] = chunk.q_rad[arm][step - 1][i];
                }
            }
            for step in 0..CHUNK_STEPS {
                self.gripper[step][arm] = chunk.gripper[arm][step];
            }
        }
        let step_s = 1.0 / chunk.action_hz;
        for arm in 0..2 {
            for i in 0..6 {
                let j = arm * 6 + i;
                let mut p = [0.0; KNOTS];
                for (k, pk) in p.iter_mut().enumerate() {
                    *pk = self.q_rad[k][j];
                }
                let m = monotone_tangents(&p, step_s, chunk.joints_at_obs.qd_rad_s[arm][i], end);
                for (k, mk) in m.iter().enumerate() {
                    self.m_rad_s[k][j] = *mk;
                }
            }
        }
    }

    /// Hand-off sequence number of the chunk.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// The observation the chunk answers.
    pub fn obs_id(&self) -> u64 {
        self.obs_id
    }

    /// Capture time of the chunk's observation (daemon clock, ns).
    pub fn t_obs_ns(&self) -> u64 {
        self.t_obs_ns
    }

    /// The chunk's action rate, Hz.
    pub fn action_hz(&self) -> f64 {
        self.action_hz
    }

    /// Chunk-clock time at which step `step` (0…16) is due, ns.
    pub fn due_ns(&self, step: usize) -> f64 {
        self.start_ns + step as f64 * self.step_ns
    }

    /// Chunk-clock time of the last step, ns: beyond it the spline holds its last waypoint.
    pub fn end_ns(&self) -> f64 {
        self.due_ns(CHUNK_STEPS)
    }

    /// Waypoint `step` (0 = the joint state at t_obs), 12 joints.
    pub fn waypoint(&self, step: usize) -> &[f64; TWO_ARM_JOINTS] {
        &self.q_rad[step.min(CHUNK_STEPS)]
    }

    /// The tangent at waypoint `step`, rad per second of chunk time.
    pub fn tangent(&self, step: usize) -> &[f64; TWO_ARM_JOINTS] {
        &self.m_rad_s[step.min(CHUNK_STEPS)]
    }

    /// The row of chunk-clock time `tau_ns`: round((τ − τ₀)·action_hz), clamped to 0…16 (the ensemble's row,
    /// and the step whose gripper command applies).
    pub fn row_at(&self, tau_ns: f64) -> usize {
        let x = (tau_ns - self.start_ns) / self.step_ns;
        if x.is_nan() || x <= 0.0 { 0 } else { (x.round() as usize).min(CHUNK_STEPS) }
    }

    /// The gripper command of a row: steps 1…16 carry one each; row 0 (before the first step is
    /// nearer than the anchor) uses step 1's, since a chunk has no gripper command of its own at t_obs.
    pub fn gripper_of_row(&self, row: usize) -> [f64; 2] {
        self.gripper[row.clamp(1, CHUNK_STEPS) - 1]
    }

    /// The gripper command at chunk-clock time `tau_ns` (the nearest step's).
    pub fn gripper_at(&self, tau_ns: f64) -> [f64; 2] {
        self.gripper_of_row(self.row_at(tau_ns))
    }

    /// Position (rad) and dq/dτ (rad per second of chunk time) at chunk-clock time `tau_ns`.
    pub fn eval(&self, tau_ns: f64, q_rad: &mut [f64; TWO_ARM_JOINTS], qd_rad_s: &mut [f64; TWO_ARM_JOINTS]) {
        let x = (tau_ns - self.start_ns) / self.step_ns;
        if x.is_nan() || x <= 0.0 {
            // Not reached in use (τ ≥ knot 0 always); the anchor, at rest.
            *q_rad = self.q_rad[0];
            *qd_rad_s = if x == 0.0 { self.m_rad_s[0] } else { [0.0; TWO_ARM_JOINTS] };
            return;
        }
        if x > CHUNK_STEPS as f64 {
            *q_rad = self.q_rad[CHUNK_STEPS];
            *qd_rad_s = [0.0; TWO_ARM_JOINTS];
            return;
        }
        let k = (x.floor() as usize).min(CHUNK_STEPS - 1);
        let u = x - k as f64;
        let h_s = self.step_ns * 1e-9;
        let (u2, u3) = (u * u, u * u * u);
        let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
        let h10 = u3 - 2.0 * u2 + u;
        let h01 = -2.0 * u3 + 3.0 * u2;
        let h11 = u3 - u2;
        let d00 = 6.0 * u2 - 6.0 * u;
        let d10 = 3.0 * u2 - 4.0 * u + 1.0;
        let d01 = -6.0 * u2 + 6.0 * u;
        let d11 = 3.0 * u2 - 2.0 * u;
        let (p0, p1) = (&self.q_rad[k], &self.q_rad[k + 1]);
        let (m0, m1) = (&self.m_rad_s[k], &self.m_rad_s[k + 1]);
        for j in 0..TWO_ARM_JOINTS {
            q_rad[j] = h00 * p0[j] + h10 * h_s * m0[j] + h01 * p1[j] + h11 * h_s * m1[j];
            qd_rad_s[j] = (d00 * p0[j] + d01 * p1[j]) / h_s + d10 * m0[j] + d11 * m1[j];
        }
    }
}

/// One joint's knot tangents (rad/s): m₀ = the measured velocity, m₁₆ by `end`, interior ones
/// Fritsch–Carlson (1980): the mean of the adjacent secants where they agree in sign, else 0, then
/// limited so that (α, β) = (m_k, m_{k+1})/δ_k lies in the circle of radius 3, the sufficient
/// condition for a monotone segment. The two end tangents are given, not chosen, so only the
/// interior side of an end segment is limited (the circle's room left by the fixed side): a
/// measured velocity against the first secant can still carry the reference past waypoint 0 or 1,
/// which is the arm's momentum, not an artifact.
pub fn monotone_tangents(p: &[f64; KNOTS], step_s: f64, m_first: f64, end: EndTangent) -> [f64; KNOTS] {
    const LAST: usize = KNOTS - 1;
    let mut d = [0.0; CHUNK_STEPS];
    for k in 0..CHUNK_STEPS {
        d[k] = (p[k + 1] - p[k]) / step_s;
    }
    let mut m = [0.0; KNOTS];
    m[0] = m_first;
    m[LAST] = match end {
        EndTangent::OneSided => d[CHUNK_STEPS - 1],
        EndTangent::Zero => 0.0,
    };
    for k in 1..LAST {
        m[k] = if d[k - 1] * d[k] > 0.0 { 0.5 * (d[k - 1] + d[k]) } else { 0.0 };
    }
    for k in 0..CHUNK_STEPS {
        let (left_fixed, right_fixed) = (k == 0, k + 1 == LAST);
        if d[k] == 0.0 {
            // A flat segment: both of its free tangents must be 0 or it would bulge.
            if !left_fixed {
                m[k] = 0.0;
            }
            if !right_fixed {
                m[k + 1] = 0.0;
            }
            continue;
        }
        let (a, b) = (m[k] / d[k], m[k + 1] / d[k]);
        let r2 = a * a + b * b;
        if r2 <= 9.0 {
            continue;
        }
        match (left_fixed, right_fixed) {
            (false, false) => {
                let t = 3.0 / r2.sqrt();
                m[k] = t * a * d[k];
                m[k + 1] = t * b * d[k];
            }
            (true, false) => {
                let b_max = (9.0 - a * a).max(0.0).sqrt();
                if b > b_max {
                    m[k + 1] = b_max * d[k];
                }
            }
            (false, true) => {
                let a_max = (9.0 - b * b).max(0.0).sqrt();
                if a > a_max {
                    m[k] = a_max * d[k];
                }
            }
            (true, true) => {}
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steep_step_gets_limited_tangents() {
        // 0, 0.01, 1.0, 1.01, ...: the mean tangent at knot 1 is 50× the first secant and would dip below 0.
        let mut p = [0.0; KNOTS];
        for (k, pk) in p.iter_mut().enumerate().skip(1) {
            *pk = if k == 1 { 0.01 } else { 1.0 + 0.01 * (k - 2) as f64 };
        }
        let m = monotone_tangents(&p, 0.1, 0.0, EndTangent::Zero);
        let d0 = (p[1] - p[0]) / 0.1;
        assert!(m[1] <= 3.0 * d0 + 1e-12, "m1 = {} limited to 3·δ0 = {}", m[1], 3.0 * d0);
        assert_eq!(m[0], 0.0);
        assert_eq!(m[KNOTS - 1], 0.0);
    }
}
