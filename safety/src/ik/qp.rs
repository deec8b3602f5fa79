//! One IK iteration's damped least-squares step as a 6-variable box-constrained QP: clarabel, with its sparsity fixed, behind a KKT-certified closed-form shortcut.
//!
//! minimize ½·ΔqᵀPΔq − gᵀΔq subject to −lower_room ≤ Δq ≤ upper_room, with P = J_wᵀJ_w + λ²I (positive
//! definite) and g = J_wᵀe_w from the caller. [`box_step_if_certified`] runs a few exact active-set rounds and
//! returns a step only when it satisfies the QP's KKT conditions, i.e. when it *is* the unique minimizer;
//! otherwise [`StepQp`] (clarabel) solves the QP. The clarabel solver is built
//! once (construction allocates) and its data is overwritten in place for every solve; clarabel restarts each
//! solve from its default point, so a solve depends only on the data handed to it, never on earlier solves
//! (the determinism the IK promises rests on this).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};
use nalgebra::{Matrix6, Vector6};

use crate::kinematics::JOINT_COUNT;

const N: usize = JOINT_COUNT;
/// Upper triangle of the dense 6×6 Hessian, column by column.
const P_NNZ: usize = N * (N + 1) / 2;

/// The weighted Jacobian's entries are ~0.1 m/rad, so H is ~1e-2 m²/rad²; scaling the objective by this keeps
/// clarabel's absolute tolerances meaningful relative to the problem (the minimizer does not change).
const OBJECTIVE_SCALE: f64 = 100.0;

/// The reusable step QP. Not `Clone`: clarabel's solver is not.
pub(crate) struct StepQp {
    solver: DefaultSolver<f64>,
    // Vecs rather than arrays because clarabel's update functions take `Vec` (or zipped index iterators);
    // they are sized once here and only overwritten.
    p_upper: Vec<f64>,
    linear: Vec<f64>,
    b: Vec<f64>,
}

impl std::fmt::Debug for StepQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StepQp").field("variables", &N).field("rows", &(2 * N)).finish_non_exhaustive()
    }
}

impl StepQp {
    /// Builds the solver on representative data (identity Hessian, unit box): clarabel equilibrates once,
    /// here, and later updates reuse that scaling, so the scaling never depends on which chunk came first.
    pub(crate) fn new() -> Self {
        // Full upper-triangle pattern, explicit zeros kept (input_sparse_dropzeros = false), so every later
        // Hessian fits the same sparsity.
        let mut colptr = Vec::with_capacity(N + 1);
        let mut rowval = Vec::with_capacity(P_NNZ);
        let mut nzval = Vec::with_capacity(P_NNZ);
        colptr.push(0);
        for c in 0..N {
            for r in 0..=c {
                rowval.push(r);
                nzval.push(if r == c { OBJECTIVE_SCALE } else { 0.0 });
            }
            colptr.push(rowval.len());
        }
        let p = CscMatrix::new(N, N, colptr, rowval, nzval);
        // A = [I; −I]: rows 0..6 bound Δq from above, rows 6..12 from below (Ax + s = b, s ≥ 0).
        let a_colptr: Vec<usize> = (0..=N).map(|c| 2 * c).collect();
        let a_rowval: Vec<usize> = (0..N).flat_map(|c| [c, c + N]).collect();
        let a_nzval: Vec<f64> = (0..N).flat_map(|_| [1.0, -1.0]).collect();
        let a = CscMatrix::new(2 * N, N, a_colptr, a_rowval, a_nzval);
        let settings = DefaultSettings {
            verbose: false,
            // Data updates in place need the original structure: no presolve, no dropped zeros.
            presolve_enable: false,
            input_sparse_dropzeros: false,
            // No wall-clock limit: a solve must not depend on how busy the machine is.
            time_limit: f64::INFINITY,
            ..DefaultSettings::default()
        };
        let solver = DefaultSolver::new(&p, &[0.0; N], &a, &[1.0; 2 * N], &[NonnegativeConeT(2 * N)], settings)
            .expect("the fixed 6-variable box QP is well formed");
        Self { solver, p_upper: p.nzval.clone(), linear: vec![0.0; N], b: vec![1.0; 2 * N] }
    }

    /// Solves for Δq. `hessian` must be symmetric positive definite (the caller adds damping); the box must
    /// contain 0 (`upper_room`, `lower_room` ≥ 0). `None` when clarabel does not report a solution.
    pub(crate) fn solve(
        &mut self,
        hessian: &Matrix6<f64>,
        gradient: &Vector6<f64>,
        upper_room: &[f64; N],
        lower_room: &[f64; N],
    ) -> Option<Vector6<f64>> {
        let mut k = 0;
        for c in 0..N {
            for r in 0..=c {
                self.p_upper[k] = OBJECTIVE_SCALE * hessian[(r, c)];
                k += 1;
            }
        }
        for i in 0..N {
            self.linear[i] = -OBJECTIVE_SCALE * gradient[i];
            self.b[i] = upper_room[i];
            self.b[i + N] = lower_room[i];
        }
        // The slices match the sizes fixed at construction, so these cannot fail.
        self.solver.update_P(&self.p_upper).ok()?;
        self.solver.update_q(&self.linear).ok()?;
        self.solver.update_b(&self.b).ok()?;
        self.solver.solve();
        match self.solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = &self.solver.solution.x;
                let dq = Vector6::from_fn(|i, _| x[i]);
                dq.iter().all(|v| v.is_finite()).then_some(dq)
            }
            _ => None,
        }
    }
}

/// Largest bound violation, rad, a free variable of a certified step may show: rounding in the reduced solve
/// when a multiplier is ~0 (the caller clamps into the box anyway).
const ROOM_TOL_RAD: f64 = 1e-12;

/// Active-set rounds before giving up to clarabel. A box QP of 6 variables settles in 1–3 rounds from the
/// unconstrained minimizer's suggestion; a cap keeps a degenerate problem from cycling.
const MAX_ACTIVE_SET_ROUNDS: usize = 8;

/// The step, solved exactly by a small primal–dual active-set iteration on the box, when it reaches a point
/// that satisfies the QP's KKT conditions; `None` (then clarabel solves) when it does not within
/// [`MAX_ACTIVE_SET_ROUNDS`].
///
/// Each round fixes the active variables at their bounds and solves the free ones exactly (Cholesky of the
/// reduced system); then free variables past a bound are fixed and fixed ones whose multiplier has the wrong
/// sign (the gradient g − P·Δq must point outward at an upper bound, inward at a lower one) are freed. When a
/// round changes nothing, the point is primal feasible and dual feasible: for a strictly convex QP that is the
/// unique minimizer, the one clarabel would approximate, only exact.
pub(crate) fn box_step_if_certified(
    p: &Matrix6<f64>,
    g: &Vector6<f64>,
    upper_room: &[f64; N],
    lower_room: &[f64; N],
    dq_free: &Vector6<f64>,
) -> Option<Vector6<f64>> {
    // +1: fixed at the upper bound, −1: at the lower bound, 0: free. Start from the bounds the unconstrained
    // minimizer violates.
    let mut side: [i8; N] = [0; N];
    for i in 0..N {
        if dq_free[i] > upper_room[i] {
            side[i] = 1;
        } else if -dq_free[i] > lower_room[i] {
            side[i] = -1;
        }
    }
    for _ in 0..MAX_ACTIVE_SET_ROUNDS {
        let dq = reduced_solve(p, g, upper_room, lower_room, &side)?;
        let reduced_gradient = g - p * dq;
        let mut changed = false;
        for i in 0..N {
            let next = match side[i] {
                0 if dq[i] > upper_room[i] + ROOM_TOL_RAD => 1,
                0 if -dq[i] > lower_room[i] + ROOM_TOL_RAD => -1,
                // Stationarity P·Δq − g + ν_upper − ν_lower = 0 needs ν ≥ 0.
                1 if reduced_gradient[i] < 0.0 => 0,
                -1 if reduced_gradient[i] > 0.0 => 0,
                s => s,
            };
            changed |= next != side[i];
            side[i] = next;
        }
        if !changed {
            return dq.iter().all(|v| v.is_finite()).then_some(dq);
        }
    }
    None
}

/// Minimizes the QP with the `side` variables fixed at their bounds and the rest free (no bounds).
fn reduced_solve(
    p: &Matrix6<f64>,
    g: &Vector6<f64>,
    upper_room: &[f64; N],
    lower_room: &[f64; N],
    side: &[i8; N],
) -> Option<Vector6<f64>> {
    let fixed = |i: usize| match side[i] {
        1 => Some(upper_room[i]),
        -1 => Some(-lower_room[i]),
        _ => None,
    };
    // Fixed rows/columns become identity rows with the bound on the right; their coupling moves to the rhs.
    let mut m = *p;
    let mut rhs = *g;
    for i in 0..N {
        if let Some(x_i) = fixed(i) {
            for r in 0..N {
                if fixed(r).is_none() {
                    rhs[r] -= p[(r, i)] * x_i;
                }
            }
        }
    }
    for i in 0..N {
        if let Some(x_i) = fixed(i) {
            for k in 0..N {
                m[(i, k)] = 0.0;
                m[(k, i)] = 0.0;
            }
            m[(i, i)] = 1.0;
            rhs[i] = x_i;
        }
    }
    // A principal submatrix of a positive definite matrix, bordered by identity: positive definite.
    Some(m.cholesky()?.solve(&rhs))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64, as in the integration tests: seeded, so every run checks the same problems.
    struct Rng(u64);

    impl Rng {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }

        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.unit()
        }
    }

    fn random_problem(rng: &mut Rng) -> (Matrix6<f64>, Vector6<f64>, [f64; N], [f64; N]) {
        // P = AᵀA + εI with entries of the IK's scale; tight boxes (some zero room) so bounds bind often.
        let a = Matrix6::from_fn(|_, _| rng.range(-0.3, 0.3));
        let p = a.transpose() * a + Matrix6::identity() * rng.range(4e-4, 3e-3);
        let g = Vector6::from_fn(|_, _| rng.range(-0.01, 0.01));
        let room = |rng: &mut Rng| if rng.unit() < 0.2 { 0.0 } else { rng.range(0.0, 0.3) };
        let upper: [f64; N] = std::array::from_fn(|_| room(rng));
        let lower: [f64; N] = std::array::from_fn(|_| room(rng));
        (p, g, upper, lower)
    }

    #[test]
    fn the_certified_step_is_clarabels_minimizer_and_clarabel_respects_the_box() {
        let mut rng = Rng(0x6b6b_7431);
        let mut qp = StepQp::new();
        let (mut certified, mut free, mut refused) = (0, 0, 0);
        for _ in 0..2000 {
            let (p, g, upper, lower) = random_problem(&mut rng);
            let dq_free = p.cholesky().expect("positive definite").solve(&g);
            let by_clarabel = qp.solve(&p, &g, &upper, &lower).expect("a feasible strictly convex QP solves");
            for i in 0..N {
                assert!(by_clarabel[i] <= upper[i] + 1e-7 && -by_clarabel[i] <= lower[i] + 1e-7, "{by_clarabel:?}");
            }
            let inside = (0..N).all(|i| dq_free[i] <= upper[i] && -dq_free[i] <= lower[i]);
            if inside {
                free += 1;
                assert!((dq_free - by_clarabel).amax() < 1e-6, "free {dq_free:?} vs clarabel {by_clarabel:?}");
                continue;
            }
            match box_step_if_certified(&p, &g, &upper, &lower, &dq_free) {
                Some(dq) => {
                    certified += 1;
                    for i in 0..N {
                        let (u, l) = (upper[i] + ROOM_TOL_RAD, lower[i] + ROOM_TOL_RAD);
                        assert!(dq[i] <= u && -dq[i] <= l, "certified step leaves the box: {dq:?}");
                    }
                    // The certified point is the exact minimizer: never worse than clarabel's (which is within
                    // its tolerances of the box and of optimal), and close to it. Clarabel's point may be up to
                    // ~1e-5 off along P's weakest directions (eigenvalues ~1e-3), hence the distance bound.
                    let objective = |x: &Vector6<f64>| 0.5 * x.dot(&(p * x)) - g.dot(x);
                    assert!(objective(&dq) <= objective(&by_clarabel) + 1e-12, "{dq:?} vs {by_clarabel:?}");
                    assert!((dq - by_clarabel).amax() < 1e-4, "certified {dq:?} vs clarabel {by_clarabel:?}");
                }
                None => refused += 1,
            }
        }
        // Both paths must actually be exercised for the comparison to mean anything; the active-set iteration
        // should settle nearly every problem (clarabel is the fallback, not the rule).
        assert!(certified > 1500 && free > 10, "certified {certified}, refused {refused}, free {free}");
    }
}
