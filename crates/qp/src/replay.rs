//! The QP work of a piece of code ([`crate::log_qp`]) replayed alone: every batch solve and every
//! instance's backward pass on the layer without anything else ([`QpReplay`]): what an update
//! costs in QP arithmetic, as `amcbf-tape`'s product log is what it costs in matrix products.

use faer::MatMut;

use crate::adjoint::{self, Sink};
use crate::batch::BatchLayer;
use crate::error::SettingsError;
use crate::qp_log::QpLog;
use crate::settings::QpSettings;
use crate::solution::QpSolution;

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
