//! One gradient update: the critics on TD targets, then (every `policy_delay` updates) the actor
//! and the class-K functions through the H-step objective, then the targets.

use amcbf_nets::{polyak_update, ActionLimits, Critic};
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
            let cv = critic.bind(&mut tape);
            let loss = critic_loss(&mut tape, &world, critic, &cv, &batch, &y);
            let grads = tape.backward(loss);
            let g: Vec<Mat<f64>> = cv.iter().map(|v| grads.wrt(*v)).collect();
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
            let av = self.actor.bind(&mut tape);
            let kv = self.kappa.bind(&mut tape);
            let cvf = self.critics[0].bind_frozen(&mut tape);
            let (j, _) = multi_step_objective(
                &mut tape,
                &world,
                &self.actor,
                &av,
                &self.kappa,
                &kv,
                &self.critics[0],
                &cvf,
                &x0,
                &goal,
                self.cfg.horizon(),
            );
            let neg = tape.neg(j);
            let grads = tape.backward(neg);
            let actor_grads: Vec<Mat<f64>> = av.iter().map(|v| grads.wrt(*v)).collect();
            let kappa_grads: Vec<Mat<f64>> = kv.iter().flatten().map(|v| grads.wrt(*v)).collect();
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
            opt.step(critic.params_mut(), g);
        }
        if let Some((actor_grads, kappa_grads)) = policy_grads {
            self.actor_opt.step(self.actor.params_mut(), &actor_grads);
            if self.kappa.is_learned() {
                let mut k = self.kappa.params();
                self.kappa_opt.step(&mut k, &kappa_grads);
                self.kappa.set_params(&k);
            }
            polyak_update(self.actor_target.params_mut(), self.actor.params(), t.tau);
            for (target, critic) in self.critic_targets.iter_mut().zip(&self.critics) {
                polyak_update(target.params_mut(), critic.params(), t.tau);
            }
            if self.kappa.is_learned() {
                let mut kt = self.kappa_target.params();
                polyak_update(&mut kt, &self.kappa.params(), t.tau);
                self.kappa_target.set_params(&kt);
            }
        }
        self.updates += 1;
    }
}
