//! Algorithm 1 of the paper: DDPG with every action rectified by the CBF safety filter, the
//! actor and the class-K functions trained together through the filter with the H-step
//! objective, and target copies of actor, critic and class-K.

use amcbf_envs::{
    evaluate, evaluate_first, nominal_action, CriticKind, Env, EpisodeEnd, EpisodeRecord,
    EvalMetrics, Kappa, SafetyFilter, Scenario, GOAL_DIM,
};
use amcbf_nets::{ActionLimits, Actor, Adam, Critic};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::critics::Critics;
use crate::method::Method;
use crate::noise::Exploration;
use crate::policy::Policy;
use crate::replay::{ReplayBuffer, Transition};
use crate::run::{CurvePoint, EpisodeLog, Progress, RunConfig, RunOutput, TrainError};
use crate::timing::PhaseClock;

/// A DDPG run with the safety filter in the loop.
pub struct Trainer {
    pub(crate) cfg: RunConfig,
    pub(crate) env: Env,
    pub(crate) filter: SafetyFilter,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) noise: Exploration,
    pub(crate) replay: ReplayBuffer,
    pub(crate) policy: Policy,
    pub(crate) critics: Critics,
    pub(crate) curve: Vec<CurvePoint>,
    pub(crate) episode: usize,
    pub(crate) total_steps: usize,
    pub(crate) updates: usize,
    pub(crate) skipped_updates: usize,
    pub(crate) episodes: Vec<EpisodeLog>,
    pub(crate) checkpoint: Option<std::path::PathBuf>,
    /// Tapes kept across updates, so that their memory is recycled (not part of a checkpoint).
    pub(crate) tapes: Tapes,
    /// Times the update's phases when asked ([`Trainer::update_timed`]).
    pub(crate) clock: PhaseClock,
    /// The last learning-curve checkpoint that evaluated every evaluation episode, with the
    /// episode and update count it was made at: the final evaluation when nothing has changed
    /// since (a policy is evaluated the same way twice), instead of running it again.
    pub(crate) full_eval: Option<FullEval>,
}

/// A full evaluation and when it was made: `(episode, updates, (metrics, episodes))`.
pub(crate) type FullEval = (usize, usize, (EvalMetrics, Vec<EpisodeRecord>));

/// The update's scratch tapes.
pub(crate) struct Tapes {
    /// Records the critic and policy losses.
    pub(crate) record: amcbf_tape::Tape,
    /// Computes the TD targets.
    pub(crate) inference: amcbf_tape::Tape,
}

impl Tapes {
    /// Both tapes with their matrix products in `products`' precision.
    fn new(products: amcbf_tape::Products) -> Self {
        Self {
            record: amcbf_tape::Tape::new().with_products(products),
            inference: amcbf_tape::Tape::inference().with_products(products),
        }
    }
}

/// The actor's limits from the scenario: the box when there is one (a norm bound is enforced by
/// the filter), else the ball (of radius 1 without a norm bound).
pub fn action_limits(s: &Scenario) -> ActionLimits {
    match (&s.system.limits.bounds, s.system.limits.norm) {
        (Some(b), _) => ActionLimits::Box {
            lower: b.lower.clone(),
            upper: b.upper.clone(),
        },
        (None, Some(r)) => ActionLimits::Ball {
            dim: s.control_dim(),
            radius: r,
        },
        (None, None) => ActionLimits::Ball {
            dim: s.control_dim(),
            radius: 1.0,
        },
    }
}

impl Trainer {
    /// A fresh run.
    pub fn new(cfg: RunConfig) -> Result<Self, TrainError> {
        cfg.scenario.validate()?;
        let s = &cfg.scenario;
        let t = &s.training;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.stream_seed());
        let env = Env::new(s);
        let obs_dim = env.obs_dim();
        let limits = action_limits(s);
        let half_range = limits.half_range();
        let actor = Actor::new(obs_dim, &t.hidden, limits, &mut rng)?;
        let controls = s.control_dim();
        let mut critics = vec![Critic::new(obs_dim, controls, &t.hidden, &mut rng)?];
        let kappa = match cfg.fixed_gains()? {
            Some(gains) => Kappa::linear(&gains)?,
            None if cfg.method.contextual() => s.class_k_contextual(&mut rng)?,
            None => s.class_k_networks(&mut rng)?,
        };
        if t.critic == CriticKind::Twin {
            critics.push(Critic::new(obs_dim, controls, &t.hidden, &mut rng)?);
        }
        let adam = |lr| Adam::new(lr).with_clip_norm(t.grad_clip);
        // The networks' moments in f32 where their products are (the class-K functions' stay
        // f64, as their values are).
        let network_adam = |lr| match t.products.on_tape() {
            amcbf_tape::Products::F32 => adam(lr).with_f32_state(),
            amcbf_tape::Products::F64 => adam(lr),
        };
        Ok(Self {
            filter: SafetyFilter::new(s),
            noise: Exploration::new(t.noise.clone(), half_range, s.system.dt),
            replay: ReplayBuffer::new(t.buffer_capacity),
            policy: Policy::new(actor, kappa, network_adam(t.actor_lr), adam(t.class_k_lr)),
            critics: Critics::new(critics, &network_adam(t.critic_lr)),
            env,
            rng,
            episode: 0,
            total_steps: 0,
            updates: 0,
            skipped_updates: 0,
            episodes: Vec::new(),
            curve: Vec::new(),
            checkpoint: None,
            tapes: Tapes::new(t.products.on_tape()),
            clock: PhaseClock::default(),
            full_eval: None,
            cfg,
        })
    }

    /// Writes a checkpoint to `path` every `training.checkpoint_every` episodes (when positive)
    /// and at the end of [`Trainer::run`].
    pub fn with_checkpoints(mut self, path: std::path::PathBuf) -> Self {
        self.checkpoint = Some(path);
        self
    }

    /// Writes the checkpoint, when one is asked for. A failed write (a full disk) stops the run
    /// with the error: the file is left as it was, so a rerun resumes from the checkpoint before.
    pub(crate) fn checkpoint_now(&self) -> Result<(), TrainError> {
        match &self.checkpoint {
            Some(path) => self.save_checkpoint(path),
            None => Ok(()),
        }
    }

    /// The run's configuration.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }
    /// The actor.
    pub fn actor(&self) -> &Actor {
        &self.policy.actor
    }
    /// The (first) critic.
    pub fn critic(&self) -> &Critic {
        &self.critics.nets[0]
    }
    /// Every critic (two with clipped double-Q).
    pub fn critics(&self) -> &[Critic] {
        &self.critics.nets
    }
    /// The class-K functions.
    pub fn kappa(&self) -> &Kappa {
        &self.policy.kappa
    }
    /// The replay buffer (for inspection and tests).
    pub fn replay_mut(&mut self) -> &mut ReplayBuffer {
        &mut self.replay
    }

    /// Updates skipped because a loss or gradient was not finite.
    pub fn skipped_updates(&self) -> usize {
        self.skipped_updates
    }

    /// Episodes trained so far.
    pub fn episodes_done(&self) -> usize {
        self.episode
    }

    /// The reset seed of training episode `k` (disjoint from evaluation seeds).
    fn episode_seed(&self, k: usize) -> u64 {
        1_000_000_000 + self.cfg.stream_seed() * 1_000_000 + k as u64
    }

    /// Trains `episodes` more episodes (or none for `nominal`), calling `progress` after each;
    /// stops at a checkpoint that cannot be written (see [`Trainer::with_checkpoints`]).
    pub fn train(
        &mut self,
        episodes: usize,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<(), TrainError> {
        if self.cfg.method == Method::Nominal {
            return Ok(());
        }
        let end = self.episode + episodes;
        while self.episode < end {
            let log = self.train_episode();
            tracing::info!(
                run = %self.cfg.name(),
                episode = log.episode,
                ret = log.ret,
                success = log.end == EpisodeEnd::Goal,
                infeasible_steps = log.infeasible_steps,
                "episode"
            );
            self.episodes.push(log.clone());
            self.episode += 1;
            let every = self.cfg.scenario.training.eval_every;
            if every > 0 && self.episode.is_multiple_of(every) {
                let episodes =
                    self.cfg
                        .scenario
                        .evaluation
                        .curve_episodes_at(self.episode, end, every);
                let (eval, records) = self.evaluate_first(episodes);
                if episodes == self.cfg.scenario.evaluation.episodes {
                    let full = (eval.clone(), records);
                    self.full_eval = Some((self.episode, self.updates, full));
                }
                self.curve.push(CurvePoint {
                    episode: self.episode,
                    eval,
                    episodes,
                });
            }
            let every = self.cfg.scenario.training.checkpoint_every;
            if every > 0 && self.episode.is_multiple_of(every) && self.episode < end {
                self.checkpoint_now()?;
            }
            progress(&Progress {
                done: self.episode,
                total: end,
                last: log,
            });
        }
        Ok(())
    }

    /// One episode of Algorithm 1.
    fn train_episode(&mut self) -> EpisodeLog {
        let t = self.cfg.scenario.training.clone();
        let limits = self.policy.limits().clone();
        // Initialise a random process for exploration; receive the initial observation.
        self.noise.reset();
        let mut obs = self.env.reset(self.episode_seed(self.episode));
        // The episode's task: the filter guards its obstacles, and every transition keeps them.
        self.filter.set_obstacles(self.env.obstacles());
        let obstacles: Vec<f64> = self.env.task_rows()[GOAL_DIM..].to_vec();
        let (mut ret, mut discounted, mut discount, mut infeasible) = (0.0, 0.0, 1.0, 0);
        loop {
            // Select a_t = mu(s_t) + N_t (uniform random actions during warm-up).
            let mut u_rl = if self.total_steps < t.warmup_steps {
                self.random_action(&limits)
            } else {
                let mu = self.policy.actor.act(&obs);
                let n = self.noise.sample(&mut self.rng);
                mu.iter().zip(n).map(|(a, b)| a + b).collect()
            };
            limits.project(&mut u_rl);
            // Rectify the action with the CBF-QP for safe exploration.
            let state = self.env.state().clone();
            let safe = self.filter.filter(&state.x, &u_rl, &self.policy.kappa);
            infeasible += usize::from(safe.infeasible);
            // Execute u_R, observe r_t and s_{t+1}; store the transition.
            let step = self.env.step(&safe.u);
            self.replay.push(Transition {
                x: state.x,
                goal: state.goal,
                obstacles: obstacles.clone(),
                u_rl,
                u_r: safe.u,
                r: step.reward,
                x_next: self.env.state().x.clone(),
                done: step.end.is_some_and(EpisodeEnd::is_terminal),
            });
            ret += step.reward;
            discounted += discount * step.reward;
            discount *= t.gamma;
            self.total_steps += 1;
            // Sample a minibatch; update critic, then actor and class-K; then the targets.
            let ready = self.total_steps >= t.warmup_steps && self.replay.len() >= t.batch_size;
            if ready && self.total_steps.is_multiple_of(t.update_every) {
                self.update();
            }
            obs = step.obs;
            if let Some(end) = step.end {
                return EpisodeLog {
                    episode: self.episode,
                    ret,
                    discounted,
                    end,
                    steps: self.env.state().t,
                    infeasible_steps: infeasible,
                };
            }
        }
    }

    fn random_action(&mut self, limits: &ActionLimits) -> Vec<f64> {
        match limits {
            ActionLimits::Box { lower, upper } => (0..lower.len())
                .map(|i| self.rng.random_range(lower[i]..upper[i]))
                .collect(),
            ActionLimits::Ball { radius, dim } => (0..*dim)
                .map(|_| self.rng.random_range(-radius..*radius))
                .collect(),
        }
    }

    /// The deterministic policy (no noise) on the scenario's evaluation episodes.
    pub fn evaluate(&self) -> (EvalMetrics, Vec<EpisodeRecord>) {
        self.evaluate_first(self.cfg.scenario.evaluation.episodes)
    }

    /// [`Trainer::evaluate`] on the first `episodes` of the evaluation episodes.
    pub fn evaluate_first(&self, episodes: usize) -> (EvalMetrics, Vec<EpisodeRecord>) {
        let s = &self.cfg.scenario;
        if self.cfg.method == Method::Nominal {
            return evaluate_first(s, episodes, &self.policy.kappa, &mut |state, _| {
                nominal_action(s, state)
            });
        }
        evaluate_first(s, episodes, &self.policy.kappa, &mut |_, obs| {
            self.policy.actor.act(obs)
        })
    }

    /// The filter without the learned policy: the nominal controller behind this run's class-K
    /// functions (learned, or the method's linear gains) on the scenario's evaluation episodes,
    /// so a success or a safety gain can be split between the filter and the policy.
    pub fn evaluate_filter_alone(&self) -> (EvalMetrics, Vec<EpisodeRecord>) {
        let s = &self.cfg.scenario;
        evaluate(s, &self.policy.kappa, &mut |state, _| {
            nominal_action(s, state)
        })
    }

    /// Trains the scenario's episodes (or `episodes`), writes the final checkpoint (when asked
    /// for) and evaluates; an error when a checkpoint cannot be written.
    pub fn run(
        &mut self,
        episodes: Option<usize>,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<RunOutput, TrainError> {
        let total = episodes.unwrap_or(self.cfg.scenario.training.episodes);
        self.train(total.saturating_sub(self.episode), progress)?;
        self.checkpoint_now()?;
        Ok(self.output())
    }

    /// The evaluation and the logs of the run so far.
    pub fn output(&self) -> RunOutput {
        let (eval, eval_episodes) = match &self.full_eval {
            Some((episode, updates, full))
                if (*episode, *updates) == (self.episode, self.updates) =>
            {
                full.clone()
            }
            _ => self.evaluate(),
        };
        RunOutput {
            eval,
            eval_episodes,
            episodes: self.episodes.clone(),
            updates: self.updates,
            skipped_updates: self.skipped_updates,
            curve: self.curve.clone(),
        }
    }
}
