//! One gradient update of Algorithm 1 in TD3's form (Fujimoto et al. 2018; laid out as CleanRL's
//! `td3_continuous_action.py`): the critics step on clipped double-Q targets through the
//! filter, then every `policy_delay` updates the actor and the class-K functions step through
//! `J_H` with the first critic as just updated, then Polyak.

use amcbf_nets::Critic;

use crate::batch::{Minibatch, Scored};
use crate::objective::{td_targets, World};
use crate::timing::{Phase, UpdateTimes};
use crate::trainer::Trainer;

impl Trainer {
    /// One gradient update: the critics every call; then the actor, the class-K functions and
    /// every target every `training.policy_delay` updates (TD3's delayed policy update; 1 is
    /// DDPG). A non-finite loss or gradient never reaches the weights: a critic's skips the
    /// whole update, the policy's skips the policy step after the critics stepped (each
    /// counted in [`Trainer::skipped_updates`]).
    pub fn update(&mut self) {
        let t = &self.cfg.scenario.training;
        let world = World::new(&self.env, &self.filter, t, self.cfg.method);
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
        if !critic_grads.finite {
            self.skip("critic");
            return;
        }
        {
            let _phase = clock.phase(Phase::Optimiser);
            self.critics.step(&tapes.record, critic_grads);
        }
        // The delayed policy step: -J_H through actor, filter and dynamics, for the actor and
        // the class-K functions, with the first critic as it now is; then Polyak on every target.
        if self.updates.is_multiple_of(t.policy_delay) {
            let rollout = (&batch, self.cfg.horizon());
            let first = &mut self.critics.nets[0];
            let grads = self
                .policy
                .gradients(&mut tapes.record, &world, first, rollout, clock);
            if grads.finite {
                let _phase = clock.phase(Phase::Optimiser);
                self.policy.step(&tapes.record, grads);
                self.critics.soft_update(t.tau);
                self.policy.soft_update(t.tau);
            } else {
                self.skip("policy");
            }
        }
        self.updates += 1;
    }

    /// Counts and reports a step skipped for a non-finite loss or gradient.
    fn skip(&mut self, step: &str) {
        self.skipped_updates += 1;
        tracing::warn!(run = %self.cfg.name(), step, "skipped a non-finite step");
    }

    /// [`Trainer::update`], with the wall time of each of its phases (for benchmarks).
    pub fn update_timed(&mut self) -> UpdateTimes {
        self.clock.start();
        self.update();
        self.clock.stop()
    }
}
