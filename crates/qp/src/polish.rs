//! OSQP-style polishing: on the detected active set, solve the equality-constrained KKT system
//! exactly (Newton's method, which is one linear solve without a norm bound and converges
//! quadratically with one) and keep the point when it is primal and dual feasible.

use crate::kkt::{residual, solve, ActiveSet};
use crate::problem::QpProblem;
use crate::solution::QpSolution;

const FEAS_TOL: f64 = 1e-9;

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, x| a.max(x.abs()))
}

/// Detects the active set of an interior-point solution: a row is active when its multiplier
/// exceeds its slack (complementarity decides which one is the zero).
pub(crate) fn detect_active(p: &QpProblem, sol: &QpSolution) -> ActiveSet {
    let rows = (0..p.rows())
        .filter(|&i| sol.lambda[i] > sol.slack[i].max(0.0))
        .collect();
    let norm = p.norm_bound.is_some_and(|r| {
        let nu = sol.u[..p.bounded].iter().map(|x| x * x).sum::<f64>().sqrt();
        sol.mu * r > r - nu
    });
    ActiveSet { rows, norm }
}

/// Polishes `sol`: first on the detected active set; when that point is rejected, the set is
/// corrected (rows with a negative multiplier leave, violated rows join) and tried again, a few
/// primal-dual active-set steps at most. Returns whether a polished point was kept.
pub(crate) fn polish(p: &QpProblem, sol: &mut QpSolution) -> bool {
    let mut set = detect_active(p, sol);
    for _ in 0..4 {
        match polish_on(p, &set, sol) {
            Ok(()) => return true,
            Err(None) => return false,
            Err(Some(fix)) => {
                set.rows.retain(|r| !fix.leave.contains(r));
                set.rows.extend(fix.join);
                set.rows.sort_unstable();
                set.norm = (set.norm && !fix.norm_leave) || fix.norm_join;
            }
        }
    }
    false
}

/// How to correct a rejected active set.
pub(crate) struct Fix {
    leave: Vec<usize>,
    join: Vec<usize>,
    norm_leave: bool,
    norm_join: bool,
}

/// Refines `(u, lambda, mu)` on `set` and, when the result is primal and dual feasible, writes it
/// into `sol`. A rejected point reports how to correct the set (`None` when it cannot tell).
pub(crate) fn polish_on(
    p: &QpProblem,
    set: &ActiveSet,
    sol: &mut QpSolution,
) -> Result<(), Option<Fix>> {
    if set.rows.len() + usize::from(set.norm) > p.n() {
        return Err(None);
    }
    let point = refine(p, set, sol).ok_or(None)?;
    let slack = check_feasible(p, set, &point).map_err(Some)?;
    write_polished(set, point, &slack, sol);
    Ok(())
}

/// A point `u` with the multipliers `lam` of the rows of an active set (in its order) and `mu`
/// of the norm bound.
struct Point {
    u: Vec<f64>,
    lam: Vec<f64>,
    mu: f64,
}

/// Newton's method on the KKT equations of `set`, from `sol`'s point: the refined point, or
/// `None` when a step cannot be solved or the residual stays above `1e-11` of the data's scale.
fn refine(p: &QpProblem, set: &ActiveSet, sol: &QpSolution) -> Option<Point> {
    let n = p.n();
    let mut u = sol.u.clone();
    let mut lam: Vec<f64> = set.rows.iter().map(|&i| sol.lambda[i]).collect();
    let mut mu = if set.norm { sol.mu } else { 0.0 };
    let scale = 1.0 + max_abs(&p.q) + max_abs(&p.h) + p.Q.norm_max();
    let mut converged = false;
    let d = set.dim(n);
    let (mut f, mut step) = (vec![0.0; d], vec![0.0; d]);
    for _ in 0..12 {
        residual(p, set, &u, &lam, mu, &mut f);
        if max_abs(&f) <= 1e-14 * scale {
            converged = true;
            break;
        }
        f.iter_mut().for_each(|v| *v = -*v);
        if !solve(p, set, &u, mu, 0.0, &f, &mut step) {
            return None;
        }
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
    if !converged && {
        residual(p, set, &u, &lam, mu, &mut f);
        max_abs(&f) > 1e-11 * scale
    } {
        return None;
    }
    Some(Point { u, lam, mu })
}

/// Primal feasibility of every row and the norm bound, dual feasibility of the active ones: every
/// stacked row's slack at the point, or how to correct the set.
fn check_feasible(p: &QpProblem, set: &ActiveSet, pt: &Point) -> Result<Vec<f64>, Fix> {
    let (n, u) = (p.n(), &pt.u);
    let slack: Vec<f64> = (0..p.rows())
        .map(|i| p.row_rhs(i) - (0..n).map(|j| p.row_coef(i, j) * u[j]).sum::<f64>())
        .collect();
    let join: Vec<usize> = (0..p.rows())
        .filter(|&i| !set.rows.contains(&i) && slack[i] < -FEAS_TOL * (1.0 + p.row_rhs(i).abs()))
        .collect();
    let norm_join = p.norm_bound.is_some_and(|r| {
        let nu = u[..p.bounded].iter().map(|x| x * x).sum::<f64>().sqrt();
        !set.norm && nu > r * (1.0 + FEAS_TOL)
    });
    let dual_tol = FEAS_TOL * (1.0 + max_abs(&pt.lam).max(pt.mu.abs()));
    let leave: Vec<usize> = set
        .rows
        .iter()
        .zip(&pt.lam)
        .filter(|(_, &l)| l < -dual_tol)
        .map(|(&r, _)| r)
        .collect();
    let norm_leave = set.norm && pt.mu < -dual_tol;
    if !join.is_empty() || norm_join || !leave.is_empty() || norm_leave {
        return Err(Fix {
            leave,
            join,
            norm_leave,
            norm_join,
        });
    }
    Ok(slack)
}

/// Writes the polished point into `sol`: its multipliers on the active rows, zero elsewhere, and
/// the inactive rows' slacks.
fn write_polished(set: &ActiveSet, pt: Point, slack: &[f64], sol: &mut QpSolution) {
    sol.u = pt.u;
    sol.lambda.iter_mut().for_each(|l| *l = 0.0);
    sol.active.iter_mut().for_each(|a| *a = false);
    for (a, &row) in set.rows.iter().enumerate() {
        sol.lambda[row] = pt.lam[a].max(0.0);
        sol.active[row] = true;
        sol.slack[row] = 0.0;
    }
    for (i, &s) in slack.iter().enumerate() {
        if !sol.active[i] {
            sol.slack[i] = s;
        }
    }
    sol.mu = if set.norm { pt.mu.max(0.0) } else { 0.0 };
    sol.norm_active = set.norm;
    sol.polished = true;
}
