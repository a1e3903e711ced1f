//! A run's parameters (`params.json`, for people to read); its complete state for an exact
//! resume is in [`crate::state`].

use std::path::Path;

use amcbf_envs::Kappa;
use amcbf_nets::Checkpoint;

use crate::run::TrainError;
use crate::trainer::Trainer;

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
}
