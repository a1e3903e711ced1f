//! A run's parameters (`params.json`) and its complete state for an exact resume
//! (`checkpoint.json`).

use std::path::Path;

use amcbf_envs::Kappa;
use amcbf_nets::{Adam, Checkpoint};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::replay::ReplayBuffer;
use crate::run::{CurvePoint, EpisodeLog, RunConfig, TrainError};
use crate::trainer::Trainer;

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

impl Trainer {
    /// The trained parameters (actor, critic, class-K) as JSON; reloadable with
    /// [`Trainer::load_params`].
    pub fn params_json(&self) -> serde_json::Value {
        serde_json::json!({
            "run": self.cfg.name(),
            "actor": Checkpoint::of("actor", &self.policy.actor),
            "critic": Checkpoint::of("critic", &self.critics.nets[0]),
            "critic2": self.critics.nets.get(1).map(|c| Checkpoint::of("critic", c)),
            "class_k": match &self.policy.kappa {
                Kappa::Network(_) | Kappa::Discrete(_) | Kappa::Contextual { .. } => serde_json::to_value(Checkpoint::of("class_k", &self.policy.kappa)).expect("serialises"),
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
        ck("actor")?.restore_params(path, "actor", &mut self.policy.actor)?;
        ck("critic")?.restore_params(path, "critic", &mut self.critics.nets[0])?;
        if let Some(c) = self.critics.nets.get_mut(1) {
            ck("critic2")?.restore_params(path, "critic", c)?;
        }
        if self.policy.kappa.is_learned() {
            ck("class_k")?.restore_params(path, "class_k", &mut self.policy.kappa)?;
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
                    Checkpoint::of("actor", &self.policy.actor),
                    Checkpoint::of("class_k", &self.policy.kappa),
                    Checkpoint::of("actor", &self.policy.actor_target),
                    Checkpoint::of("class_k", &self.policy.kappa_target),
                ];
                for c in self.critics.nets.iter().chain(&self.critics.targets) {
                    nets.push(Checkpoint::of("critic", c));
                }
                nets
            },
            optimisers: [&self.policy.actor_opt, &self.policy.kappa_opt]
                .into_iter()
                .chain(&self.critics.opts)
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
        let c = tr.critics.nets.len();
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
        next().restore_params(path, "actor", &mut tr.policy.actor)?;
        next().restore_params(path, "class_k", &mut tr.policy.kappa)?;
        next().restore_params(path, "actor", &mut tr.policy.actor_target)?;
        next().restore_params(path, "class_k", &mut tr.policy.kappa_target)?;
        for critic in tr
            .critics
            .nets
            .iter_mut()
            .chain(tr.critics.targets.iter_mut())
        {
            next().restore_params(path, "critic", critic)?;
        }
        let mut opts = state.optimisers.into_iter();
        tr.policy.actor_opt = opts.next().expect("count checked");
        tr.policy.kappa_opt = opts.next().expect("count checked");
        tr.critics.opts = opts.collect();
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
