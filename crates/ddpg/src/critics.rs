//! The critics of a run with their targets and optimisers, and the critic step of an update:
//! clipped double-Q TD targets, every critic's TD loss and gradient, Adam, Polyak.

use amcbf_envs::Features;
use amcbf_nets::{give_back, polyak, Adam, Bound, Critic, Params};
use amcbf_tape::{Mat, Tape, Var};

use crate::batch::Minibatch;
use crate::objective::{all_finite, critic_inputs_from, fold_targets, td_loss, World};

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

    /// The TD targets `y = r + gamma (1 - done) min_i Q'_i(o1, u_r)` (`1 x B`), the minimum over
    /// the target critics in order, at the next states' observations `o1` and the target
    /// action `u_r` recorded on `tape` (an inference tape).
    pub(crate) fn td_targets(
        &self,
        tape: &mut Tape,
        world: &World<'_>,
        (o1, u_r): (Var, Var),
        batch: &Minibatch,
    ) -> Mat<f64> {
        let mut qmin = vec![f64::INFINITY; batch.r.len()];
        fold_targets(tape, &self.targets, o1, u_r, &mut qmin);
        batch.td_values(&qmin, world.gamma, world.reward_scale)
    }

    /// Each critic's loss `mean((Q_i(o, u_R) - y)^2)` on the minibatch and its gradient, each
    /// differentiated alone, on a cleared `tape` that the critics' parameters are lent to (moved,
    /// not copied) and given back from before this returns.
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
        let bound: Vec<(Var, Vec<Var>)> = self
            .nets
            .iter_mut()
            .map(|critic| {
                let vars = critic.lend(tape);
                (critic.forward(tape, &vars, o, u), vars)
            })
            .collect();
        let yv = tape.constant(y);
        let mut grads = Vec::with_capacity(self.nets.len());
        let mut finite = true;
        let mut lent = Vec::with_capacity(self.nets.len());
        for (critic, (q, vars)) in self.nets.iter().zip(bound) {
            let loss = td_loss(tape, q, yv);
            let bound = Bound {
                model: critic,
                vars,
            };
            let mut all = tape.backward(loss);
            let g = bound.take_grads(&mut all);
            tape.recycle(all);
            finite &= tape.scalar(loss).is_finite() && all_finite(&g);
            grads.push(g);
            lent.push(bound.vars);
        }
        give_back(
            tape,
            self.nets.iter_mut().map(|c| c as &mut dyn Params).zip(lent),
        );
        CriticGrads { grads, finite }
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
