//! One gradient update of Algorithm 1 in TD3's form (Fujimoto et al. 2018; laid out as CleanRL's
//! `td3_continuous_action.py`): the critics on clipped double-Q targets through the filter,
//! then every `policy_delay` updates the actor and the class-K functions through `J_H`, then
//! Polyak.

use crate::batch::{Minibatch, Scored};
use crate::objective::World;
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
            let next =
                self.policy
                    .target_action(&mut tapes.inference, &world, &batch, eps.as_ref());
            let y = self
                .critics
                .td_targets(&mut tapes.inference, &world, next, &batch);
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
            let first = &mut self.critics.nets[0];
            let objective = {
                let _phase = clock.phase(Phase::ObjectiveForward);
                let horizon = self.cfg.horizon();
                self.policy
                    .record_objective(&mut tapes.record, &world, first, &batch, horizon)
            };
            let _phase = clock.phase(Phase::ObjectiveBackward);
            self.policy.gradients(&mut tapes.record, first, objective)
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
