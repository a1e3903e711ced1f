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

use crate::dense::STACK_DIM;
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
    let sink = Sink {
        q: &mut out.q,
        g: out.G.as_mut(),
        h: &mut out.h,
        lower: out.lower.as_deref_mut(),
        upper: out.upper.as_deref_mut(),
        norm_bound: None,
    };
    let Some(norm) = hard_backward(p, sol, grad_u, active_tol, sink) else {
        return out;
    };
    let n = p.n();
    for i in 0..n {
        for j in 0..n {
            out.Q[(i, j)] = out.q[i] * sol.u[j];
        }
    }
    for i in 0..n {
        for j in 0..n {
            out.Q_sym[(i, j)] = 0.5 * (out.Q[(i, j)] + out.Q[(j, i)]);
        }
    }
    if p.norm_bound.is_some() {
        out.norm_bound = Some(norm);
    }
    out
}

/// Where [`backward_into`] writes the gradients of the linear data, all zeros on entry: `q`
/// (`n`), `G` (`m x n`), `h` (`m`) and, with a box, `lower` and `upper`; with `norm_bound`,
/// also `dL/dnorm_bound` (0 without a norm bound).
pub(crate) struct Sink<'a> {
    pub(crate) q: &'a mut [f64],
    pub(crate) g: faer::MatMut<'a, f64>,
    pub(crate) h: &'a mut [f64],
    pub(crate) lower: Option<&'a mut [f64]>,
    pub(crate) upper: Option<&'a mut [f64]>,
    pub(crate) norm_bound: Option<&'a mut f64>,
}

/// [`backward`]'s gradients of `q`, `G`, `h` and the box, written into `sink` without building
/// a [`QpGradient`] (the batch on the tape writes them straight into its columns, a batch of
/// flat arrays into its slices). The same numbers, bit for bit.
pub(crate) fn backward_into(
    p: &QpProblem,
    sol: &QpSolution,
    grad_u: &[f64],
    active_tol: f64,
    mut sink: Sink<'_>,
) {
    if sol.relaxed.is_some() {
        // Rare (an infeasible instance): through the extended problem, as `backward` does.
        let g = backward(p, sol, grad_u, active_tol);
        sink.q.copy_from_slice(&g.q);
        sink.g.copy_from(&g.G);
        sink.h.copy_from_slice(&g.h);
        for (to, from) in [(sink.lower, &g.lower), (sink.upper, &g.upper)] {
            if let (Some(to), Some(from)) = (to, from) {
                to.copy_from_slice(from);
            }
        }
        if let Some(to) = sink.norm_bound {
            *to = g.norm_bound.unwrap_or(0.0);
        }
        return;
    }
    hard_backward(p, sol, grad_u, active_tol, sink);
}

/// The implicit differentiation of a hard (not relaxed) problem into `sink`; `None` when the
/// gradient is zero (no usable point, a non-finite `grad_u`, or a singular system), else
/// `dL/dnorm_bound` (0 when the bound is inactive or absent).
fn hard_backward(
    p: &QpProblem,
    sol: &QpSolution,
    grad_u: &[f64],
    active_tol: f64,
    sink: Sink<'_>,
) -> Option<f64> {
    if !sol.status.has_solution() || grad_u.iter().any(|g| !g.is_finite()) {
        return None;
    }
    let n = p.n();
    let lmax = sol.lambda.iter().fold(sol.mu, |a, &l| a.max(l));
    let tol = active_tol * (1.0 + lmax);
    let set = ActiveSet {
        rows: (0..p.rows()).filter(|&i| sol.lambda[i] > tol).collect(),
        norm: p.norm_bound.is_some() && sol.mu > tol,
    };
    let dim = set.dim(n);
    let (mut rhs_stack, mut d_stack) = ([0.0; STACK_DIM], [0.0; STACK_DIM]);
    let (mut rhs_heap, mut d_heap) = (Vec::new(), Vec::new());
    let (rhs, d) = if dim <= STACK_DIM {
        (&mut rhs_stack[..dim], &mut d_stack[..dim])
    } else {
        rhs_heap.resize(dim, 0.0);
        d_heap.resize(dim, 0.0);
        (&mut rhs_heap[..], &mut d_heap[..])
    };
    for j in 0..n {
        rhs[j] = -grad_u[j];
    }
    let reg = 1e-10 * (1.0 + p.Q.norm_max());
    if !solve(p, &set, &sol.u, sol.mu, 0.0, rhs, d) && !solve(p, &set, &sol.u, sol.mu, reg, rhs, d)
    {
        return None;
    }
    let (d_u, d_l) = (&d[..n], &d[n..n + set.rows.len()]);
    let Sink {
        q,
        mut g,
        h,
        mut lower,
        mut upper,
        norm_bound,
    } = sink;
    q.copy_from_slice(d_u);
    let m = p.m();
    for (a, &row) in set.rows.iter().enumerate() {
        if row < m {
            h[row] = -d_l[a];
            for j in 0..n {
                g[(row, j)] = sol.lambda[row] * d_u[j] + d_l[a] * sol.u[j];
            }
        } else if row < m + p.bounded {
            upper.as_deref_mut().expect("box rows imply a box")[row - m] = -d_l[a];
        } else {
            lower.as_deref_mut().expect("box rows imply a box")[row - m - p.bounded] = d_l[a];
        }
    }
    let d_norm = if set.norm {
        let r = p.norm_bound.expect("norm set implies a norm bound");
        -r * d[n + set.rows.len()]
    } else {
        0.0
    };
    if let Some(to) = norm_bound {
        *to = d_norm;
    }
    Some(d_norm)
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
