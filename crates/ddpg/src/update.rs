//! One gradient update: the critics on TD targets, then (every `policy_delay` updates) the actor
//! and the class-K functions through the H-step objective, then the targets.

use amcbf_nets::{give_back, polyak, ActionLimits, Bound, Params};
use amcbf_tape::Mat;
use std::sync::Arc;
use std::time::Instant;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::objective::{
    critic_inputs_from, critic_loss, fold_min, multi_step_objective, stack_actions, stack_states,
    target_action, td_values, World,
};
use crate::run::RunConfig;
use crate::trainer::Trainer;
use crate::twin::{CriticBatch, CriticSlot, Helper};

/// Whether every entry is finite: `|v| <= f64::MAX` is false exactly for infinities and NaN.
/// A loop without an early exit, over plain float compares, which vectorises on any x86-64.
pub(crate) fn all_finite(mats: &[Mat<f64>]) -> bool {
    mats.iter().all(|m| {
        (0..m.ncols()).all(|j| {
            m.col_as_slice(j)
                .iter()
                .fold(true, |ok, v| ok & (v.abs() <= f64::MAX))
        })
    })
}

impl Trainer {
    /// The target-smoothing noise of one minibatch (`3 x B`), or `None` when switched off.
    fn target_noise(
        cfg: &RunConfig,
        limits: &ActionLimits,
        rng: &mut ChaCha8Rng,
        b: usize,
    ) -> Option<Mat<f64>> {
        let t = &cfg.scenario.training;
        if t.target_noise <= 0.0 {
            return None;
        }
        let (sigma, c) = (t.target_noise, t.target_noise_clip);
        let half = limits.half_range();
        let mut n = Mat::zeros(half.len(), b);
        for j in 0..b {
            for (i, r) in half.iter().enumerate() {
                let w: f64 = rng.sample(StandardNormal);
                n[(i, j)] = (sigma * r * w).clamp(-c * r, c * r);
            }
        }
        Some(n)
    }

    /// The helper thread for the second critic, started on first use, when the trainer has
    /// [`Trainer::with_threads`] of 2 or more and two critics.
    fn twin_helper(&mut self) -> Option<Arc<Helper>> {
        if self.threads < 2 || self.critics.len() != 2 {
            return None;
        }
        let features = self.env.features();
        let helper = self
            .helper
            .get_or_insert_with(|| Arc::new(Helper::spawn(features.clone())));
        Some(Arc::clone(helper))
    }

    /// Puts the critic lent to the helper back in its place (the last).
    fn take_back(&mut self, slot: CriticSlot) {
        self.critics.push(slot.critic);
        self.critic_targets.push(slot.target);
        self.critic_opts.push(slot.opt);
    }

    /// One gradient update: the critics every call; actor, class-K and every target every
    /// `training.policy_delay` updates (TD3's delayed policy update; 1 is DDPG).
    pub fn update(&mut self) {
        self.update_timed();
    }

    /// [`Trainer::update`], timing its phases (for benchmarks: where an update's time goes).
    pub fn update_timed(&mut self) -> UpdateTimes {
        let mut times = UpdateTimes::default();
        let mut clock = Instant::now();
        let mut lap = |into: &mut f64| {
            let now = Instant::now();
            *into += (now - clock).as_secs_f64() * 1e6;
            clock = now;
        };
        // With a helper thread, the last critic (with its target and optimiser) is lent to it
        // for this update and comes back at its end (see `twin`).
        let helper = self.twin_helper();
        let helper = helper.as_deref();
        let batch_size = self.cfg.scenario.training.batch_size;
        let batch = self.replay.sample(batch_size, &mut self.rng);
        let noise = Self::target_noise(&self.cfg, self.actor.limits(), &mut self.rng, batch.len());
        let (x, goal) = stack_states(&batch, false);
        let (x1, u) = (stack_states(&batch, true).0, stack_actions(&batch));
        if let Some(h) = helper {
            let slot = CriticSlot {
                critic: self.critics.pop().expect("two critics"),
                target: self.critic_targets.pop().expect("two critics"),
                opt: self.critic_opts.pop().expect("two critics"),
            };
            h.start(
                slot,
                CriticBatch {
                    x: x.clone(),
                    goal: goal.clone(),
                    u: u.clone(),
                    x_next: x1.clone(),
                },
            );
        }
        let t = &self.cfg.scenario.training;
        let world = World {
            env: &self.env,
            filter: &self.filter,
            gamma: t.gamma,
            reward_scale: t.reward_scale,
        };
        // Critics: minimise (y - Q_i(s, u_R))^2 against the shared (clipped double-Q) target.
        let y = {
            let tape = &mut self.tapes.inference;
            let (o1, u_r) = target_action(
                tape,
                &world,
                &self.actor_target,
                &self.kappa_target,
                x1,
                goal.clone(),
                noise.as_ref(),
            );
            if let Some(h) = helper {
                h.target_action(tape.value(u_r).to_owned());
            }
            let mut qmin = vec![f64::INFINITY; batch.len()];
            for critic_t in &self.critic_targets {
                let q = critic_t.forward_frozen(tape, o1, u_r);
                fold_min(&mut qmin, tape.value(q));
            }
            if let Some(h) = helper {
                fold_min(&mut qmin, h.target_values().as_ref());
            }
            td_values(&world, &batch, &qmin)
        };
        if let Some(h) = helper {
            h.targets(y.clone());
        }
        lap(&mut times.targets_us);
        // Every critic on one tape, over the same inputs; each loss is differentiated alone.
        let tape = &mut self.tapes.record;
        tape.clear();
        let inputs = critic_inputs_from(tape, self.env.features(), x, goal, u);
        let yv = tape.constant(y);
        let mut critic_grads = Vec::with_capacity(self.critics.len());
        let mut critic_ok = true;
        // The critics' parameters are lent to the tape (moved, not copied) and come back when
        // it is cleared, before any optimiser step.
        let mut lent = Vec::with_capacity(self.critics.len());
        for k in 0..self.critics.len() {
            let vars = self.critics[k].lend(tape);
            let critic = Bound {
                model: &self.critics[k],
                vars,
            };
            let loss = critic_loss(tape, critic.model, &critic.vars, inputs, yv);
            let mut grads = tape.backward(loss);
            let g = critic.take_grads(&mut grads);
            tape.recycle(grads);
            critic_ok &= tape.scalar(loss).is_finite() && all_finite(&g);
            critic_grads.push(g);
            lent.push(critic.vars);
        }
        give_back(
            tape,
            self.critics
                .iter_mut()
                .map(|c| c as &mut dyn Params)
                .zip(lent),
        );
        if let Some(h) = helper {
            critic_ok &= h.loss_finite();
        }
        lap(&mut times.critics_us);
        // Actor and class-K: maximise J_H through the filter, on the delayed schedule.
        let policy_step = self.updates % t.policy_delay == 0;
        let mut policy_grads = None;
        let mut actor_ok = true;
        if policy_step {
            let (x0, goal) = stack_states(&batch, false);
            let tape = &mut self.tapes.record;
            tape.clear();
            // Lent as the critics were, and back before the optimiser steps.
            let (actor_vars, kappa_vars, critic_vars) = (
                self.actor.lend(tape),
                self.kappa.lend(tape),
                self.critics[0].lend_frozen(tape),
            );
            let actor = Bound {
                model: &self.actor,
                vars: actor_vars,
            };
            let kappa = Bound {
                model: &self.kappa,
                vars: kappa_vars,
            };
            let critic = Bound {
                model: &self.critics[0],
                vars: critic_vars,
            };
            let (j, _) = multi_step_objective(
                tape,
                &world,
                &actor,
                &kappa,
                &critic,
                &x0,
                &goal,
                self.cfg.horizon(),
            );
            let neg = tape.neg(j);
            lap(&mut times.objective_forward_us);
            let mut grads = tape.backward(neg);
            let actor_grads = actor.take_grads(&mut grads);
            let kappa_grads = kappa.take_grads(&mut grads);
            tape.recycle(grads);
            actor_ok =
                tape.scalar(j).is_finite() && all_finite(&actor_grads) && all_finite(&kappa_grads);
            policy_grads = Some((actor_grads, kappa_grads));
            let lent = (actor.vars, kappa.vars, critic.vars);
            give_back(
                tape,
                [
                    (&mut self.actor as &mut dyn Params, lent.0),
                    (&mut self.kappa, lent.1),
                    (&mut self.critics[0], lent.2),
                ],
            );
            lap(&mut times.objective_backward_us);
        }
        let apply = critic_ok && actor_ok;
        if let Some(h) = helper {
            h.finish(apply, (apply && policy_step).then_some(t.tau));
        }
        if !apply {
            // A non-finite loss or gradient never reaches the weights.
            if let Some(h) = helper {
                self.take_back(h.slot());
            }
            self.skipped_updates += 1;
            tracing::warn!(run = %self.cfg.name(), critic_ok, actor_ok, "skipped a non-finite update");
            return times;
        }
        for ((critic, opt), g) in self
            .critics
            .iter_mut()
            .zip(&mut self.critic_opts)
            .zip(&critic_grads)
        {
            opt.step_params(critic, g);
        }
        let record = &self.tapes.record;
        record.recycle_matrices(critic_grads.into_iter().flatten());
        if let Some((actor_grads, kappa_grads)) = policy_grads {
            // In place, no copies: Adam on the networks, then Polyak on the targets.
            self.actor_opt.step_params(&mut self.actor, &actor_grads);
            if self.kappa.is_learned() {
                self.kappa_opt.step_params(&mut self.kappa, &kappa_grads);
            }
            record.recycle_matrices(actor_grads.into_iter().chain(kappa_grads));
            polyak(&mut self.actor_target, &self.actor, t.tau);
            for (target, critic) in self.critic_targets.iter_mut().zip(&self.critics) {
                polyak(target, critic, t.tau);
            }
            polyak(&mut self.kappa_target, &self.kappa, t.tau);
        }
        if let Some(h) = helper {
            self.take_back(h.slot());
        }
        self.updates += 1;
        lap(&mut times.optimiser_us);
        times
    }
}

/// Where one update's time went, in microseconds (see [`Trainer::update_timed`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateTimes {
    /// Sampling the minibatch and the TD targets (target actor, filter, target critics).
    pub targets_us: f64,
    /// Every critic's loss, forward and backward.
    pub critics_us: f64,
    /// Recording `J_H` (actor, filter, dynamics and critic through the horizon); 0 on an update
    /// without a policy step.
    pub objective_forward_us: f64,
    /// Its backward pass and reading the gradients; 0 without a policy step.
    pub objective_backward_us: f64,
    /// Adam on every network and the Polyak target updates.
    pub optimiser_us: f64,
}

impl UpdateTimes {
    /// Every phase with its name, in the order of an update.
    pub fn phases(&self) -> [(&'static str, f64); 5] {
        [
            ("targets", self.targets_us),
            ("critics", self.critics_us),
            ("objective_forward", self.objective_forward_us),
            ("objective_backward", self.objective_backward_us),
            ("optimiser", self.optimiser_us),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_finite_refuses_exactly_infinities_and_nan() {
        let finite = [
            0.0,
            -0.0,
            1.0,
            -3.5,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            5e-324,
        ];
        let ok = Mat::from_fn(3, 8, |i, j| finite[(i + j) % finite.len()]);
        assert!(all_finite(&[ok.clone(), Mat::zeros(0, 0)]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN] {
            let mut m = ok.clone();
            m[(2, 5)] = bad;
            assert!(!all_finite(&[ok.clone(), m]), "{bad}");
        }
    }
}
