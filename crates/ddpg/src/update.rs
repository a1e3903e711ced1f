//! One gradient update: the critics on TD targets, then (every `policy_delay` updates) the actor
//! and the class-K functions through the H-step objective, then the targets.

use amcbf_nets::{polyak, ActionLimits, Bound, Critic};
use amcbf_tape::{Mat, Tape};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::objective::{critic_loss, multi_step_objective, stack_states, td_targets, World};
use crate::run::RunConfig;
use crate::trainer::Trainer;

fn all_finite(mats: &[Mat<f64>]) -> bool {
    mats.iter()
        .all(|m| (0..m.ncols()).all(|j| m.col_as_slice(j).iter().all(|v| v.is_finite())))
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

    /// One gradient update: the critics every call; actor, class-K and every target every
    /// `training.policy_delay` updates (TD3's delayed policy update; 1 is DDPG).
    pub fn update(&mut self) {
        let batch_size = self.cfg.scenario.training.batch_size;
        let batch = self.replay.sample(batch_size, &mut self.rng);
        let noise = Self::target_noise(&self.cfg, self.actor.limits(), &mut self.rng, batch.len());
        let t = &self.cfg.scenario.training;
        let world = World {
            env: &self.env,
            filter: &self.filter,
            gamma: t.gamma,
            reward_scale: t.reward_scale,
        };
        // Critics: minimise (y - Q_i(s, u_R))^2 against the shared (clipped double-Q) target.
        let targets: Vec<&Critic> = self.critic_targets.iter().collect();
        let y = td_targets(
            &world,
            &self.actor_target,
            &self.kappa_target,
            &targets,
            &batch,
            noise.as_ref(),
        );
        let mut critic_grads = Vec::with_capacity(self.critics.len());
        let mut critic_ok = true;
        for critic in &self.critics {
            let mut tape = Tape::new();
            let critic = Bound::trainable(critic, &mut tape);
            let loss = critic_loss(&mut tape, &world, critic.model, &critic.vars, &batch, &y);
            let grads = tape.backward(loss);
            let g = critic.grads(&grads);
            critic_ok &= tape.scalar(loss).is_finite() && all_finite(&g);
            critic_grads.push(g);
        }
        // Actor and class-K: maximise J_H through the filter, on the delayed schedule.
        let policy_step = self.updates % t.policy_delay == 0;
        let mut policy_grads = None;
        let mut actor_ok = true;
        if policy_step {
            let (x0, goal) = stack_states(&batch, false);
            let mut tape = Tape::new();
            let actor = Bound::trainable(&self.actor, &mut tape);
            let kappa = Bound::trainable(&self.kappa, &mut tape);
            let critic = Bound::frozen(&self.critics[0], &mut tape);
            let (j, _) = multi_step_objective(
                &mut tape,
                &world,
                &actor,
                &kappa,
                &critic,
                &x0,
                &goal,
                self.cfg.horizon(),
            );
            let neg = tape.neg(j);
            let grads = tape.backward(neg);
            let actor_grads = actor.grads(&grads);
            let kappa_grads = kappa.grads(&grads);
            actor_ok =
                tape.scalar(j).is_finite() && all_finite(&actor_grads) && all_finite(&kappa_grads);
            policy_grads = Some((actor_grads, kappa_grads));
        }
        if !(critic_ok && actor_ok) {
            // A non-finite loss or gradient never reaches the weights.
            self.skipped_updates += 1;
            tracing::warn!(run = %self.cfg.name(), critic_ok, actor_ok, "skipped a non-finite update");
            return;
        }
        for ((critic, opt), g) in self
            .critics
            .iter_mut()
            .zip(&mut self.critic_opts)
            .zip(&critic_grads)
        {
            opt.step_params(critic, g);
        }
        if let Some((actor_grads, kappa_grads)) = policy_grads {
            // In place, no copies: Adam on the networks, then Polyak on the targets.
            self.actor_opt.step_params(&mut self.actor, &actor_grads);
            if self.kappa.is_learned() {
                self.kappa_opt.step_params(&mut self.kappa, &kappa_grads);
            }
            polyak(&mut self.actor_target, &self.actor, t.tau);
            for (target, critic) in self.critic_targets.iter_mut().zip(&self.critics) {
                polyak(target, critic, t.tau);
            }
            polyak(&mut self.kappa_target, &self.kappa, t.tau);
        }
        self.updates += 1;
    }
}
