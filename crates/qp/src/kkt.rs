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

use faer::linalg::solvers::Solve;
use faer::Mat;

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

/// Assembles the KKT matrix at `(u, mu)`; `reg` is subtracted on the constraint diagonal block
/// (0 for the exact system, a small value to make a degenerate system quasi-definite).
pub(crate) fn assemble(p: &QpProblem, set: &ActiveSet, u: &[f64], mu: f64, reg: f64) -> Mat<f64> {
    let n = p.n();
    let d = set.dim(n);
    let mut k = Mat::zeros(d, d);
    for i in 0..n {
        for j in 0..n {
            k[(i, j)] = p.Q[(i, j)];
        }
        if set.norm && i < p.bounded {
            k[(i, i)] += mu;
        }
    }
    for (a, &row) in set.rows.iter().enumerate() {
        for j in 0..n {
            let c = p.row_coef(row, j);
            k[(n + a, j)] = c;
            k[(j, n + a)] = c;
        }
        k[(n + a, n + a)] = -reg;
    }
    if set.norm {
        let last = d - 1;
        for j in 0..p.bounded {
            k[(last, j)] = u[j];
            k[(j, last)] = u[j];
        }
        k[(last, last)] = -reg;
    }
    k
}

/// Solves `K x = rhs` with partial-pivoting LU; `None` when the result is not finite or the
/// residual shows the system is singular.
pub(crate) fn solve(k: &Mat<f64>, rhs: &[f64]) -> Option<Vec<f64>> {
    let d = k.nrows();
    let mut x = Mat::from_fn(d, 1, |i, _| rhs[i]);
    let lu = k.partial_piv_lu();
    lu.solve_in_place(x.as_mut());
    let out: Vec<f64> = (0..d).map(|i| x[(i, 0)]).collect();
    if out.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let scale = 1.0 + rhs.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let kscale = 1.0
        + (0..d)
            .flat_map(|i| (0..d).map(move |j| (i, j)))
            .fold(0.0f64, |a, (i, j)| a.max(k[(i, j)].abs()));
    let xscale = 1.0 + out.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for i in 0..d {
        let r: f64 = (0..d).map(|j| k[(i, j)] * out[j]).sum::<f64>() - rhs[i];
        if r.abs() > 1e-9 * (scale + kscale * xscale) {
            return None;
        }
    }
    Some(out)
}

/// The KKT residual of `(u, lambda, mu)` for `set`: stationarity, then the active rows'
/// equalities, then the norm equality.
pub(crate) fn residual(
    p: &QpProblem,
    set: &ActiveSet,
    u: &[f64],
    lambda: &[f64],
    mu: f64,
) -> Vec<f64> {
    let n = p.n();
    let mut r = vec![0.0; set.dim(n)];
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
    r
}
