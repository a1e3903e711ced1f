//! Algorithm 1 of the paper: DDPG with every action rectified by the CBF safety filter, the
//! actor and the class-K functions trained together through the filter with the H-step
//! objective, and target copies of actor, critic and class-K.

use std::path::Path;

use amcbf_envs::{
    evaluate, nominal_action, CriticKind, Env, EpisodeEnd, EpisodeRecord, EvalMetrics, Kappa,
    SafetyFilter, Scenario,
};
use amcbf_nets::{polyak_update, ActionLimits, Actor, Adam, Checkpoint, Critic, NetsError};
use amcbf_tape::{Mat, Tape};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::method::Method;
use crate::noise::Exploration;
use crate::objective::{critic_loss, multi_step_objective, stack_states, td_targets, World};
use crate::replay::{ReplayBuffer, Transition};

/// Why a run could not start, resume or save.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// A network could not be built or restored.
    #[error(transparent)]
    Nets(#[from] NetsError),
    /// A checkpoint file could not be read or written.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// One run: a scenario, a method and a seed. Every hyper-parameter comes from the scenario.
#[derive(Clone, Debug)]
pub struct RunConfig {
    /// The experiment.
    pub scenario: Scenario,
    /// The method.
    pub method: Method,
    /// The run seed; every random generator of the run is seeded from it.
    pub seed: u64,
}

impl RunConfig {
    /// The run's name: scenario, method and seed.
    pub fn name(&self) -> String {
        format!(
            "{}/{}/seed-{}",
            self.scenario.name,
            self.method.name(),
            self.seed
        )
    }

    /// The horizon `H` of the method.
    pub fn horizon(&self) -> usize {
        match self.method {
            Method::Amcbf => self.scenario.training.horizon,
            _ => 0,
        }
    }
}

/// One training episode, as logged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLog {
    /// Episode index.
    pub episode: usize,
    /// Sum of rewards.
    pub ret: f64,
    /// Discounted return.
    pub discounted: f64,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Steps.
    pub steps: usize,
    /// Steps with an infeasible CBF-QP.
    pub infeasible_steps: usize,
}

/// The deterministic policy's evaluation after some training episodes (the learning curve).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Training episodes done.
    pub episode: usize,
    /// The evaluation metrics then.
    pub eval: EvalMetrics,
}

/// What the command line hears after each episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Progress {
    /// Episodes finished.
    pub done: usize,
    /// Episodes in the run.
    pub total: usize,
    /// The episode just finished.
    pub last: EpisodeLog,
}

/// A finished run.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// Evaluation metrics of the final deterministic policy.
    pub eval: EvalMetrics,
    /// The evaluation episodes.
    pub eval_episodes: Vec<EpisodeRecord>,
    /// The training episodes.
    pub episodes: Vec<EpisodeLog>,
    /// Gradient updates made.
    pub updates: usize,
    /// Updates skipped because a loss or gradient was not finite.
    pub skipped_updates: usize,
    /// Evaluations every `training.eval_every` episodes.
    pub curve: Vec<CurvePoint>,
}

/// Everything a run needs to resume exactly.
#[derive(Serialize, Deserialize)]
struct RunState {
    format_version: u32,
    name: String,
    episode: usize,
    total_steps: usize,
    updates: usize,
    skipped_updates: usize,
    rng: ChaCha8Rng,
    nets: Vec<Checkpoint>,
    optimisers: Vec<Adam>,
    replay: ReplayBuffer,
    episodes: Vec<EpisodeLog>,
    curve: Vec<CurvePoint>,
}

const RUN_STATE_VERSION: u32 = 2;

/// A DDPG run with the safety filter in the loop.
pub struct Trainer {
    cfg: RunConfig,
    env: Env,
    filter: SafetyFilter,
    rng: ChaCha8Rng,
    noise: Exploration,
    replay: ReplayBuffer,
    actor: Actor,
    /// One critic, or two (clipped double-Q); the first drives the actor.
    critics: Vec<Critic>,
    kappa: Kappa,
    actor_target: Actor,
    critic_targets: Vec<Critic>,
    kappa_target: Kappa,
    actor_opt: Adam,
    critic_opts: Vec<Adam>,
    kappa_opt: Adam,
    curve: Vec<CurvePoint>,
    episode: usize,
    total_steps: usize,
    updates: usize,
    skipped_updates: usize,
    episodes: Vec<EpisodeLog>,
    checkpoint: Option<std::path::PathBuf>,
}

/// The actor's limits from the scenario: the box when there is one (a norm bound is enforced by
/// the filter), else the ball.
fn action_limits(s: &Scenario) -> ActionLimits {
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

fn all_finite(mats: &[Mat<f64>]) -> bool {
    mats.iter()
        .all(|m| (0..m.ncols()).all(|j| m.col_as_slice(j).iter().all(|v| v.is_finite())))
}

impl Trainer {
    /// A fresh run.
    pub fn new(cfg: RunConfig) -> Result<Self, TrainError> {
        let s = &cfg.scenario;
        let t = &s.training;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let env = Env::new(s);
        let obs_dim = env.obs_dim();
        let limits = action_limits(s);
        let half_range = limits.half_range();
        let actor = Actor::new(obs_dim, &t.hidden, limits, &mut rng)?;
        let controls = s.control_dim();
        let mut critics = vec![Critic::new(obs_dim, controls, &t.hidden, &mut rng)?];
        let kappa = if cfg.method.learns_class_k() {
            Kappa::network(s, &mut rng)?
        } else {
            Kappa::linear(s)?
        };
        if t.critic == CriticKind::Twin {
            critics.push(Critic::new(obs_dim, controls, &t.hidden, &mut rng)?);
        }
        Ok(Self {
            filter: SafetyFilter::new(s),
            noise: Exploration::new(t.noise.clone(), half_range, s.system.dt),
            replay: ReplayBuffer::new(t.buffer_capacity),
            actor_target: actor.clone(),
            critic_targets: critics.clone(),
            kappa_target: kappa.clone(),
            actor_opt: Adam::new(t.actor_lr).with_clip_norm(t.grad_clip),
            critic_opts: critics
                .iter()
                .map(|_| Adam::new(t.critic_lr).with_clip_norm(t.grad_clip))
                .collect(),
            kappa_opt: Adam::new(t.class_k_lr).with_clip_norm(t.grad_clip),
            actor,
            critics,
            kappa,
            env,
            rng,
            episode: 0,
            total_steps: 0,
            updates: 0,
            skipped_updates: 0,
            episodes: Vec::new(),
            curve: Vec::new(),
            checkpoint: None,
            cfg,
        })
    }

    /// Writes a checkpoint to `path` every `training.checkpoint_every` episodes (when positive)
    /// and at the end of [`Trainer::run`].
    pub fn with_checkpoints(mut self, path: std::path::PathBuf) -> Self {
        self.checkpoint = Some(path);
        self
    }

    fn checkpoint_now(&self) {
        if let Some(path) = &self.checkpoint {
            if let Err(e) = self.save_checkpoint(path) {
                tracing::warn!(run = %self.cfg.name(), error = %e, "checkpoint not written");
            }
        }
    }

    /// The run's configuration.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }
    /// The actor.
    pub fn actor(&self) -> &Actor {
        &self.actor
    }
    /// The (first) critic.
    pub fn critic(&self) -> &Critic {
        &self.critics[0]
    }
    /// Every critic (two with clipped double-Q).
    pub fn critics(&self) -> &[Critic] {
        &self.critics
    }
    /// The class-K functions.
    pub fn kappa(&self) -> &Kappa {
        &self.kappa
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
        1_000_000_000 + self.cfg.seed * 1_000_000 + k as u64
    }

    /// Trains `episodes` more episodes (or none for `nominal`), calling `progress` after each.
    pub fn train(&mut self, episodes: usize, progress: &mut dyn FnMut(&Progress)) {
        if self.cfg.method == Method::Nominal {
            return;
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
            if every > 0 && self.episode % every == 0 {
                let (eval, _) = self.evaluate();
                self.curve.push(CurvePoint {
                    episode: self.episode,
                    eval,
                });
            }
            progress(&Progress {
                done: self.episode,
                total: end,
                last: log,
            });
        }
    }

    /// One episode of Algorithm 1.
    fn train_episode(&mut self) -> EpisodeLog {
        let t = self.cfg.scenario.training.clone();
        let limits = self.actor.limits().clone();
        // Initialise a random process for exploration; receive the initial observation.
        self.noise.reset();
        let mut obs = self.env.reset(self.episode_seed(self.episode));
        let (mut ret, mut discounted, mut discount, mut infeasible) = (0.0, 0.0, 1.0, 0);
        loop {
            // Select a_t = mu(s_t) + N_t (uniform random actions during warm-up).
            let mut u_rl = if self.total_steps < t.warmup_steps {
                self.random_action(&limits)
            } else {
                let mu = self.actor.act(&obs);
                let n = self.noise.sample(&mut self.rng);
                mu.iter().zip(n).map(|(a, b)| a + b).collect()
            };
            limits.project(&mut u_rl);
            // Rectify the action with the CBF-QP for safe exploration.
            let state = self.env.state().clone();
            let safe = self.filter.filter(&state.x, &u_rl, &self.kappa);
            infeasible += usize::from(safe.infeasible);
            // Execute u_R, observe r_t and s_{t+1}; store the transition.
            let step = self.env.step(&safe.u);
            self.replay.push(Transition {
                x: state.x,
                goal: state.goal,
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
            if ready && self.total_steps % t.update_every == 0 {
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

    /// The deterministic policy (no noise) on the scenario's evaluation episodes.
    pub fn evaluate(&self) -> (EvalMetrics, Vec<EpisodeRecord>) {
        let s = &self.cfg.scenario;
        if self.cfg.method == Method::Nominal {
            return evaluate(s, &self.kappa, &mut |state, _| nominal_action(s, state));
        }
        evaluate(s, &self.kappa, &mut |_, obs| self.actor.act(obs))
    }

    /// Trains the scenario's episodes (or `episodes`) and evaluates.
    pub fn run(
        &mut self,
        episodes: Option<usize>,
        progress: &mut dyn FnMut(&Progress),
    ) -> RunOutput {
        let total = episodes.unwrap_or(self.cfg.scenario.training.episodes);
        self.train(total.saturating_sub(self.episode), progress);
        self.checkpoint_now();
        self.output()
    }

    /// The evaluation and the logs of the run so far.
    pub fn output(&self) -> RunOutput {
        let (eval, eval_episodes) = self.evaluate();
        RunOutput {
            eval,
            eval_episodes,
            episodes: self.episodes.clone(),
            updates: self.updates,
            skipped_updates: self.skipped_updates,
            curve: self.curve.clone(),
        }
    }

    /// The trained parameters (actor, critic, class-K) as JSON; reloadable with
    /// [`Trainer::load_params`].
    pub fn params_json(&self) -> serde_json::Value {
        serde_json::json!({
            "run": self.cfg.name(),
            "actor": Checkpoint::new("actor", self.actor.params()),
            "critic": Checkpoint::new("critic", self.critics[0].params()),
            "critic2": self.critics.get(1).map(|c| Checkpoint::new("critic", c.params())),
            "class_k": match &self.kappa {
                Kappa::Network(_) => serde_json::to_value(Checkpoint::new("class_k", &self.kappa.params())).expect("serialises"),
                Kappa::Linear(f) => serde_json::json!({ "linear_gains": f.iter().map(|k| k.gain).collect::<Vec<_>>() }),
            },
        })
    }

    /// Loads parameters written by [`Trainer::params_json`] into this run's networks.
    pub fn load_params(&mut self, path: &Path) -> Result<(), TrainError> {
        let bad = |m: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message: m,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let ck = |key: &str| -> Result<Checkpoint, TrainError> {
            serde_json::from_value(v[key].clone()).map_err(|e| bad(format!("{key}: {e}")))
        };
        ck("actor")?.restore(path, "actor", self.actor.params_mut())?;
        ck("critic")?.restore(path, "critic", self.critics[0].params_mut())?;
        if let Some(c) = self.critics.get_mut(1) {
            ck("critic2")?.restore(path, "critic", c.params_mut())?;
        }
        if self.kappa.is_learned() {
            let mut k = self.kappa.params();
            ck("class_k")?.restore(path, "class_k", &mut k)?;
            self.kappa.set_params(&k);
        }
        Ok(())
    }

    /// Writes everything the run needs to resume exactly (networks, targets, optimisers, replay
    /// buffer, generator state, logs), atomically.
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let state = RunState {
            format_version: RUN_STATE_VERSION,
            name: self.cfg.name(),
            episode: self.episode,
            total_steps: self.total_steps,
            updates: self.updates,
            skipped_updates: self.skipped_updates,
            rng: self.rng.clone(),
            nets: {
                let mut nets = vec![
                    Checkpoint::new("actor", self.actor.params()),
                    Checkpoint::new("class_k", &self.kappa.params()),
                    Checkpoint::new("actor", self.actor_target.params()),
                    Checkpoint::new("class_k", &self.kappa_target.params()),
                ];
                for c in self.critics.iter().chain(&self.critic_targets) {
                    nets.push(Checkpoint::new("critic", c.params()));
                }
                nets
            },
            optimisers: [&self.actor_opt, &self.kappa_opt]
                .into_iter()
                .chain(&self.critic_opts)
                .cloned()
                .collect(),
            replay: self.replay.clone(),
            episodes: self.episodes.clone(),
            curve: self.curve.clone(),
        };
        let bad = |m: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message: m,
        };
        let json = serde_json::to_string(&state).map_err(|e| bad(e.to_string()))?;
        amcbf_nets::write_atomic(path, json.as_bytes()).map_err(|e| bad(e.to_string()))
    }

    /// Resumes a run from a checkpoint written by [`Trainer::save_checkpoint`] for the same
    /// configuration.
    pub fn resume(cfg: RunConfig, path: &Path) -> Result<Self, TrainError> {
        let bad = |m: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message: m,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let state: RunState = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if state.format_version != RUN_STATE_VERSION {
            return Err(bad(format!(
                "format_version {} (this build reads {RUN_STATE_VERSION})",
                state.format_version
            )));
        }
        let mut tr = Self::new(cfg)?;
        if state.name != tr.cfg.name() {
            return Err(bad(format!(
                "checkpoint of run {}, not {}",
                state.name,
                tr.cfg.name()
            )));
        }
        let c = tr.critics.len();
        if state.nets.len() != 4 + 2 * c || state.optimisers.len() != 2 + c {
            return Err(bad(format!(
                "expected {} networks and {} optimisers ({c} critic(s)), got {} and {}",
                4 + 2 * c,
                2 + c,
                state.nets.len(),
                state.optimisers.len()
            )));
        }
        let mut nets = state.nets.into_iter();
        let mut next = || nets.next().expect("count checked");
        next().restore(path, "actor", tr.actor.params_mut())?;
        let (mut kp, mut ktp) = (tr.kappa.params(), tr.kappa_target.params());
        next().restore(path, "class_k", &mut kp)?;
        next().restore(path, "actor", tr.actor_target.params_mut())?;
        next().restore(path, "class_k", &mut ktp)?;
        tr.kappa.set_params(&kp);
        tr.kappa_target.set_params(&ktp);
        for critic in tr.critics.iter_mut().chain(tr.critic_targets.iter_mut()) {
            next().restore(path, "critic", critic.params_mut())?;
        }
        let mut opts = state.optimisers.into_iter();
        tr.actor_opt = opts.next().expect("count checked");
        tr.kappa_opt = opts.next().expect("count checked");
        tr.critic_opts = opts.collect();
        tr.curve = state.curve;
        tr.replay = state.replay;
        tr.rng = state.rng;
        tr.episode = state.episode;
        tr.total_steps = state.total_steps;
        tr.updates = state.updates;
        tr.skipped_updates = state.skipped_updates;
        tr.episodes = state.episodes;
        Ok(tr)
    }
}
