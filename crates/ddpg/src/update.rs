//! One gradient update of Algorithm 1 in TD3's form (Fujimoto et al. 2018; laid out as CleanRL's
//! `td3_continuous_action.py`): the critics on clipped double-Q targets through the filter,
//! then every `policy_delay` updates the actor and the class-K functions through `J_H`, then
//! Polyak.

use crate::batch::{Minibatch, Scored};
use amcbf_nets::Critic;

use crate::objective::{td_targets, World};
use crate::timing::{Phase, UpdateTimes};
use crate::trainer::Trainer;

impl Trainer {
    /// One gradient update: the critics every call; the actor, the class-K functions and every
    /// target every `training.policy_delay` updates (TD3's delayed policy update; 1 is DDPG).
    /// A non-finite loss or gradient skips the update (counted in
    /// [`Trainer::skipped_updates`]) and never reaches the weights.
    pub fn update(&mut self) {
        let t = &self.cfg.scenario.training;
        let world = World {
            filtered: self.cfg.method.filter_in_learner(),
            ..World::new(&self.env, &self.filter, t)
        };
        let (clock, tapes) = (&self.clock, &mut self.tapes);
        // Sample a minibatch; y = r + gamma (1 - done) min_i Q'_i(s', filter(mu'(s') + eps, kappa')).
        let (batch, y) = {
            let _phase = clock.phase(Phase::Targets);
            let sample = self.replay.sample_indices(t.batch_size, &mut self.rng);
            let scored = if world.filtered {
                Scored::Applied
            } else {
                Scored::Proposed
            };
            let batch = Minibatch::gather(&self.replay, &sample, scored);
            let smoothing = (t.target_noise, t.target_noise_clip);
            let eps = self
                .policy
                .target_noise(smoothing, &mut self.rng, batch.r.len());
            let targets: Vec<&Critic> = self.critics.targets.iter().collect();
            let y = td_targets(
                &mut tapes.inference,
                &world,
                (&self.policy.actor_target, &self.policy.kappa_target),
                &targets,
                &batch,
                eps.as_ref(),
            );
            (batch, y)
        };
        // The critic step: every critic's (Q_i(s, u_R) - y)^2.
        let critic_grads = {
            let _phase = clock.phase(Phase::Critics);
            self.critics
                .gradients(&mut tapes.record, self.env.features(), &batch, y)
        };
        // The delayed policy step: -J_H through actor, filter and dynamics, for the actor and
        // the class-K functions, with the first critic as it was before this update.
        let policy_grads = self.updates.is_multiple_of(t.policy_delay).then(|| {
            let rollout = (&batch, self.cfg.horizon());
            let first = &mut self.critics.nets[0];
            self.policy
                .gradients(&mut tapes.record, &world, first, rollout, clock)
        });
        let (critic_ok, actor_ok) = (
            critic_grads.finite,
            policy_grads.as_ref().is_none_or(|g| g.finite),
        );
        if !(critic_ok && actor_ok) {
            self.skipped_updates += 1;
            tracing::warn!(run = %self.cfg.name(), critic_ok, actor_ok, "skipped a non-finite update");
            return;
        }
        // Adam; after a policy step, Polyak on every target.
        let _phase = clock.phase(Phase::Optimiser);
        self.critics.step(&tapes.record, critic_grads);
        if let Some(grads) = policy_grads {
            self.policy.step(&tapes.record, grads);
            self.critics.soft_update(t.tau);
            self.policy.soft_update(t.tau);
        }
        self.updates += 1;
    }

    /// [`Trainer::update`], with the wall time of each of its phases (for benchmarks).
    pub fn update_timed(&mut self) -> UpdateTimes {
        self.clock.start();
        self.update();
        self.clock.stop()
    }
}
