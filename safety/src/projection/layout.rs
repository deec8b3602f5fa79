//! The fixed row layout and sparsity of the projection QP, built once; every tick only overwrites values.
//!
//! Variables: x = [q̇_0 … q̇_11, s_acc, s_jerk] (left arm's joints 0..6, right arm's 6..12). Rows, all `a·x ≤ b`
//! (clarabel's `Ax + s = b, s ≥ 0`), in this order:
//!
//! | rows | what |
//! | --- | --- |
//! | 12 + 12 | joint limits, upper (`q̇_i ≤ …`) then lower (`−q̇_i ≤ …`) |
//! | 12 + 12 | velocity, upper then lower, at v_hw |
//! | 12 | TCP speed cap: arm × axis (x, y, z) × sign (+, −), on that arm's six columns |
//! | R | collision, dense over the twelve joint columns (R = max_collision_rows, 16) |
//! | 12 + 12 | acceleration, `±q̇_i − s_acc ≤ …` |
//! | 12 + 12 | jerk, `±q̇_i − s_jerk ≤ …` |
//! | 2 | `−s_acc ≤ 0`, `−s_jerk ≤ 0` |
//!
//! With R = 16 that is 126 rows, the size SPEC §10 benchmarks. The TCP and collision entries are structural
//! (stored even when zero: an unused collision row is `0·q̇ ≤ 1`), so the pattern never changes and clarabel's
//! KKT symbolic factorization is reused.

use clarabel::algebra::CscMatrix;

/// Joint velocities of both arms.
pub const JOINTS: usize = 12;
/// Joints per arm.
pub const ARM_JOINTS: usize = 6;
/// Variables: the twelve joint velocities and the two slacks.
pub const VARIABLES: usize = JOINTS + 2;
/// Column of s_acc.
pub const COL_S_ACC: usize = JOINTS;
/// Column of s_jerk.
pub const COL_S_JERK: usize = JOINTS + 1;
/// The solver's slack variables are s / SLACK_SCALE_RAD_S (s = SLACK_SCALE_RAD_S · x_s): the same problem, but the
/// penalty the interior-point method sees is w·SLACK_SCALE_RAD_S instead of w, which it converges on in fewer
/// iterations (measured: see BENCHMARKS.md).
pub const SLACK_SCALE_RAD_S: f64 = 1e-3;
/// TCP rows: 2 arms × 3 axes × 2 signs.
pub const TCP_ROWS: usize = 12;

/// Row indices for a given number of collision rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// R, the number of dense collision rows.
    pub collision_rows: usize,
}

impl Layout {
    pub const fn limit_upper(self, joint: usize) -> usize {
        joint
    }
    pub const fn limit_lower(self, joint: usize) -> usize {
        JOINTS + joint
    }
    pub const fn velocity_upper(self, joint: usize) -> usize {
        2 * JOINTS + joint
    }
    pub const fn velocity_lower(self, joint: usize) -> usize {
        3 * JOINTS + joint
    }
    /// TCP row of `arm` (0, 1), `axis` (0..3), `negative` sign.
    pub const fn tcp(self, arm: usize, axis: usize, negative: bool) -> usize {
        4 * JOINTS + self.tcp_local(arm, axis, negative)
    }
    pub const fn tcp_local(self, arm: usize, axis: usize, negative: bool) -> usize {
        arm * 6 + axis * 2 + negative as usize
    }
    pub const fn collision(self, k: usize) -> usize {
        4 * JOINTS + TCP_ROWS + k
    }
    pub const fn accel_upper(self, joint: usize) -> usize {
        self.collision(self.collision_rows) + joint
    }
    pub const fn accel_lower(self, joint: usize) -> usize {
        self.accel_upper(JOINTS) + joint
    }
    pub const fn jerk_upper(self, joint: usize) -> usize {
        self.accel_upper(2 * JOINTS) + joint
    }
    pub const fn jerk_lower(self, joint: usize) -> usize {
        self.accel_upper(3 * JOINTS) + joint
    }
    pub const fn slack_acc(self) -> usize {
        self.accel_upper(4 * JOINTS)
    }
    pub const fn slack_jerk(self) -> usize {
        self.slack_acc() + 1
    }
    /// Total rows: 4·12 + 12 + R + 4·12 + 2.
    pub const fn rows(self) -> usize {
        self.slack_jerk() + 1
    }
}

/// The constraint matrix with its fixed pattern, and where the per-tick values live in `nzval`.
#[derive(Debug)]
pub struct Pattern {
    /// The matrix as built (TCP and collision values zero).
    pub a: CscMatrix<f64>,
    /// `tcp_pos[local_row][jj]`: index in `nzval` of TCP row `local_row`'s entry for its arm's joint `jj`.
    pub tcp_pos: [[usize; ARM_JOINTS]; TCP_ROWS],
    /// `collision_pos[k][j]`: index in `nzval` of collision row k's entry for joint j.
    pub collision_pos: Vec<[usize; JOINTS]>,
}

impl Pattern {
    /// Builds the pattern (start-up only: allocates).
    pub fn new(layout: Layout) -> Self {
        let m = layout.rows();
        let mut colptr = Vec::with_capacity(VARIABLES + 1);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        let mut tcp_pos = [[0; ARM_JOINTS]; TCP_ROWS];
        let mut collision_pos = vec![[0; JOINTS]; layout.collision_rows];
        let push = |row: usize, value: f64, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>| {
            rowval.push(row);
            nzval.push(value);
            nzval.len() - 1
        };
        for j in 0..JOINTS {
            colptr.push(rowval.len());
            let arm = j / ARM_JOINTS;
            push(layout.limit_upper(j), 1.0, &mut rowval, &mut nzval);
            push(layout.limit_lower(j), -1.0, &mut rowval, &mut nzval);
            push(layout.velocity_upper(j), 1.0, &mut rowval, &mut nzval);
            push(layout.velocity_lower(j), -1.0, &mut rowval, &mut nzval);
            for axis in 0..3 {
                for negative in [false, true] {
                    let local = layout.tcp_local(arm, axis, negative);
                    tcp_pos[local][j % ARM_JOINTS] =
                        push(layout.tcp(arm, axis, negative), 0.0, &mut rowval, &mut nzval);
                }
            }
            for (k, pos) in collision_pos.iter_mut().enumerate() {
                pos[j] = push(layout.collision(k), 0.0, &mut rowval, &mut nzval);
            }
            push(layout.accel_upper(j), 1.0, &mut rowval, &mut nzval);
            push(layout.accel_lower(j), -1.0, &mut rowval, &mut nzval);
            push(layout.jerk_upper(j), 1.0, &mut rowval, &mut nzval);
            push(layout.jerk_lower(j), -1.0, &mut rowval, &mut nzval);
        }
        colptr.push(rowval.len());
        for j in 0..JOINTS {
            push(layout.accel_upper(j), -SLACK_SCALE_RAD_S, &mut rowval, &mut nzval);
        }
        for j in 0..JOINTS {
            push(layout.accel_lower(j), -SLACK_SCALE_RAD_S, &mut rowval, &mut nzval);
        }
        push(layout.slack_acc(), -1.0, &mut rowval, &mut nzval);
        colptr.push(rowval.len());
        for j in 0..JOINTS {
            push(layout.jerk_upper(j), -SLACK_SCALE_RAD_S, &mut rowval, &mut nzval);
        }
        for j in 0..JOINTS {
            push(layout.jerk_lower(j), -SLACK_SCALE_RAD_S, &mut rowval, &mut nzval);
        }
        push(layout.slack_jerk(), -1.0, &mut rowval, &mut nzval);
        colptr.push(rowval.len());
        Self { a: CscMatrix::new(m, VARIABLES, colptr, rowval, nzval), tcp_pos, collision_pos }
    }
}

/// P of ½xᵀPx: the identity on the joint velocities, nothing on the slacks (their penalty is linear).
pub fn objective_matrix() -> CscMatrix<f64> {
    let mut colptr: Vec<usize> = (0..=JOINTS).collect();
    colptr.extend([JOINTS, JOINTS]);
    CscMatrix::new(VARIABLES, VARIABLES, colptr, (0..JOINTS).collect(), vec![1.0; JOINTS])
}
