use crate::problem::QpProblem;

/// How a solve ended. Not converging is a status, never a panic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum QpStatus {
    /// Solved to tolerance (and polished, where polishing applies).
    Solved,
    /// Clarabel stopped at reduced accuracy and polishing could not confirm the point.
    Inaccurate,
    /// The constraints admit no point.
    Infeasible,
    /// Clarabel's iteration limit was reached.
    MaxIterations,
    /// The solver met a numerical failure.
    NumericalError,
}

impl QpStatus {
    /// The lower-case word used in JSON output: `solved`, `inaccurate`, `infeasible`,
    /// `max_iterations`, `numerical_error`.
    pub fn as_str(self) -> &'static str {
        match self {
            QpStatus::Solved => "solved",
            QpStatus::Inaccurate => "inaccurate",
            QpStatus::Infeasible => "infeasible",
            QpStatus::MaxIterations => "max_iterations",
            QpStatus::NumericalError => "numerical_error",
        }
    }

    /// Whether `u` is a usable solution (solved or inaccurate).
    pub fn has_solution(self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::Inaccurate)
    }
}

/// Which solver produced a solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolvedBy {
    /// The fast exact path.
    Fast,
    /// Clarabel's interior-point method.
    Clarabel,
    /// A closed form (no constraints).
    Unconstrained,
}

/// The primal-dual solution of one QP.
///
/// Linear rows are stacked as the solver sees them: the `m` rows of `G`, then (with a box) the
/// `n` upper-bound rows `u_j <= upper_j`, then the `n` lower-bound rows `-u_j <= -lower_j`.
#[derive(Clone, Debug)]
pub struct QpSolution {
    /// Outcome.
    pub status: QpStatus,
    /// The minimiser `u*` (of the user's variables; a relaxed solve's slacks are in `relax_slack`).
    pub u: Vec<f64>,
    /// Multipliers of the stacked linear rows (non-negative).
    pub lambda: Vec<f64>,
    /// Multiplier of the norm bound written as `1/2 (u^T u - r^2) <= 0` (0 without a norm bound).
    pub mu: f64,
    /// Slack `b_i - a_i^T u` of each stacked linear row.
    pub slack: Vec<f64>,
    /// Detected active set of the stacked linear rows.
    pub active: Vec<bool>,
    /// Whether the norm bound is active.
    pub norm_active: bool,
    /// Which solver produced the point.
    pub solved_by: SolvedBy,
    /// Whether the point is the polished active-set solution.
    pub polished: bool,
    /// Interior-point iterations (0 for the fast path).
    pub iterations: u32,
    /// For a relaxed solve: the slack added to each row of `G` (0 on hard rows); empty otherwise.
    pub relax_slack: Vec<f64>,
    pub(crate) relaxed: Option<Box<(QpProblem, QpSolution)>>,
}

impl QpSolution {
    /// Makes this solution equal to `QpSolution::empty(status, n, rows)`, keeping its
    /// allocations.
    pub(crate) fn reset(&mut self, status: QpStatus, n: usize, rows: usize) {
        let refill = |v: &mut Vec<f64>, len: usize, x: f64| {
            v.clear();
            v.resize(len, x);
        };
        self.status = status;
        refill(&mut self.u, n, f64::NAN);
        refill(&mut self.lambda, rows, 0.0);
        self.mu = 0.0;
        refill(&mut self.slack, rows, f64::NAN);
        self.active.clear();
        self.active.resize(rows, false);
        self.norm_active = false;
        self.solved_by = SolvedBy::Clarabel;
        self.polished = false;
        self.iterations = 0;
        self.relax_slack.clear();
        self.relaxed = None;
    }

    pub(crate) fn empty(status: QpStatus, n: usize, rows: usize) -> Self {
        Self {
            status,
            u: vec![f64::NAN; n],
            lambda: vec![0.0; rows],
            mu: 0.0,
            slack: vec![f64::NAN; rows],
            active: vec![false; rows],
            norm_active: false,
            solved_by: SolvedBy::Clarabel,
            polished: false,
            iterations: 0,
            relax_slack: Vec::new(),
            relaxed: None,
        }
    }

    /// Multipliers of the rows of `G`.
    pub fn lambda_g(&self, problem: &QpProblem) -> &[f64] {
        &self.lambda[..problem.m()]
    }

    /// Multipliers of the upper bounds (empty without a box).
    pub fn lambda_upper(&self, problem: &QpProblem) -> &[f64] {
        let (m, r) = (problem.m(), problem.rows());
        &self.lambda[m..m + (r - m) / 2]
    }

    /// Multipliers of the lower bounds (empty without a box).
    pub fn lambda_lower(&self, problem: &QpProblem) -> &[f64] {
        let (m, r) = (problem.m(), problem.rows());
        &self.lambda[m + (r - m) / 2..r]
    }

    /// Whether this is the solution of a relaxed problem.
    pub fn is_relaxed(&self) -> bool {
        self.relaxed.is_some()
    }
}
