//! What a run is (`RunConfig`), what it reports as it goes (`Progress`, `EpisodeLog`,
//! `CurvePoint`) and at the end (`RunOutput`), and why it can fail (`TrainError`).

use amcbf_envs::{EpisodeEnd, EpisodeRecord, EvalMetrics, EvalSplit, Scenario};
use amcbf_nets::NetsError;
use serde::{Deserialize, Serialize};

use crate::method::Method;

/// Why a run could not start, resume or save.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// The scenario has a setting out of range (every problem, each naming its key).
    #[error(transparent)]
    Scenario(#[from] amcbf_envs::ScenarioError),
    /// A network could not be built or restored.
    #[error(transparent)]
    Nets(#[from] NetsError),
    /// The scenario lacks a setting the method needs.
    #[error("{key}: {message}")]
    Setting {
        /// The setting.
        key: &'static str,
        /// Why the method needs it.
        message: String,
    },
    /// A checkpoint file could not be read or written.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// What a tuning run's seed is offset by ([`RunConfig::stream_seed`]).
pub const TUNING_STREAM: u64 = 1_000_000;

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

    /// The fingerprint of what the run trains: FNV-1a of its scenario (every setting, after
    /// overrides), method and seed as JSON. A checkpoint records it, and resumes only a run with
    /// the same one.
    pub fn fingerprint(&self) -> String {
        let v = serde_json::json!({
            "scenario": self.scenario,
            "method": self.method.name(),
            "seed": self.seed,
        });
        amcbf_nets::Fnv1a::of(v.to_string().as_bytes())
    }

    /// The gains of the run's fixed linear class-K functions: the scenario's
    /// `class_k.linear_gains` (`linear`, `shielded`, `nominal`), the slope bound (`linear-max`)
    /// or the tuned pick `class_k.tuned_gains` (`linear-tuned`); `None` for the methods that
    /// learn theirs. Runs of two methods that train alike (see [`Method::filter_in_learner`])
    /// with the same gains, scenario and seed are the same run.
    pub fn fixed_gains(&self) -> Result<Option<Vec<f64>>, TrainError> {
        let ck = &self.scenario.class_k;
        Ok(match self.method {
            m if m.learns_class_k() => None,
            Method::LinearMax => {
                let bound = ck.max_slope.ok_or_else(|| TrainError::Setting {
                    key: "class_k.max_slope",
                    message: "linear-max needs a slope bound".to_string(),
                })?;
                Some(vec![bound; ck.linear_gains.len()])
            }
            Method::LinearTuned => Some(ck.tuned_gains.clone().ok_or_else(|| {
                TrainError::Setting {
                    key: "class_k.tuned_gains",
                    message: "linear-tuned needs the tuned gains (`cargo xtask tune` picks them)"
                        .to_string(),
                }
            })?),
            _ => Some(ck.linear_gains.clone()),
        })
    }

    /// The seed every random generator of the run starts from: the run seed, or on the tuning
    /// split (`evaluation.split = "tuning"`) the run seed plus [`TUNING_STREAM`], so that a
    /// tuning run never shares a random stream with a reported run of any seed below it.
    pub fn stream_seed(&self) -> u64 {
        match self.scenario.evaluation.split {
            EvalSplit::Report => self.seed,
            EvalSplit::Tuning => TUNING_STREAM + self.seed,
        }
    }

    /// The horizon `H` of the method.
    pub fn horizon(&self) -> usize {
        if self.method.multi_step() {
            self.scenario.training.horizon
        } else {
            0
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
    /// How many evaluation episodes they are over (the first of the run's; see
    /// `evaluation.curve_episodes`). 0 in files written before it was recorded, when it was
    /// every one.
    #[serde(default)]
    pub episodes: usize,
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
