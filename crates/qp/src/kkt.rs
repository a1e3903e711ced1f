//! The equality-constrained KKT system of an active set, shared by polishing and the adjoint:
//!
//! ```text
//! [ Q + mu D   A_A^T   D u ]
//! [ A_A        0       0   ]
//! [ (D u)^T    0       0   ]
//! ```
//!
//! where `A_A` are the active stacked linear rows, `D` selects the norm-bounded variables and the
//! last row and column exist only when the norm bound is active.

use crate::dense::{lu_solve, with_scratch};
use crate::problem::QpProblem;

/// The active set a KKT system is built on.
pub(crate) struct ActiveSet {
    pub(crate) rows: Vec<usize>,
    pub(crate) norm: bool,
}

impl ActiveSet {
    pub(crate) fn dim(&self, n: usize) -> usize {
        n + self.rows.len() + usize::from(self.norm)
    }
}

/// Writes the KKT matrix at `(u, mu)` column-major into `k`; `reg` is subtracted on the
/// constraint diagonal block (0 for the exact system, a small value to make a degenerate system
/// quasi-definite).
fn assemble(p: &QpProblem, set: &ActiveSet, u: &[f64], mu: f64, reg: f64, k: &mut [f64]) {
    let n = p.n();
    let d = set.dim(n);
    k[..d * d].fill(0.0);
    let at = |i: usize, j: usize| i + j * d;
    for j in 0..n {
        for i in 0..n {
            k[at(i, j)] = p.Q[(i, j)];
        }
        if set.norm && j < p.bounded {
            k[at(j, j)] += mu;
        }
    }
    for (a, &row) in set.rows.iter().enumerate() {
        for j in 0..n {
            let c = p.row_coef(row, j);
            k[at(n + a, j)] = c;
            k[at(j, n + a)] = c;
        }
        k[at(n + a, n + a)] = -reg;
    }
    if set.norm {
        let last = d - 1;
        for j in 0..p.bounded {
            k[at(last, j)] = u[j];
            k[at(j, last)] = u[j];
        }
        k[at(last, last)] = -reg;
    }
}

/// Solves `K x = rhs` for the KKT matrix at `(u, mu)`, writing `x`. Returns `false` when the
/// result is not finite or its residual shows the system is singular.
pub(crate) fn solve(
    p: &QpProblem,
    set: &ActiveSet,
    u: &[f64],
    mu: f64,
    reg: f64,
    rhs: &[f64],
    x: &mut [f64],
) -> bool {
    let d = set.dim(p.n());
    with_scratch(2 * d * d, |buf| {
        let (k, lu) = buf.split_at_mut(d * d);
        assemble(p, set, u, mu, reg, k);
        lu.copy_from_slice(k);
        x[..d].copy_from_slice(&rhs[..d]);
        if !lu_solve(lu, d, &mut x[..d]) {
            return false;
        }
        let max = |v: &[f64]| v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        let bound = 1e-9 * (1.0 + max(&rhs[..d]) + (1.0 + max(k)) * (1.0 + max(&x[..d])));
        (0..d).all(|i| ((0..d).map(|j| k[i + j * d] * x[j]).sum::<f64>() - rhs[i]).abs() <= bound)
    })
}

/// The KKT residual of `(u, lambda, mu)` for `set`, written into `r`: stationarity, then the
/// active rows' equalities, then the norm equality.
pub(crate) fn residual(
    p: &QpProblem,
    set: &ActiveSet,
    u: &[f64],
    lambda: &[f64],
    mu: f64,
    r: &mut [f64],
) {
    let n = p.n();
    for i in 0..n {
        let mut s = p.q[i] + (0..n).map(|j| p.Q[(i, j)] * u[j]).sum::<f64>();
        if set.norm && i < p.bounded {
            s += mu * u[i];
        }
        for (a, &row) in set.rows.iter().enumerate() {
            s += p.row_coef(row, i) * lambda[a];
        }
        r[i] = s;
    }
    for (a, &row) in set.rows.iter().enumerate() {
        r[n + a] = (0..n).map(|j| p.row_coef(row, j) * u[j]).sum::<f64>() - p.row_rhs(row);
    }
    if set.norm {
        let r2 = p.norm_bound.expect("norm set only with a norm bound");
        r[n + set.rows.len()] = 0.5 * ((0..p.bounded).map(|j| u[j] * u[j]).sum::<f64>() - r2 * r2);
    }
}
