//! OSQP-style polishing: on the detected active set, solve the equality-constrained KKT system
//! exactly (Newton's method, which is one linear solve without a norm bound and converges
//! quadratically with one) and keep the point when it is primal and dual feasible.

use crate::kkt::{assemble, residual, solve, ActiveSet};
use crate::problem::QpProblem;
use crate::solution::QpSolution;

const FEAS_TOL: f64 = 1e-9;

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, x| a.max(x.abs()))
}

/// Detects the active set of an interior-point solution: a row is active when its multiplier
/// exceeds its slack (complementarity decides which one is the zero).
pub(crate) fn detect_active(p: &QpProblem, sol: &QpSolution) -> ActiveSet {
    let rows = (0..p.rows()).filter(|&i| sol.lambda[i] > sol.slack[i].max(0.0)).collect();
    let norm = p.norm_bound.is_some_and(|r| {
        let nu = sol.u[..p.bounded].iter().map(|x| x * x).sum::<f64>().sqrt();
        sol.mu * r > r - nu
    });
    ActiveSet { rows, norm }
}

/// Refines `(u, lambda, mu)` on `set` and, when the result is feasible, writes it into `sol`.
/// Returns whether the polished point was kept.
pub(crate) fn polish_on(p: &QpProblem, set: &ActiveSet, sol: &mut QpSolution) -> bool {
    let n = p.n();
    if set.rows.len() + usize::from(set.norm) > n {
        return false;
    }
    let mut u = sol.u.clone();
    let mut lam: Vec<f64> = set.rows.iter().map(|&i| sol.lambda[i]).collect();
    let mut mu = if set.norm { sol.mu } else { 0.0 };
    let scale = 1.0 + max_abs(&p.q) + max_abs(&p.h) + p.Q.norm_max();
    let mut converged = false;
    for _ in 0..12 {
        let f = residual(p, set, &u, &lam, mu);
        if max_abs(&f) <= 1e-14 * scale {
            converged = true;
            break;
        }
        let k = assemble(p, set, &u, mu, 0.0);
        let neg: Vec<f64> = f.iter().map(|v| -v).collect();
        let Some(step) = solve(&k, &neg) else { return false };
        for j in 0..n {
            u[j] += step[j];
        }
        for (a, l) in lam.iter_mut().enumerate() {
            *l += step[n + a];
        }
        if set.norm {
            mu += step[n + set.rows.len()];
        }
    }
    if !converged && max_abs(&residual(p, set, &u, &lam, mu)) > 1e-11 * scale {
        return false;
    }
    // Primal feasibility of every row, dual feasibility of the active ones.
    let slack: Vec<f64> =
        (0..p.rows()).map(|i| p.row_rhs(i) - (0..n).map(|j| p.row_coef(i, j) * u[j]).sum::<f64>()).collect();
    if (0..p.rows()).any(|i| slack[i] < -FEAS_TOL * (1.0 + p.row_rhs(i).abs())) {
        return false;
    }
    if let Some(r) = p.norm_bound {
        let nu = u[..p.bounded].iter().map(|x| x * x).sum::<f64>().sqrt();
        if nu > r * (1.0 + FEAS_TOL) {
            return false;
        }
    }
    let dual_tol = FEAS_TOL * (1.0 + max_abs(&lam).max(mu.abs()));
    if lam.iter().any(|&l| l < -dual_tol) || mu < -dual_tol {
        return false;
    }
    sol.u = u;
    sol.lambda.iter_mut().for_each(|l| *l = 0.0);
    sol.active.iter_mut().for_each(|a| *a = false);
    for (a, &row) in set.rows.iter().enumerate() {
        sol.lambda[row] = lam[a].max(0.0);
        sol.active[row] = true;
        sol.slack[row] = 0.0;
    }
    for i in 0..p.rows() {
        if !sol.active[i] {
            sol.slack[i] = slack[i];
        }
    }
    sol.mu = if set.norm { mu.max(0.0) } else { 0.0 };
    sol.norm_active = set.norm;
    sol.polished = true;
    true
}
