//! The policy of a run (actor and class-K functions) with its targets and optimisers, and the
//! policy step of an update: `J_H` through the filter, its gradients, Adam, Polyak.

use amcbf_envs::Kappa;
use amcbf_nets::{give_back, polyak, take_grads, ActionLimits, Actor, Adam, Bound, Critic, Params};
use amcbf_tape::{Mat, Tape, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::batch::Minibatch;
use crate::objective::{all_finite, multi_step_objective, target_action, World};

/// The actor and the class-K functions, their target copies and their optimisers.
pub(crate) struct Policy {
    pub(crate) actor: Actor,
    pub(crate) kappa: Kappa,
    pub(crate) actor_target: Actor,
    pub(crate) kappa_target: Kappa,
    pub(crate) actor_opt: Adam,
    pub(crate) kappa_opt: Adam,
}

/// `J_H` recorded on a tape with the actor, the class-K functions and the first critic lent to
/// it (the critic frozen), until [`Policy::gradients`] gives them back.
pub(crate) struct Objective {
    j: Var,
    actor: Vec<Var>,
    kappa: Vec<Var>,
    critic: Vec<Var>,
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

    /// The observations at the next states and the filtered, smoothed target action there,
    /// `filter(mu'(o1) + noise, kappa', x1)`, on a cleared `tape`.
    pub(crate) fn target_action(
        &self,
        tape: &mut Tape,
        world: &World<'_>,
        batch: &Minibatch,
        noise: Option<&Mat<f64>>,
    ) -> (Var, Var) {
        target_action(
            tape,
            world,
            &self.actor_target,
            &self.kappa_target,
            batch.x_next.as_ref(),
            batch.task.as_ref(),
            noise,
        )
    }

    /// Records `J_H` from the minibatch's states over `horizon` steps on a cleared `tape`, with
    /// `critic` (the first critic, before this update's critic step) frozen at its end.
    pub(crate) fn record_objective(
        &mut self,
        tape: &mut Tape,
        world: &World<'_>,
        critic: &mut Critic,
        batch: &Minibatch,
        horizon: usize,
    ) -> Objective {
        tape.clear();
        let actor = Bound {
            vars: self.actor.lend(tape),
            model: &self.actor,
        };
        let kappa = Bound {
            vars: self.kappa.lend(tape),
            model: &self.kappa,
        };
        let frozen = Bound {
            vars: critic.lend_frozen(tape),
            model: &*critic,
        };
        let (j, _) = multi_step_objective(
            tape,
            world,
            &actor,
            &kappa,
            &frozen,
            &batch.x,
            &batch.task,
            horizon,
        );
        Objective {
            j,
            actor: actor.vars,
            kappa: kappa.vars,
            critic: frozen.vars,
        }
    }

    /// The gradients of `-J_H` for the actor and the class-K functions; gives the lent
    /// parameters back (to `critic` its own) and clears `tape`.
    pub(crate) fn gradients(
        &mut self,
        tape: &mut Tape,
        critic: &mut Critic,
        rec: Objective,
    ) -> PolicyGrads {
        let neg = tape.neg(rec.j);
        let mut grads = tape.backward(neg);
        let actor = take_grads(&mut grads, &rec.actor);
        let kappa = take_grads(&mut grads, &rec.kappa);
        tape.recycle(grads);
        let finite = tape.scalar(rec.j).is_finite() && all_finite(&actor) && all_finite(&kappa);
        give_back(
            tape,
            [
                (&mut self.actor as &mut dyn Params, rec.actor),
                (&mut self.kappa, rec.kappa),
                (critic, rec.critic),
            ],
        );
        PolicyGrads {
            actor,
            kappa,
            finite,
        }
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
