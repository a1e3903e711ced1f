//! The backward pass: implicit differentiation of the KKT conditions (OptNet).
//!
//! With multipliers `lambda` on the active stacked rows and `mu` on the active norm bound
//! `1/2 (u^T u - r^2) <= 0`, and `g = dL/du*`, solve `K [d_u; d_l; d_m] = [-g; 0; 0]` with the
//! KKT matrix of [`crate::kkt`], then
//!
//! ```text
//! dL/dq = d_u      dL/dh_A = -d_l      dL/dr = -r d_m
//! dL/dG_A = lambda d_u^T + d_l u^T     dL/dQ = d_u u^T   (Q_sym: (d_u u^T + u d_u^T) / 2)
//! ```
//!
//! Upper-bound rows `e_j` give `dL/dupper_j = -d_l`, lower-bound rows `-e_j` give
//! `dL/dlower_j = +d_l`; inactive rows get zero. The weakly-active rule is
//! [`crate::QpSettings::active_tol`]. A singular system (dependent active rows) is solved with a
//! small quasi-definite regularisation, so the result is always finite.

use faer::Mat;

use crate::kkt::{solve, ActiveSet};
use crate::problem::QpProblem;
use crate::solution::QpSolution;

/// The gradient of a scalar loss `L(u*)` with respect to every parameter of a [`QpProblem`].
#[derive(Clone, Debug, PartialEq)]
#[allow(non_snake_case)]
pub struct QpGradient {
    /// `dL/dQ` treating every entry of `Q` as independent (`d_u u^T`).
    pub Q: Mat<f64>,
    /// `dL/dQ` for a symmetric parametrisation: `(d_u u^T + u d_u^T) / 2`.
    pub Q_sym: Mat<f64>,
    /// `dL/dq`.
    pub q: Vec<f64>,
    /// `dL/dG`.
    pub G: Mat<f64>,
    /// `dL/dh`.
    pub h: Vec<f64>,
    /// `dL/dlower` (with a box).
    pub lower: Option<Vec<f64>>,
    /// `dL/dupper` (with a box).
    pub upper: Option<Vec<f64>>,
    /// `dL/dnorm_bound` (with a norm bound).
    pub norm_bound: Option<f64>,
}

impl QpGradient {
    fn zeros(p: &QpProblem) -> Self {
        let n = p.n();
        Self {
            Q: Mat::zeros(n, n),
            Q_sym: Mat::zeros(n, n),
            q: vec![0.0; n],
            G: Mat::zeros(p.m(), n),
            h: vec![0.0; p.m()],
            lower: p.bounds.as_ref().map(|_| vec![0.0; p.bounded]),
            upper: p.bounds.as_ref().map(|_| vec![0.0; p.bounded]),
            norm_bound: p.norm_bound.map(|_| 0.0),
        }
    }
}

/// `dL/d(parameters)` given `grad_u = dL/du*`. A solution without a usable point (infeasible,
/// failed) has a zero gradient.
pub(crate) fn backward(
    p: &QpProblem,
    sol: &QpSolution,
    grad_u: &[f64],
    active_tol: f64,
) -> QpGradient {
    if let Some(relaxed) = &sol.relaxed {
        let (ext_p, ext_sol) = relaxed.as_ref();
        let mut ext_grad = vec![0.0; ext_p.n()];
        ext_grad[..p.n()].copy_from_slice(grad_u);
        return restrict(p, backward(ext_p, ext_sol, &ext_grad, active_tol));
    }
    let mut out = QpGradient::zeros(p);
    if !sol.status.has_solution() || grad_u.iter().any(|g| !g.is_finite()) {
        return out;
    }
    let n = p.n();
    let lmax = sol.lambda.iter().fold(sol.mu, |a, &l| a.max(l));
    let tol = active_tol * (1.0 + lmax);
    let set = ActiveSet {
        rows: (0..p.rows()).filter(|&i| sol.lambda[i] > tol).collect(),
        norm: p.norm_bound.is_some() && sol.mu > tol,
    };
    let mut rhs = vec![0.0; set.dim(n)];
    for j in 0..n {
        rhs[j] = -grad_u[j];
    }
    let mut d = vec![0.0; rhs.len()];
    let reg = 1e-10 * (1.0 + p.Q.norm_max());
    if !solve(p, &set, &sol.u, sol.mu, 0.0, &rhs, &mut d)
        && !solve(p, &set, &sol.u, sol.mu, reg, &rhs, &mut d)
    {
        return out;
    }
    let (d_u, d_l) = (&d[..n], &d[n..n + set.rows.len()]);
    out.q.copy_from_slice(d_u);
    for i in 0..n {
        for j in 0..n {
            out.Q[(i, j)] = d_u[i] * sol.u[j];
        }
    }
    for i in 0..n {
        for j in 0..n {
            out.Q_sym[(i, j)] = 0.5 * (out.Q[(i, j)] + out.Q[(j, i)]);
        }
    }
    let m = p.m();
    for (a, &row) in set.rows.iter().enumerate() {
        if row < m {
            out.h[row] = -d_l[a];
            for j in 0..n {
                out.G[(row, j)] = sol.lambda[row] * d_u[j] + d_l[a] * sol.u[j];
            }
        } else if row < m + p.bounded {
            out.upper.as_mut().expect("box rows imply a box")[row - m] = -d_l[a];
        } else {
            out.lower.as_mut().expect("box rows imply a box")[row - m - p.bounded] = d_l[a];
        }
    }
    if set.norm {
        let r = p.norm_bound.expect("norm set implies a norm bound");
        out.norm_bound = Some(-r * d[n + set.rows.len()]);
    }
    out
}

/// Maps the gradient of a relaxed (extended) problem back to the user's problem's parameters.
#[allow(non_snake_case)]
fn restrict(p: &QpProblem, ext: QpGradient) -> QpGradient {
    let (n, m) = (p.n(), p.m());
    let Q = Mat::from_fn(n, n, |i, j| ext.Q[(i, j)]);
    let Q_sym = Mat::from_fn(n, n, |i, j| ext.Q_sym[(i, j)]);
    #[allow(non_snake_case)]
    QpGradient {
        Q,
        Q_sym,
        q: ext.q[..n].to_vec(),
        G: Mat::from_fn(m, n, |i, j| ext.G[(i, j)]),
        h: ext.h[..m].to_vec(),
        lower: ext.lower,
        upper: ext.upper,
        norm_bound: ext.norm_bound,
    }
}
