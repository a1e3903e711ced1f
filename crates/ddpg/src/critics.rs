//! The critics of a run with their targets and optimisers, and the critic step of an update:
//! clipped double-Q TD targets, every critic's TD loss and gradient, Adam, Polyak.

use amcbf_envs::Features;
use amcbf_nets::{gradients, polyak, with_all_lent, Adam, Critic, Lend};
use amcbf_tape::{Mat, Tape, Var};

use crate::batch::Minibatch;
use crate::objective::{all_finite, critic_inputs_from, td_loss};

/// The critics with their targets and optimisers, in order (the first drives the actor).
pub(crate) struct Critics {
    pub(crate) nets: Vec<Critic>,
    pub(crate) targets: Vec<Critic>,
    pub(crate) opts: Vec<Adam>,
}

/// Every critic's gradient, and whether every loss and gradient is finite.
pub(crate) struct CriticGrads {
    pub(crate) grads: Vec<Vec<Mat<f64>>>,
    pub(crate) finite: bool,
}

impl Critics {
    /// `nets` with target copies and one Adam each.
    pub(crate) fn new(nets: Vec<Critic>, opt: &Adam) -> Self {
        Self {
            targets: nets.clone(),
            opts: nets.iter().map(|_| opt.clone()).collect(),
            nets,
        }
    }

    /// Each critic's loss `mean((Q_i(o, u_R) - y)^2)` on the minibatch and its gradient, each
    /// differentiated alone, on a cleared `tape` that the critics' parameters are lent to
    /// (moved, not copied) while they are recorded.
    pub(crate) fn gradients(
        &mut self,
        tape: &mut Tape,
        features: &Features,
        batch: &Minibatch,
        y: Mat<f64>,
    ) -> CriticGrads {
        tape.clear();
        let (o, u) = critic_inputs_from(
            tape,
            features,
            batch.x.as_ref(),
            batch.task.as_ref(),
            batch.u.as_ref(),
        );
        with_all_lent(tape, &mut self.nets, Lend::Trained, |tape, critics| {
            let qs: Vec<Var> = critics
                .iter()
                .map(|c| c.model.forward(tape, &c.vars, o, u))
                .collect();
            let yv = tape.constant(y);
            let mut grads = Vec::with_capacity(critics.len());
            let mut finite = true;
            for (critic, q) in critics.iter().zip(qs) {
                let loss = td_loss(tape, q, yv);
                let [g] = gradients(tape, loss, [&critic.vars]);
                finite &= tape.scalar(loss).is_finite() && all_finite(&g);
                grads.push(g);
            }
            CriticGrads { grads, finite }
        })
    }

    /// Adam on every critic with its gradient; the gradients go back to `tape`'s pool.
    pub(crate) fn step(&mut self, tape: &Tape, grads: CriticGrads) {
        for ((critic, opt), g) in self.nets.iter_mut().zip(&mut self.opts).zip(&grads.grads) {
            opt.step_params(critic, g);
        }
        tape.recycle_matrices(grads.grads.into_iter().flatten());
    }

    /// Polyak on every target: `target <- tau net + (1 - tau) target`.
    pub(crate) fn soft_update(&mut self, tau: f64) {
        for (target, critic) in self.targets.iter_mut().zip(&self.nets) {
            polyak(target, critic, tau);
        }
    }
}
