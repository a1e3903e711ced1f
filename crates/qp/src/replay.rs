//! The QP work of a piece of code, logged and replayed alone: every batch solve and every
//! instance's backward pass that [`crate::qp_layer`] ran on this thread while [`log_qp`] ran,
//! with its problems, solutions and incoming gradients, to time on the layer without anything
//! else ([`QpReplay`]). What an update costs in QP arithmetic, as `amcbf-tape`'s product log is
//! what it costs in matrix products.

use std::cell::RefCell;

use faer::MatMut;

use crate::adjoint::{self, Sink};
use crate::batch::BatchLayer;
use crate::error::SettingsError;
use crate::problem::QpProblem;
use crate::relax::Relaxation;
use crate::settings::QpSettings;
use crate::solution::QpSolution;

/// One batch solve: its problems and relaxation.
struct Solve {
    problems: Vec<QpProblem>,
    relax: Option<Relaxation>,
}

/// One instance's backward pass: its problem, solution and `dL/du*`.
struct Backward {
    problem: QpProblem,
    solution: QpSolution,
    grad_u: Vec<f64>,
}

/// What [`log_qp`] collects.
#[derive(Default)]
pub struct QpLog {
    solves: Vec<Solve>,
    backwards: Vec<Backward>,
}

impl QpLog {
    /// Instances solved (over every batch).
    pub fn instances(&self) -> usize {
        self.solves.iter().map(|s| s.problems.len()).sum()
    }

    /// Batch solves.
    pub fn batches(&self) -> usize {
        self.solves.len()
    }

    /// Backward passes (one per instance with a solution).
    pub fn backwards(&self) -> usize {
        self.backwards.len()
    }
}

thread_local! {
    /// The QP work of this thread while [`log_qp`] runs (`None` otherwise).
    static LOG: RefCell<Option<QpLog>> = const { RefCell::new(None) };
}

/// Runs `f` and returns with its result the QP work that [`crate::qp_layer`] did on this thread
/// meanwhile (nested calls: the inner one takes the work of its `f`).
pub fn log_qp<R>(f: impl FnOnce() -> R) -> (R, QpLog) {
    let outer = LOG.with(|log| log.borrow_mut().replace(QpLog::default()));
    let out = f();
    let log = LOG.with(|log| std::mem::replace(&mut *log.borrow_mut(), outer));
    (out, log.unwrap_or_default())
}

/// Notes a batch solve when [`log_qp`] is running on this thread.
pub(crate) fn note_solve(problems: &[QpProblem], relax: Option<&Relaxation>) {
    LOG.with(|log| {
        if let Some(log) = log.borrow_mut().as_mut() {
            log.solves.push(Solve {
                problems: problems.to_vec(),
                relax: relax.cloned(),
            });
        }
    });
}

/// Notes an instance's backward pass when [`log_qp`] is running on this thread.
#[cfg(feature = "tape")]
pub(crate) fn note_backward(problem: &QpProblem, solution: &QpSolution, grad_u: &[f64]) {
    LOG.with(|log| {
        if let Some(log) = log.borrow_mut().as_mut() {
            log.backwards.push(Backward {
                problem: problem.clone(),
                solution: solution.clone(),
                grad_u: grad_u.to_vec(),
            });
        }
    });
}

/// The QP work of a [`QpLog`], replayed alone on one thread: every batch solved again on a
/// serial [`BatchLayer`] of the logged layer's settings (the fast path where it applies, the
/// solvers kept between calls as in training) and every backward pass written into gradients
/// set up once.
pub struct QpReplay {
    log: QpLog,
    layer: BatchLayer,
    solutions: Vec<Vec<QpSolution>>,
    /// Per backward: `dq`, `dG` (row-major), `dh`, `dlower`, `dupper`.
    grads: Vec<[Vec<f64>; 5]>,
}

impl QpReplay {
    /// A replay of `log` with these settings.
    pub fn new(log: QpLog, settings: QpSettings) -> Result<Self, SettingsError> {
        let grads = log
            .backwards
            .iter()
            .map(|b| {
                let (n, m) = (b.problem.n(), b.problem.m());
                let side = if b.problem.bounds().is_some() { n } else { 0 };
                [
                    vec![0.0; n],
                    vec![0.0; m * n],
                    vec![0.0; m],
                    vec![0.0; side],
                    vec![0.0; side],
                ]
            })
            .collect();
        Ok(Self {
            solutions: vec![Vec::new(); log.solves.len()],
            layer: BatchLayer::serial(settings)?,
            log,
            grads,
        })
    }

    /// Every logged solve and backward pass once.
    pub fn run(&mut self) {
        for (s, sols) in self.log.solves.iter().zip(&mut self.solutions) {
            self.layer.solve_into(&s.problems, s.relax.as_ref(), sols);
        }
        let tol = self.layer.settings().active_tol;
        for (b, [dq, dg, dh, dl, du]) in self.log.backwards.iter().zip(&mut self.grads) {
            let (n, m) = (b.problem.n(), b.problem.m());
            let boxed = !dl.is_empty();
            // As the tape's backward pass writes them (no norm-bound gradient on the tape).
            let sink = Sink {
                q: dq,
                g: MatMut::from_row_major_slice_mut(dg, m, n),
                h: dh,
                lower: boxed.then_some(dl.as_mut_slice()),
                upper: boxed.then_some(du.as_mut_slice()),
                norm_bound: None,
            };
            adjoint::backward_into(&b.problem, &b.solution, &b.grad_u, tol, sink);
        }
    }
}
