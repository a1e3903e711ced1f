//! One gradient update: the critics on TD targets, then (every `policy_delay` updates) the actor
//! and the class-K functions through the H-step objective, then the targets.

use amcbf_nets::{give_back, polyak, ActionLimits, Bound, Critic, Params};
use amcbf_tape::Mat;
use std::sync::Arc;
use std::time::Instant;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::critics::{CriticBatch, CriticSide, TdScales};
use crate::objective::{fold_min, multi_step_objective, target_action, World};
use crate::run::RunConfig;
use crate::trainer::Trainer;
use crate::twin::{Helper, Lent, Share};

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

    /// The helper thread for the critic side, started on first use, when the trainer has
    /// [`Trainer::with_threads`] of 2 or more.
    fn helper(&mut self) -> Option<Arc<Helper>> {
        if self.threads < 2 {
            return None;
        }
        let features = self.env.features();
        let helper = self
            .helper
            .get_or_insert_with(|| Arc::new(Helper::spawn(features.clone())));
        Some(Arc::clone(helper))
    }

    /// The actor's and the class-K functions' gradients of `-J_H` from the states `x0` and goals
    /// `goal`, with `first` (the first critic) frozen, and whether `J_H` and both gradients are
    /// finite. The parameters are lent to the record tape and back before this returns.
    fn policy_gradients(
        &mut self,
        first: &mut Critic,
        x0: &Mat<f64>,
        goal: &Mat<f64>,
        laps: &mut Laps,
        times: &mut UpdateTimes,
    ) -> PolicyGrads {
        let world = World::new(&self.env, &self.filter, &self.cfg.scenario.training);
        let tape = &mut self.tapes.record;
        tape.clear();
        // Lent as the critics were, and back before the optimiser steps.
        let (actor_vars, kappa_vars, critic_vars) = (
            self.actor.lend(tape),
            self.kappa.lend(tape),
            first.lend_frozen(tape),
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
            model: &*first,
            vars: critic_vars,
        };
        let (j, _) = multi_step_objective(
            tape,
            &world,
            &actor,
            &kappa,
            &critic,
            x0,
            goal,
            self.cfg.horizon(),
        );
        let neg = tape.neg(j);
        laps.lap(&mut times.objective_forward_us);
        let mut grads = tape.backward(neg);
        let actor_grads = actor.take_grads(&mut grads);
        let kappa_grads = kappa.take_grads(&mut grads);
        tape.recycle(grads);
        let finite =
            tape.scalar(j).is_finite() && all_finite(&actor_grads) && all_finite(&kappa_grads);
        let lent = (actor.vars, kappa.vars, critic.vars);
        give_back(
            tape,
            [
                (&mut self.actor as &mut dyn Params, lent.0),
                (&mut self.kappa, lent.1),
                (first, lent.2),
            ],
        );
        laps.lap(&mut times.objective_backward_us);
        PolicyGrads {
            actor: actor_grads,
            kappa: kappa_grads,
            finite,
        }
    }

    /// One gradient update: the critics every call; actor, class-K and every target every
    /// `training.policy_delay` updates (TD3's delayed policy update; 1 is DDPG).
    pub fn update(&mut self) {
        self.update_timed();
    }

    /// [`Trainer::update`], timing its phases (for benchmarks: where an update's time goes).
    ///
    /// The phases are timed on the calling thread. With a helper thread
    /// ([`Trainer::with_threads`]) the critic side runs there beside the target action and the
    /// policy step, and `critics_us` is this thread's own share of the critics (on updates
    /// without a policy step) and its wait for the helper.
    pub fn update_timed(&mut self) -> UpdateTimes {
        let mut times = UpdateTimes::default();
        let mut laps = Laps(Instant::now());
        let helper = self.helper();
        let helper = helper.as_deref();
        let batch_size = self.cfg.scenario.training.batch_size;
        let batch = self.replay.sample(batch_size, &mut self.rng);
        let noise = Self::target_noise(&self.cfg, self.actor.limits(), &mut self.rng, batch.len());
        let critic_batch = CriticBatch::of(&batch);
        let t = &self.cfg.scenario.training;
        let world = World::new(&self.env, &self.filter, t);
        let scales = TdScales::from(&world);
        let (policy_step, rate) = (self.updates % t.policy_delay == 0, t.tau);
        // The critics, their targets and optimisers are lent for this update: kept on this
        // thread, or lent to the helper (all of them; or the last ones on an update without a
        // policy step, when this thread would otherwise only wait), and come back at its end.
        let mut mine = Some(CriticSide {
            nets: std::mem::take(&mut self.critics),
            targets: std::mem::take(&mut self.critic_targets),
            opts: std::mem::take(&mut self.critic_opts),
        });
        if let (Some(h), Some(side)) = (helper, &mut mine) {
            let (theirs, share) = if !policy_step && side.nets.len() > 1 {
                (side.split_off(1), Share::Last)
            } else {
                let all = mine.take().expect("the critics are here");
                (
                    all,
                    Share::All {
                        copy_first: policy_step,
                    },
                )
            };
            h.start(Lent {
                side: theirs,
                batch: critic_batch.clone(),
                scales,
                share,
            });
        }
        laps.lap(&mut times.critics_us);
        // Critics: minimise (y - Q_i(s, u_R))^2 against the shared (clipped double-Q) target.
        let inference = &mut self.tapes.inference;
        let (o1, u_r) = target_action(
            inference,
            &world,
            &self.actor_target,
            &self.kappa_target,
            critic_batch.x_next.as_ref(),
            critic_batch.goal.as_ref(),
            noise.as_ref(),
        );
        if let Some(h) = helper {
            h.target_action(
                inference.value(o1).to_owned(),
                inference.value(u_r).to_owned(),
            );
        }
        laps.lap(&mut times.targets_us);
        let mut local = match mine {
            Some(mut side) => {
                // Recorded after the target action (the helper records its critics meanwhile):
                // the values are still in cache for their backward pass.
                let rec =
                    side.record_values(&mut self.tapes.record, self.env.features(), &critic_batch);
                laps.lap(&mut times.critics_us);
                let y = match helper {
                    // The helper holds the last critics (`Share::Last`): the minimum over the
                    // critics in order, this thread's first, the helper's after.
                    Some(h) => {
                        let mut qmin = vec![f64::INFINITY; critic_batch.r.len()];
                        let theirs = h.target_values();
                        for q in side.target_values(inference, o1, u_r).iter().chain(&theirs) {
                            fold_min(&mut qmin, q.as_ref());
                        }
                        let y = critic_batch.td_values(&qmin, scales);
                        h.targets(y.clone());
                        y
                    }
                    None => side.td_targets(inference, o1, u_r, &critic_batch, scales),
                };
                laps.lap(&mut times.targets_us);
                let grads = side.gradients(&mut self.tapes.record, rec, y);
                laps.lap(&mut times.critics_us);
                Some((side, grads))
            }
            None => None,
        };
        // Actor and class-K: maximise J_H through the filter, on the delayed schedule, with the
        // first critic frozen (as it was before this update's critic step: on the helper, a
        // copy it made before).
        let mut policy_grads = None;
        let mut actor_ok = true;
        if policy_step {
            let mut copy = helper.map(Helper::first_critic);
            let first = match (&mut local, &mut copy) {
                (Some((side, _)), _) => &mut side.nets[0],
                (None, Some(copy)) => copy,
                (None, None) => unreachable!("the critics are here or on the helper"),
            };
            let (x0, goal) = (&critic_batch.x, &critic_batch.goal);
            let grads = self.policy_gradients(first, x0, goal, &mut laps, &mut times);
            actor_ok = grads.finite;
            policy_grads = Some(grads);
        }
        let mut critic_ok = local.as_ref().is_none_or(|(_, grads)| grads.finite);
        if let Some(h) = helper {
            critic_ok &= h.critics_finite();
            laps.lap(&mut times.critics_us);
        }
        // A non-finite loss or gradient never reaches the weights.
        let apply = critic_ok && actor_ok;
        let tau = (apply && policy_step).then_some(rate);
        // In place, no copies: Adam on the networks, then Polyak on the targets (the helper's
        // critics meanwhile on the helper).
        if let Some(h) = helper {
            h.finish(apply, tau);
        }
        let record = &self.tapes.record;
        let stepped = local.map(|(mut side, grads)| {
            if apply {
                side.step(record, grads.grads, tau);
            }
            side
        });
        if let (true, Some(grads)) = (apply, policy_grads) {
            self.actor_opt.step_params(&mut self.actor, &grads.actor);
            if self.kappa.is_learned() {
                self.kappa_opt.step_params(&mut self.kappa, &grads.kappa);
            }
            record.recycle_matrices(grads.actor.into_iter().chain(grads.kappa));
            polyak(&mut self.actor_target, &self.actor, rate);
            polyak(&mut self.kappa_target, &self.kappa, rate);
        }
        let side = match (stepped, helper) {
            (Some(mut side), Some(h)) => {
                side.append(h.side());
                side
            }
            (Some(side), None) => side,
            (None, Some(h)) => h.side(),
            (None, None) => unreachable!("the critics are here or on the helper"),
        };
        self.critics = side.nets;
        self.critic_targets = side.targets;
        self.critic_opts = side.opts;
        if !apply {
            self.skipped_updates += 1;
            tracing::warn!(run = %self.cfg.name(), critic_ok, actor_ok, "skipped a non-finite update");
            return times;
        }
        self.updates += 1;
        laps.lap(&mut times.optimiser_us);
        times
    }
}

/// The policy step's gradients, and whether `J_H` and they are finite.
struct PolicyGrads {
    actor: Vec<Mat<f64>>,
    kappa: Vec<Mat<f64>>,
    finite: bool,
}

/// A stopwatch of consecutive phases.
struct Laps(Instant);

impl Laps {
    /// Adds the time since the last lap to `into`.
    fn lap(&mut self, into: &mut f64) {
        let now = Instant::now();
        *into += (now - self.0).as_secs_f64() * 1e6;
        self.0 = now;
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
