//! One run trained in memory (from the start or from a checkpoint), and its files written to a
//! run folder: `metrics.json`, `returns.csv`, `params.json` and `eval_episodes.json`.

use std::path::Path;

use amcbf_ddpg::{Method, Progress, RunConfig, RunOutput, Trainer};
use amcbf_envs::Scenario;
use anyhow::Context;
use serde_json::json;

use crate::output::write_atomic;

/// A finished run and its trained parameters.
pub(crate) struct Finished {
    pub(crate) output: RunOutput,
    pub(crate) params: serde_json::Value,
    pub(crate) class_k_samples: Vec<Vec<f64>>,
    /// The episode the run resumed from, when it did.
    pub(crate) resumed_from: Option<usize>,
}

/// Where a run keeps its checkpoint and whether it starts from one.
pub(crate) struct Checkpointing {
    /// Written every `checkpoint_every` episodes and at the end.
    pub(crate) path: Option<std::path::PathBuf>,
    /// Resume from this checkpoint.
    pub(crate) resume: Option<std::path::PathBuf>,
}

impl Default for Checkpointing {
    /// No checkpoint, a fresh start.
    fn default() -> Self {
        Self {
            path: None,
            resume: None,
        }
    }
}

/// Trains one run in memory (and its checkpoint, when asked) for the scenario's episodes.
pub(crate) fn train(
    scenario: &Scenario,
    method: Method,
    seed: u64,
    ck: &Checkpointing,
    progress: &mut dyn FnMut(&Progress),
) -> anyhow::Result<Finished> {
    let cfg = RunConfig {
        scenario: scenario.clone(),
        method,
        seed,
    };
    let mut trainer = match &ck.resume {
        Some(from) => Trainer::resume(cfg, from)
            .with_context(|| format!("resuming from {}", from.display()))?,
        None => Trainer::new(cfg).with_context(|| format!("starting {}", scenario.name))?,
    };
    let resumed_from = ck.resume.as_ref().map(|_| trainer.episodes_done());
    if let Some(path) = &ck.path {
        trainer = trainer.with_checkpoints(path.clone());
    }
    let output = trainer.run(None, progress)?;
    let z = crate::workspace::class_k_grid();
    let class_k_samples = (0..trainer.kappa().len())
        .map(|i| trainer.kappa().get(i).values(&z))
        .collect();
    Ok(Finished {
        output,
        params: trainer.params_json(),
        class_k_samples,
        resumed_from,
    })
}

/// Writes a run's `metrics.json`, `returns.csv` and `params.json`.
pub(crate) fn write_run(
    out: &Path,
    scenario: &Scenario,
    method: Method,
    seed: u64,
    f: &Finished,
) -> anyhow::Result<()> {
    let metrics = json!({
        "scenario": scenario.name,
        "method": method.name(),
        "seed": seed,
        "episodes": f.output.episodes.len(),
        "updates": f.output.updates,
        "skipped_updates": f.output.skipped_updates,
        "eval": f.output.eval,
        "curve": f.output.curve,
    });
    write_atomic(
        &out.join("metrics.json"),
        &serde_json::to_string_pretty(&metrics)?,
    )?;
    let mut csv = String::from("episode,return,discounted_return,end,steps,infeasible_steps\n");
    for e in &f.output.episodes {
        let end = serde_json::to_value(e.end)?;
        csv.push_str(&format!(
            "{},{},{},{},{},{}\n",
            e.episode,
            e.ret,
            e.discounted,
            end.as_str().unwrap_or(""),
            e.steps,
            e.infeasible_steps
        ));
    }
    write_atomic(&out.join("returns.csv"), &csv)?;
    write_atomic(&out.join("params.json"), &serde_json::to_string(&f.params)?)?;
    write_atomic(
        &out.join("eval_episodes.json"),
        &serde_json::to_string(&f.output.eval_episodes)?,
    )?;
    Ok(())
}
