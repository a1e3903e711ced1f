//! The policy of a run (actor and class-K functions) with its targets and optimisers, and the
//! policy step of an update: `J_H` through the filter, its gradients, Adam, Polyak.

use amcbf_envs::Kappa;
use amcbf_nets::{gradients, polyak, with_lent, ActionLimits, Actor, Adam, Critic, Lend};
use amcbf_tape::{Mat, Tape};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::batch::Minibatch;
use crate::objective::{all_finite, multi_step_objective, World};
use crate::timing::{Phase, PhaseClock};

/// The actor and the class-K functions, their target copies and their optimisers.
pub(crate) struct Policy {
    pub(crate) actor: Actor,
    pub(crate) kappa: Kappa,
    pub(crate) actor_target: Actor,
    pub(crate) kappa_target: Kappa,
    pub(crate) actor_opt: Adam,
    pub(crate) kappa_opt: Adam,
}

/// The policy step's gradients of `-J_H`, and whether `J_H` and they are finite.
pub(crate) struct PolicyGrads {
    actor: Vec<Mat<f64>>,
    kappa: Vec<Mat<f64>>,
    pub(crate) finite: bool,
}

impl Policy {
    /// `actor` and `kappa` with target copies and their optimisers.
    pub(crate) fn new(actor: Actor, kappa: Kappa, actor_opt: Adam, kappa_opt: Adam) -> Self {
        Self {
            actor_target: actor.clone(),
            kappa_target: kappa.clone(),
            actor,
            kappa,
            actor_opt,
            kappa_opt,
        }
    }

    /// TD3's target policy smoothing: clipped Gaussian noise (`m x B`) for the target action,
    /// `clip(sigma r w, -c r, c r)` for each input's half range `r`, or `None` when `sigma` is 0.
    pub(crate) fn target_noise(
        &self,
        (sigma, clip): (f64, f64),
        rng: &mut ChaCha8Rng,
        b: usize,
    ) -> Option<Mat<f64>> {
        if sigma <= 0.0 {
            return None;
        }
        let half = self.actor.limits().half_range();
        let mut n = Mat::zeros(half.len(), b);
        for j in 0..b {
            for (i, r) in half.iter().enumerate() {
                let w: f64 = rng.sample(StandardNormal);
                n[(i, j)] = (sigma * r * w).clamp(-clip * r, clip * r);
            }
        }
        Some(n)
    }

    /// The gradients of `-J_H` for the actor and the class-K functions: `J_H` recorded from
    /// the minibatch's states over `horizon` steps on a cleared `tape`, with `critic` frozen at
    /// its end, and differentiated; the parameters are lent to the tape meanwhile. `clock`
    /// times the recording and the backward pass.
    pub(crate) fn gradients(
        &mut self,
        tape: &mut Tape,
        world: &World<'_>,
        critic: &mut Critic,
        (batch, horizon): (&Minibatch, usize),
        clock: &PhaseClock,
    ) -> PolicyGrads {
        tape.clear();
        let Self { actor, kappa, .. } = self;
        with_lent(tape, actor, Lend::Trained, |tape, actor| {
            with_lent(tape, kappa, Lend::Trained, |tape, kappa| {
                with_lent(tape, critic, Lend::Frozen, |tape, critic| {
                    let (j, _) = {
                        let _phase = clock.phase(Phase::ObjectiveForward);
                        multi_step_objective(
                            tape,
                            world,
                            actor,
                            kappa,
                            critic,
                            &batch.x,
                            &batch.task,
                            horizon,
                        )
                    };
                    let _phase = clock.phase(Phase::ObjectiveBackward);
                    let neg = tape.neg(j);
                    let [actor, kappa] = gradients(tape, neg, [&actor.vars, &kappa.vars]);
                    let finite =
                        tape.scalar(j).is_finite() && all_finite(&actor) && all_finite(&kappa);
                    PolicyGrads {
                        actor,
                        kappa,
                        finite,
                    }
                })
            })
        })
    }

    /// Adam on the actor and (when learned) the class-K functions; the gradients go back to
    /// `tape`'s pool.
    pub(crate) fn step(&mut self, tape: &Tape, grads: PolicyGrads) {
        self.actor_opt.step_params(&mut self.actor, &grads.actor);
        if self.kappa.is_learned() {
            self.kappa_opt.step_params(&mut self.kappa, &grads.kappa);
        }
        tape.recycle_matrices(grads.actor.into_iter().chain(grads.kappa));
    }

    /// Polyak on the actor's and the class-K functions' targets.
    pub(crate) fn soft_update(&mut self, tau: f64) {
        polyak(&mut self.actor_target, &self.actor, tau);
        polyak(&mut self.kappa_target, &self.kappa, tau);
    }

    /// The action limits of the actor.
    pub(crate) fn limits(&self) -> &ActionLimits {
        self.actor.limits()
    }
}
