//! The critic side of an update: every critic's TD loss, gradient, Adam step and Polyak target.
//!
//! An update lends its critics, their targets and their optimisers to a [`CriticSide`] and
//! takes them back at its end. The side runs on the update's own thread, or on a helper thread
//! (`twin`) while the update's thread computes the target action and the policy step. Its
//! steps are the same code either way, so the results are too.

use amcbf_envs::Features;
use amcbf_nets::{give_back, polyak, Adam, Bound, Critic, Params};
use amcbf_tape::{Mat, Tape, Var};

use crate::objective::{
    critic_inputs_from, fold_targets, stack_actions, stack_states, td_loss, World,
};
use crate::replay::Transition;
use crate::update::all_finite;

/// The critics with their targets and optimisers, in order (the first drives the actor).
pub(crate) struct CriticSide {
    pub(crate) nets: Vec<Critic>,
    pub(crate) targets: Vec<Critic>,
    pub(crate) opts: Vec<Adam>,
}

/// A minibatch as the critics need it: states, goals, applied actions and next states,
/// stacked (`n x B`, `3 x B`, `m x B`, `n x B`), and the rewards and terminal flags.
#[derive(Clone)]
pub(crate) struct CriticBatch {
    pub(crate) x: Mat<f64>,
    pub(crate) goal: Mat<f64>,
    pub(crate) u: Mat<f64>,
    pub(crate) x_next: Mat<f64>,
    pub(crate) r: Vec<f64>,
    pub(crate) done: Vec<bool>,
}

impl CriticBatch {
    /// `r + gamma (1 - done) qmin` (`1 x B`), for the minimum `qmin` of the target critics.
    pub(crate) fn td_values(&self, qmin: &[f64], scales: TdScales) -> Mat<f64> {
        Mat::from_fn(1, qmin.len(), |_, j| {
            let bootstrap = if self.done[j] {
                0.0
            } else {
                scales.gamma * qmin[j]
            };
            scales.reward_scale * self.r[j] + bootstrap
        })
    }

    /// The minibatch `batch`, stacked.
    pub(crate) fn of(batch: &[&Transition]) -> Self {
        let (x, goal) = stack_states(batch, false);
        Self {
            x,
            goal,
            u: stack_actions(batch),
            x_next: Mat::from_fn(batch[0].x_next.len(), batch.len(), |i, j| {
                batch[j].x_next[i]
            }),
            r: batch.iter().map(|t| t.r).collect(),
            done: batch.iter().map(|t| t.done).collect(),
        }
    }
}

/// The discount and reward scale of the TD targets.
#[derive(Clone, Copy)]
pub(crate) struct TdScales {
    pub(crate) gamma: f64,
    pub(crate) reward_scale: f64,
}

impl From<&World<'_>> for TdScales {
    fn from(world: &World<'_>) -> Self {
        Self {
            gamma: world.gamma,
            reward_scale: world.reward_scale,
        }
    }
}

/// Every critic's values on the minibatch, recorded with its parameters lent to the tape.
pub(crate) struct Recorded {
    q: Vec<Var>,
    vars: Vec<Vec<Var>>,
}

/// Every critic's gradient, and whether every loss and gradient is finite.
pub(crate) struct CriticGrads {
    pub(crate) grads: Vec<Vec<Mat<f64>>>,
    pub(crate) finite: bool,
}

impl CriticSide {
    /// Records every critic's values `Q_i(o, u)` on the minibatch, on a cleared `tape`, the
    /// critics' parameters lent to it (moved, not copied) until [`CriticSide::gradients`]. This
    /// does not need the TD targets.
    pub(crate) fn record_values(
        &mut self,
        tape: &mut Tape,
        features: &Features,
        batch: &CriticBatch,
    ) -> Recorded {
        tape.clear();
        let inputs = critic_inputs_from(
            tape,
            features,
            batch.x.as_ref(),
            batch.goal.as_ref(),
            batch.u.as_ref(),
        );
        let (mut q, mut vars) = (Vec::new(), Vec::new());
        for critic in &mut self.nets {
            let v = critic.lend(tape);
            q.push(critic.forward(tape, &v, inputs.0, inputs.1));
            vars.push(v);
        }
        Recorded { q, vars }
    }

    /// The TD targets `y` (`1 x B`): `r + gamma (1 - done) min_i Q'_i(o1, u_r)` over the target
    /// critics in order, with `o1` and `u_r` the observations and target action at the next
    /// states on `tape` (an inference tape).
    pub(crate) fn td_targets(
        &self,
        tape: &mut Tape,
        o1: Var,
        u_r: Var,
        batch: &CriticBatch,
        scales: TdScales,
    ) -> Mat<f64> {
        let mut qmin = vec![f64::INFINITY; batch.r.len()];
        fold_targets(tape, &self.targets, o1, u_r, &mut qmin);
        batch.td_values(&qmin, scales)
    }

    /// Each target critic's values `Q'_i(o1, u_r)` (`1 x B`), in order: this side's share of
    /// [`CriticSide::td_targets`] when the critics are split between two sides.
    pub(crate) fn target_values(&self, tape: &mut Tape, o1: Var, u_r: Var) -> Vec<Mat<f64>> {
        self.targets
            .iter()
            .map(|target| {
                let q = target.forward_frozen(tape, o1, u_r);
                tape.value(q).to_owned()
            })
            .collect()
    }

    /// The last critics from `at` on, with their targets and optimisers, split off.
    pub(crate) fn split_off(&mut self, at: usize) -> CriticSide {
        CriticSide {
            nets: self.nets.split_off(at),
            targets: self.targets.split_off(at),
            opts: self.opts.split_off(at),
        }
    }

    /// `other`'s critics after these.
    pub(crate) fn append(&mut self, mut other: CriticSide) {
        self.nets.append(&mut other.nets);
        self.targets.append(&mut other.targets);
        self.opts.append(&mut other.opts);
    }

    /// Each critic's loss `mean((Q_i - y)^2)` and its gradient, each differentiated alone;
    /// then clears `tape`, which gives the critics their parameters back.
    pub(crate) fn gradients(&mut self, tape: &mut Tape, rec: Recorded, y: Mat<f64>) -> CriticGrads {
        let yv = tape.constant(y);
        let mut grads = Vec::with_capacity(self.nets.len());
        let mut finite = true;
        let mut lent = Vec::with_capacity(self.nets.len());
        for ((critic, q), vars) in self.nets.iter().zip(rec.q).zip(rec.vars) {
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

    /// Adam on every critic with its gradient, then (with `tau`) Polyak on every target; the
    /// gradients go back to `tape`'s pool.
    pub(crate) fn step(&mut self, tape: &Tape, grads: Vec<Vec<Mat<f64>>>, tau: Option<f64>) {
        for ((critic, opt), g) in self.nets.iter_mut().zip(&mut self.opts).zip(&grads) {
            opt.step_params(critic, g);
        }
        tape.recycle_matrices(grads.into_iter().flatten());
        if let Some(tau) = tau {
            for (target, critic) in self.targets.iter_mut().zip(&self.nets) {
                polyak(target, critic, tau);
            }
        }
    }
}
