use faer::linalg::solvers::Solve;
use faer::{Mat, Side};

use crate::adjoint::{self, QpGradient};
use crate::clarabel_backend::{ClarabelSolver, ShapeKey};
use crate::error::SettingsError;
use crate::fast;
use crate::polish::polish;
use crate::problem::QpProblem;
use crate::relax::Relaxation;
use crate::settings::{Backend, Polish, QpSettings};
use crate::solution::{QpSolution, QpStatus, SolvedBy};

/// Clarabel solvers kept per layer (one per problem shape seen, most recent first).
const CACHE: usize = 4;

/// The differentiable QP layer: forward solves ([`QpLayer::solve`], [`QpLayer::solve_relaxed`])
/// and the implicit-KKT backward ([`QpLayer::backward`]). Keeps one Clarabel solver per problem
/// shape and reuses it through Clarabel's data updates.
pub struct QpLayer {
    settings: QpSettings,
    solvers: Vec<ClarabelSolver>,
    fast: Box<fast::Scratch>,
}

impl Default for QpLayer {
    /// A layer with the default settings.
    fn default() -> Self {
        Self {
            settings: QpSettings::default(),
            solvers: Vec::new(),
            fast: Box::default(),
        }
    }
}

impl QpLayer {
    /// A layer with these settings, once they pass [`QpSettings::check`]; the error names the
    /// setting and its value.
    pub fn new(settings: QpSettings) -> Result<Self, SettingsError> {
        settings.check()?;
        Ok(Self {
            settings,
            solvers: Vec::new(),
            fast: Box::default(),
        })
    }

    /// The layer's settings.
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// Solves the hard problem.
    pub fn solve(&mut self, p: &QpProblem) -> QpSolution {
        let mut sol = QpSolution::empty(QpStatus::NumericalError, p.n(), p.rows());
        self.solve_into(p, &mut sol);
        sol
    }

    /// [`QpLayer::solve`] into `sol`, reusing its allocations.
    pub(crate) fn solve_into(&mut self, p: &QpProblem, sol: &mut QpSolution) {
        sol.reset(QpStatus::NumericalError, p.n(), p.rows());
        if p.rows() == 0 && p.norm_bound.is_none() {
            solve_unconstrained(p, sol);
            return;
        }
        if self.settings.backend != Backend::Clarabel {
            if let Some(c) = fast::in_scope(p) {
                if let Some(certain) = fast::solve(p, c, sol, &mut self.fast) {
                    // Auto confirms an infeasibility verdict with Clarabel unless its Farkas
                    // certificate holds; Fast trusts it.
                    if certain || self.settings.backend == Backend::Fast {
                        return;
                    }
                }
            }
        }
        self.solve_clarabel(p, sol);
    }

    fn solve_clarabel(&mut self, p: &QpProblem, sol: &mut QpSolution) {
        let key = ShapeKey::of(p);
        let at = match self.solvers.iter().position(|s| s.key == key) {
            Some(at) => at,
            None => {
                let Some(solver) = ClarabelSolver::new(p, &self.settings) else {
                    sol.status = QpStatus::NumericalError;
                    return;
                };
                if self.solvers.len() == CACHE {
                    self.solvers.pop();
                }
                self.solvers.insert(0, solver);
                0
            }
        };
        self.solvers[at].solve(p, sol);
        let polish_wanted = self.settings.polish == Polish::On && sol.status.has_solution();
        if polish_wanted && polish(p, sol) && sol.status == QpStatus::Inaccurate {
            sol.status = QpStatus::Solved;
        }
    }

    /// Solves the relaxed problem of `relax` (slack on chosen rows of `G`, everything else hard).
    /// `u`, the multipliers of the original rows and `relax_slack` are reported; the solution
    /// differentiates like any other through [`QpLayer::backward`].
    pub fn solve_relaxed(&mut self, p: &QpProblem, relax: &Relaxation) -> QpSolution {
        let ext = relax.extend(p);
        let ext_sol = self.solve(&ext);
        let (n, m, rows) = (p.n(), p.m(), p.rows());
        let mut sol = QpSolution::empty(ext_sol.status, n, rows);
        sol.solved_by = ext_sol.solved_by;
        sol.polished = ext_sol.polished;
        sol.iterations = ext_sol.iterations;
        if ext_sol.status.has_solution() {
            let relaxed = relax.rows_of(p);
            let k = relaxed.len();
            sol.u.copy_from_slice(&ext_sol.u[..n]);
            sol.relax_slack = vec![0.0; m];
            for (idx, &row) in relaxed.iter().enumerate() {
                sol.relax_slack[row] = ext_sol.u[n + idx].max(0.0);
            }
            // Extended rows: G (m), slack >= 0 (k), then the box rows.
            for i in 0..rows {
                let e = if i < m { i } else { i + k };
                sol.lambda[i] = ext_sol.lambda[e];
                sol.slack[i] = ext_sol.slack[e];
                sol.active[i] = ext_sol.active[e];
            }
            sol.mu = ext_sol.mu;
            sol.norm_active = ext_sol.norm_active;
        }
        sol.relaxed = Some(Box::new((ext, ext_sol)));
        sol
    }

    /// Solves the hard problem and, when it is infeasible, the relaxed one. The returned
    /// solution's `is_relaxed()` tells which; its `status` is that of the problem solved last.
    pub fn solve_or_relax(&mut self, p: &QpProblem, relax: &Relaxation) -> QpSolution {
        let mut sol = QpSolution::empty(QpStatus::NumericalError, p.n(), p.rows());
        self.solve_or_relax_into(p, relax, &mut sol);
        sol
    }

    /// [`QpLayer::solve_or_relax`] into `sol`, reusing its allocations on a hard solve.
    pub fn solve_or_relax_into(&mut self, p: &QpProblem, relax: &Relaxation, sol: &mut QpSolution) {
        self.solve_into(p, sol);
        if sol.status == QpStatus::Infeasible {
            *sol = self.solve_relaxed(p, relax);
        }
    }

    /// The gradient of a loss with respect to every parameter of `p`, given `grad_u = dL/du*` at
    /// the solution `sol` of `p`.
    ///
    /// # Panics
    /// When `grad_u` does not have `n` entries (a programming error).
    #[track_caller]
    pub fn backward(&self, p: &QpProblem, sol: &QpSolution, grad_u: &[f64]) -> QpGradient {
        assert_eq!(
            grad_u.len(),
            p.n(),
            "backward: grad_u has {} entries for n = {}",
            grad_u.len(),
            p.n()
        );
        adjoint::backward(p, sol, grad_u, self.settings.active_tol)
    }
}

fn solve_unconstrained(p: &QpProblem, sol: &mut QpSolution) {
    let n = p.n();
    let Ok(llt) = p.Q.llt(Side::Lower) else {
        return;
    };
    let mut x = Mat::from_fn(n, 1, |i, _| -p.q[i]);
    llt.solve_in_place(x.as_mut());
    for i in 0..n {
        sol.u[i] = x[(i, 0)];
    }
    sol.status = QpStatus::Solved;
    sol.solved_by = SolvedBy::Unconstrained;
    sol.polished = true;
}
