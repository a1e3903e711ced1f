use std::sync::{Arc, Mutex};

use amcbf_tape::{CustomOp, Tape, Var};
use faer::{Mat, MatMut, MatRef};

use crate::adjoint::{self, Sink};
use crate::batch::{BatchLayer, BACKWARD_US};
use crate::problem::QpProblem;
use crate::relax::Relaxation;
use crate::solution::{QpSolution, QpStatus};

/// The fixed parts of a batch of QPs on the tape: `Q`, the norm bound, and what to do when an
/// instance is infeasible.
#[derive(Clone, Debug)]
#[allow(non_snake_case)]
pub struct QpSpec {
    /// The shared `Q` (`n x n`).
    pub Q: Mat<f64>,
    /// The shared norm bound.
    pub norm_bound: Option<f64>,
    /// With `Some`, an infeasible instance is solved relaxed (and differentiated so).
    pub relax: Option<Relaxation>,
}

/// The variable inputs of a batch of `B` QPs on the tape, one instance per column.
#[derive(Clone, Copy, Debug)]
#[allow(non_snake_case)]
pub struct QpInputs {
    /// `q`, `n x B`.
    pub q: Var,
    /// `G`, `(m n) x B`: column `b` holds `G_b` row-major (`G_b[i][j]` at row `i n + j`).
    pub G: Var,
    /// `h`, `m x B`.
    pub h: Var,
    /// Optional `(lower, upper)`, each `n x B`.
    pub bounds: Option<(Var, Var)>,
}

/// How one instance of a tape batch was solved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// Status of the problem solved last (the relaxed one when `relaxed`).
    pub status: QpStatus,
    /// Whether the hard problem was infeasible and the relaxed one was solved.
    pub relaxed: bool,
    /// Largest slack of the relaxed solve (0 when not relaxed).
    pub max_slack: f64,
}

struct QpOp {
    batch: Arc<BatchLayer>,
    spec: QpSpec,
    n: usize,
    m: usize,
    problems: Vec<QpProblem>,
    solutions: Vec<QpSolution>,
    outcomes: Arc<Mutex<Vec<Outcome>>>,
}

/// Records the batched QP layer on the tape: returns `u*` (`n x B`) and how each instance was
/// solved. Mismatched shapes in `spec` are programming errors and panic with a message naming
/// them. A loss then differentiates through `u*` to whatever produced `q`, `G`, `h` and the
/// bounds. An instance whose data is not a valid problem (non-finite values, crossed bounds) or
/// that has no solution yields `NaN` in its column and a zero gradient.
#[track_caller]
pub fn qp_layer(
    tape: &mut Tape,
    batch: &Arc<BatchLayer>,
    spec: &QpSpec,
    inputs: QpInputs,
) -> (Var, Vec<Outcome>) {
    let n = spec.Q.nrows();
    let (qr, qc) = tape.shape(inputs.q);
    assert!(qr == n, "qp_layer: q is {qr}x{qc} but Q is {n}x{n}");
    let (gr, gc) = tape.shape(inputs.G);
    assert!(
        gr % n == 0 && gc == qc,
        "qp_layer: G is {gr}x{gc}, expected (m*{n})x{qc}"
    );
    let m = gr / n;
    let (hr, hc) = tape.shape(inputs.h);
    assert!(
        hr == m && hc == qc,
        "qp_layer: h is {hr}x{hc}, expected {m}x{qc}"
    );
    let mut vars = vec![inputs.q, inputs.G, inputs.h];
    if let Some((l, u)) = inputs.bounds {
        for (name, v) in [("lower", l), ("upper", u)] {
            let (r, c) = tape.shape(v);
            assert!(
                r == n && c == qc,
                "qp_layer: {name} is {r}x{c}, expected {n}x{qc}"
            );
        }
        vars.extend([l, u]);
    }
    let outcomes = Arc::new(Mutex::new(Vec::new()));
    let op = QpOp {
        batch: Arc::clone(batch),
        spec: spec.clone(),
        n,
        m,
        problems: Vec::new(),
        solutions: Vec::new(),
        outcomes: Arc::clone(&outcomes),
    };
    let u = tape.custom(Box::new(op), &vars);
    let outcomes = outcomes.lock().unwrap_or_else(|e| e.into_inner()).clone();
    (u, outcomes)
}

impl QpOp {
    /// Fills `p` with instance `b` of the batch; `false` when its data is not a valid problem.
    fn fill(&self, inputs: &[MatRef<'_, f64>], b: usize, p: &mut QpProblem) -> bool {
        let n = self.n;
        let column = |k: usize| move |i: usize| inputs[k][(i, b)];
        let data = (
            self.m,
            column(0),
            |i: usize, j: usize| inputs[1][(i * n + j, b)],
            column(2),
        );
        let bounds = (inputs.len() == 5).then(|| (column(3), column(4)));
        // The shared Q was checked once for the batch (`forward`).
        p.refill(&self.spec.Q, data, bounds, self.spec.norm_bound)
            .is_ok()
    }
}

/// The problems and solutions go back to the batch layer, for the next operation to refill.
impl Drop for QpOp {
    fn drop(&mut self) {
        self.batch
            .spare_problems
            .give(std::mem::take(&mut self.problems));
        self.batch
            .spare_solutions
            .give(std::mem::take(&mut self.solutions));
    }
}

impl CustomOp for QpOp {
    fn name(&self) -> &str {
        "qp_layer"
    }

    fn forward(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        let batch = inputs[0].ncols();
        let q_valid = QpProblem::check_q(self.spec.Q.as_ref()).is_ok();
        // Invalid instances are replaced by a trivially valid one and masked out below.
        let placeholder = || {
            let identity = Mat::from_fn(self.n, self.n, |i, j| f64::from(i == j));
            QpProblem::new(
                identity,
                vec![0.0; self.n],
                Mat::zeros(0, self.n),
                Vec::new(),
            )
            .expect("the identity QP without constraints is valid")
        };
        let mut problems = self.batch.spare_problems.take(batch);
        problems.resize_with(batch, placeholder);
        let mut valid = vec![false; batch];
        for (b, p) in problems.iter_mut().enumerate() {
            valid[b] = q_valid && self.fill(inputs, b, p);
            if !valid[b] {
                *p = placeholder();
            }
        }
        self.problems = problems;
        let spares = self.batch.spare_solutions.take(batch);
        self.solutions = self
            .batch
            .solve_reusing(&self.problems, self.spec.relax.as_ref(), spares);
        let mut out = Mat::zeros(self.n, batch);
        let mut outcomes = Vec::with_capacity(batch);
        for (b, sol) in self.solutions.iter_mut().enumerate() {
            if !valid[b] {
                sol.status = QpStatus::NumericalError;
            }
            let usable = sol.status.has_solution();
            for j in 0..self.n {
                out[(j, b)] = if usable { sol.u[j] } else { f64::NAN };
            }
            outcomes.push(Outcome {
                status: sol.status,
                relaxed: sol.is_relaxed(),
                max_slack: sol.relax_slack.iter().fold(0.0, |a: f64, s| a.max(*s)),
            });
        }
        *self.outcomes.lock().unwrap_or_else(|e| e.into_inner()) = outcomes;
        out
    }

    fn backward(
        &self,
        inputs: &[MatRef<'_, f64>],
        _output: MatRef<'_, f64>,
        grad: MatRef<'_, f64>,
    ) -> Vec<Option<Mat<f64>>> {
        let (n, m, batch) = (self.n, self.m, grad.ncols());
        let boxed = inputs.len() == 5;
        let tol = self.batch.settings().active_tol;
        // Each chunk of instances writes its gradients straight into its own columns.
        let chunks = self
            .batch
            .for_chunks(batch, BACKWARD_US * batch as f64, |range| {
                let len = range.len();
                let side = if boxed { n } else { 0 };
                let mut part = [
                    Mat::zeros(n, len),
                    Mat::zeros(m * n, len),
                    Mat::zeros(m, len),
                    Mat::zeros(side, len),
                    Mat::zeros(side, len),
                ];
                let mut grad_u = vec![0.0; n];
                for (k, b) in range.enumerate() {
                    // An instance without a usable solution (invalid data masked in the forward pass,
                    // or a failed solve) has a zero gradient.
                    if !self.solutions[b].status.has_solution() {
                        continue;
                    }
                    for (j, g) in grad_u.iter_mut().enumerate() {
                        *g = grad[(j, b)];
                    }
                    crate::qp_log::note_backward(&self.problems[b], &self.solutions[b], &grad_u);
                    let [dq, dg, dh, dl, du] = &mut part;
                    let sink = Sink {
                        q: dq.col_as_slice_mut(k),
                        g: MatMut::from_row_major_slice_mut(dg.col_as_slice_mut(k), m, n),
                        h: dh.col_as_slice_mut(k),
                        lower: boxed.then(|| dl.col_as_slice_mut(k)),
                        upper: boxed.then(|| du.col_as_slice_mut(k)),
                        norm_bound: None,
                    };
                    adjoint::backward_into(
                        &self.problems[b],
                        &self.solutions[b],
                        &grad_u,
                        tol,
                        sink,
                    );
                }
                part
            });
        let [dq, dg, dh, dl, du] = join_columns(chunks);
        let mut out = vec![Some(dq), Some(dg), Some(dh)];
        if boxed {
            out.extend([Some(dl), Some(du)]);
        }
        out
    }
}

/// The chunks' matrices side by side (the one chunk of a serial batch as it is).
fn join_columns<const K: usize>(mut chunks: Vec<[Mat<f64>; K]>) -> [Mat<f64>; K] {
    if chunks.len() == 1 {
        return chunks.pop().expect("one chunk");
    }
    std::array::from_fn(|i| {
        let rows = chunks.first().map_or(0, |c| c[i].nrows());
        let cols = chunks.iter().map(|c| c[i].ncols()).sum();
        let mut joined = Mat::zeros(rows, cols);
        let mut at = 0;
        for c in &chunks {
            let w = c[i].ncols();
            joined.as_mut().subcols_mut(at, w).copy_from(&c[i]);
            at += w;
        }
        joined
    })
}
