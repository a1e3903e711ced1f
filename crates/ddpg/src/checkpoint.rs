//! A run's parameters (`params.json`, for people to read); its complete state for an exact
//! resume is in [`crate::state`].

use std::path::Path;

use amcbf_envs::{Env, Kappa, Scenario};
use amcbf_nets::{Actor, Checkpoint};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::method::Method;
use crate::run::TrainError;
use crate::trainer::{action_limits, Trainer};

/// A trained run's policy, read from its `params.json` into a scenario's world without a
/// trainer: the actor and the class-K functions (learned, or the run's fixed linear gains).
#[derive(Clone, Debug)]
pub struct TrainedPolicy {
    /// The run's method (from the file's `run` name, `scenario/method/seed-N`).
    pub method: Method,
    /// The actor.
    pub actor: Actor,
    /// The class-K functions the run's filter used.
    pub kappa: Kappa,
}

impl TrainedPolicy {
    /// Reads the policy of `path` (a `params.json` written by [`Trainer::params_json`]) for
    /// `scenario`'s world. Refused, naming the file and the part, when the file cannot be read,
    /// names no trained method, or its networks do not fit the scenario (observation size,
    /// controls, hidden sizes, class-K functions).
    pub fn load(scenario: &Scenario, path: &Path) -> Result<Self, TrainError> {
        let bad = |m: String| checkpoint_error(path, m);
        let v = read_params(path)?;
        let run = v["run"]
            .as_str()
            .ok_or_else(|| bad("run: missing (the run's name, scenario/method/seed-N)".into()))?;
        let method = run
            .split('/')
            .nth(1)
            .and_then(Method::parse)
            .ok_or_else(|| bad(format!("run: {run:?} names no method")))?;
        if method == Method::Nominal {
            return Err(bad(format!(
                "run {run:?} is the nominal controller: it has no trained policy"
            )));
        }
        scenario.validate()?;
        // Every parameter is overwritten from the file; the generator only shapes the networks.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let obs_dim = Env::new(scenario).obs_dim();
        let t = &scenario.training;
        let mut actor = Actor::new(obs_dim, &t.hidden, action_limits(scenario), &mut rng)?;
        param_checkpoint(&v, path, "actor")?.restore_params(path, "actor", &mut actor)?;
        let kappa = if let Some(gains) = v["class_k"].get("linear_gains") {
            let gains: Vec<f64> = serde_json::from_value(gains.clone())
                .map_err(|e| bad(format!("class_k.linear_gains: {e}")))?;
            if gains.len() != scenario.class_k_count() {
                return Err(bad(format!(
                    "class_k.linear_gains: {} gains, the scenario's car needs {}",
                    gains.len(),
                    scenario.class_k_count()
                )));
            }
            Kappa::linear(&gains)?
        } else {
            let mut kappa = if method.contextual() {
                scenario.class_k_contextual(&mut rng)?
            } else {
                scenario.class_k_networks(&mut rng)?
            };
            param_checkpoint(&v, path, "class_k")?.restore_params(path, "class_k", &mut kappa)?;
            kappa
        };
        Ok(Self {
            method,
            actor,
            kappa,
        })
    }
}

fn checkpoint_error(path: &Path, message: String) -> TrainError {
    TrainError::Checkpoint {
        path: path.display().to_string(),
        message,
    }
}

/// The JSON of a `params.json`.
fn read_params(path: &Path) -> Result<serde_json::Value, TrainError> {
    let bad = |m: String| checkpoint_error(path, m);
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| bad(e.to_string()))
}

/// The network `key` of a `params.json`.
fn param_checkpoint(
    v: &serde_json::Value,
    path: &Path,
    key: &str,
) -> Result<Checkpoint, TrainError> {
    serde_json::from_value(v[key].clone())
        .map_err(|e| checkpoint_error(path, format!("{key}: {e}")))
}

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
        // New parameters: a kept evaluation is no longer this policy's.
        self.full_eval = None;
        let v = read_params(path)?;
        let ck = |key: &str| param_checkpoint(&v, path, key);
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
}
