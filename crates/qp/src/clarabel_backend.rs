//! The general forward path: Clarabel, built once per problem shape and reused through its
//! data-update calls (presolve off, structural zeros kept, equilibration off so that a solve
//! never depends on which problem built the solver).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

use crate::problem::QpProblem;
use crate::settings::{try_settings, QpSettings};
use crate::solution::{QpSolution, QpStatus, SolvedBy};

/// What fixes the sparsity pattern of the conic form.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ShapeKey {
    n: usize,
    m: usize,
    bounded: usize,
    has_box: bool,
    has_norm: bool,
}

impl ShapeKey {
    pub(crate) fn of(p: &QpProblem) -> Self {
        Self {
            n: p.n(),
            m: p.m(),
            bounded: p.bounded,
            has_box: p.bounds.is_some(),
            has_norm: p.norm_bound.is_some(),
        }
    }
}

pub(crate) struct ClarabelSolver {
    pub(crate) key: ShapeKey,
    solver: DefaultSolver<f64>,
    p_vals: Vec<f64>,
    a_vals: Vec<f64>,
    b: Vec<f64>,
}

/// Clarabel's settings for the layer's settings, which [`QpSettings::check`] passed when the
/// layer was built (a layer's settings cannot change after).
fn clarabel_settings(s: &QpSettings) -> DefaultSettings<f64> {
    try_settings(s).expect("a layer's settings passed QpSettings::check")
}

/// The conic form: `P` (upper triangle of `Q`), `A`, `b` and the cones. `A`'s rows are `G`, the
/// upper bounds `u_j`, the lower bounds `-u_j`, then the second-order cone `(r, u)` as `[0; -I]`.
fn pattern(key: ShapeKey) -> (CscMatrix<f64>, CscMatrix<f64>, Vec<SupportedConeT<f64>>) {
    let ShapeKey {
        n,
        m,
        bounded,
        has_box,
        has_norm,
    } = key;
    let nb = if has_box { bounded } else { 0 };
    let lin = m + 2 * nb;
    let rows = lin + if has_norm { bounded + 1 } else { 0 };
    let (mut colptr, mut rowval) = (vec![0], Vec::new());
    for j in 0..n {
        rowval.extend(0..=j);
        colptr.push(rowval.len());
    }
    let p = CscMatrix::new(n, n, colptr, rowval.clone(), vec![0.0; rowval.len()]);
    let (mut colptr, mut rowval) = (vec![0], Vec::new());
    for j in 0..n {
        rowval.extend(0..m);
        if has_box && j < bounded {
            rowval.push(m + j);
            rowval.push(m + nb + j);
        }
        if has_norm && j < bounded {
            rowval.push(lin + 1 + j);
        }
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(rows, n, colptr, rowval.clone(), vec![0.0; rowval.len()]);
    let mut cones = Vec::new();
    if lin > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(lin));
    }
    if has_norm {
        cones.push(SupportedConeT::SecondOrderConeT(bounded + 1));
    }
    (p, a, cones)
}

impl ClarabelSolver {
    pub(crate) fn new(p: &QpProblem, settings: &QpSettings) -> Option<Self> {
        let key = ShapeKey::of(p);
        let (pm, am, cones) = pattern(key);
        let (p_vals, a_vals) = (vec![0.0; pm.nzval.len()], vec![0.0; am.nzval.len()]);
        let b = vec![0.0; am.m];
        let solver = DefaultSolver::new(
            &pm,
            &vec![0.0; key.n],
            &am,
            &b,
            &cones,
            clarabel_settings(settings),
        )
        .ok()?;
        Some(Self {
            key,
            solver,
            p_vals,
            a_vals,
            b,
        })
    }

    fn load(&mut self, p: &QpProblem) -> bool {
        let ShapeKey {
            n,
            m,
            bounded,
            has_box,
            has_norm,
        } = self.key;
        let mut k = 0;
        for j in 0..n {
            for i in 0..=j {
                self.p_vals[k] = p.Q[(i, j)];
                k += 1;
            }
        }
        let mut k = 0;
        for j in 0..n {
            for i in 0..m {
                self.a_vals[k] = p.G[(i, j)];
                k += 1;
            }
            if has_box && j < bounded {
                self.a_vals[k] = 1.0;
                self.a_vals[k + 1] = -1.0;
                k += 2;
            }
            if has_norm && j < bounded {
                self.a_vals[k] = -1.0;
                k += 1;
            }
        }
        let rows = p.rows();
        for i in 0..rows {
            self.b[i] = p.row_rhs(i);
        }
        if let Some(r) = p.norm_bound {
            self.b[rows] = r;
            self.b[rows + 1..].iter_mut().for_each(|v| *v = 0.0);
        }
        self.solver.update_P(&self.p_vals).is_ok()
            && self.solver.update_q(&p.q).is_ok()
            && self.solver.update_A(&self.a_vals).is_ok()
            && self.solver.update_b(&self.b).is_ok()
    }

    /// Solves `p` (which must have this solver's shape) into `sol`, unpolished.
    pub(crate) fn solve(&mut self, p: &QpProblem, sol: &mut QpSolution) {
        debug_assert_eq!(ShapeKey::of(p), self.key);
        if !self.load(p) {
            sol.status = QpStatus::NumericalError;
            return;
        }
        self.solver.solve();
        let s = &self.solver.solution;
        sol.status = match s.status {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::Inaccurate,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                QpStatus::Infeasible
            }
            SolverStatus::MaxIterations | SolverStatus::MaxTime => QpStatus::MaxIterations,
            _ => QpStatus::NumericalError,
        };
        sol.solved_by = SolvedBy::Clarabel;
        sol.iterations = s.iterations;
        sol.polished = false;
        let rows = p.rows();
        sol.u.copy_from_slice(&s.x);
        sol.lambda.copy_from_slice(&s.z[..rows]);
        sol.slack.copy_from_slice(&s.s[..rows]);
        sol.mu = p.norm_bound.map_or(0.0, |r| s.z[rows] / r);
        for i in 0..rows {
            sol.active[i] = sol.lambda[i] > sol.slack[i];
        }
        sol.norm_active = p
            .norm_bound
            .is_some_and(|r| s.z[rows] > s.s[rows].max(0.0) && sol.mu * r > 0.0);
    }
}
