//! The QP work of a piece of code, logged: every batch solve and every instance's backward pass
//! that [`crate::qp_layer`] ran on this thread while [`log_qp`] ran, with its problems,
//! solutions and incoming gradients ([`crate::QpReplay`] times them alone).

use std::cell::RefCell;

use crate::problem::QpProblem;
use crate::relax::Relaxation;
use crate::solution::QpSolution;

/// One batch solve: its problems and relaxation.
pub(crate) struct Solve {
    pub(crate) problems: Vec<QpProblem>,
    pub(crate) relax: Option<Relaxation>,
}

/// One instance's backward pass: its problem, solution and `dL/du*`.
pub(crate) struct Backward {
    pub(crate) problem: QpProblem,
    pub(crate) solution: QpSolution,
    pub(crate) grad_u: Vec<f64>,
}

/// What [`log_qp`] collects.
#[derive(Default)]
pub struct QpLog {
    pub(crate) solves: Vec<Solve>,
    pub(crate) backwards: Vec<Backward>,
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
