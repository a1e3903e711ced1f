//! `cargo xtask evaluate --run DIR --scenario FILE [--episodes N] [--seed S] [--out DIR]`: a
//! trained run's policy and class-K functions on another scenario, with that scenario's filter.

use std::path::{Path, PathBuf};

use amcbf_ddpg::{Method, RunConfig, Trainer};
use amcbf_envs::{Env, EpisodeRecord, EvalMetrics, Scenario};
use anyhow::Context;
use serde_json::json;

use crate::output::write_atomic;
use crate::Refused;

/// The scenario a trained run is evaluated on: the target's world (system, arena, obstacles,
/// start and goal, reward, episode rules, filter, nominal gains, evaluation episodes) with the
/// run's learner (training settings, class-K settings and observation), since the networks and
/// the linear baseline's gains belong to the run.
pub(crate) fn hybrid(run: &Scenario, target: &Scenario) -> Scenario {
    let mut s = target.clone();
    s.training = run.training.clone();
    s.class_k = run.class_k.clone();
    s.observation = run.observation.clone();
    s
}

/// Whether a policy trained on `run` can act in `target`; the error names the mismatch.
pub(crate) fn compatible(run: &Scenario, target: &Scenario, file: &Path) -> Result<(), Refused> {
    let name = |k| match k {
        amcbf_envs::SystemKind::FirstOrder => "first_order",
        amcbf_envs::SystemKind::SecondOrder => "second_order",
    };
    if run.system.kind != target.system.kind {
        return Err(Refused(format!(
            "{}: system.kind is {}, but the run was trained on {}",
            file.display(),
            name(target.system.kind),
            name(run.system.kind)
        )));
    }
    let (a, b) = (
        Env::new(run).obs_dim(),
        Env::new(&hybrid(run, target)).obs_dim(),
    );
    if a != b {
        return Err(Refused(format!(
            "{}: {} obstacle(s) give an observation of size {b}, but the run's policy takes {a} ({} obstacle(s))",
            file.display(),
            target.obstacles.len(),
            run.obstacles.len()
        )));
    }
    Ok(())
}

/// The run's policy (its `params.json`) on `target`'s evaluation episodes.
pub(crate) fn evaluate_params(
    run: &Scenario,
    method: Method,
    seed: u64,
    params: &Path,
    target: &Scenario,
) -> anyhow::Result<(EvalMetrics, Vec<EpisodeRecord>)> {
    let cfg = RunConfig {
        scenario: hybrid(run, target),
        method,
        seed,
    };
    let mut trainer = Trainer::new(cfg).context("building the policy")?;
    if method != Method::Nominal {
        trainer
            .load_params(params)
            .with_context(|| format!("loading {}", params.display()))?;
    }
    Ok(trainer.evaluate())
}

/// Options of the command.
pub(crate) struct Options {
    pub(crate) run: PathBuf,
    pub(crate) scenario: PathBuf,
    pub(crate) episodes: Option<usize>,
    pub(crate) seed: Option<u64>,
    pub(crate) out: Option<PathBuf>,
}

/// The `evaluate` command; returns the metrics and where they were written.
pub(crate) fn run(opts: &Options) -> anyhow::Result<(EvalMetrics, PathBuf)> {
    let record =
        crate::runs::load(&opts.run).with_context(|| format!("--run {}", opts.run.display()))?;
    let m = &record.manifest;
    let mut target = Scenario::load(&opts.scenario).map_err(|e| Refused(e.to_string()))?;
    if let Some(n) = opts.episodes {
        if n == 0 {
            return Err(Refused("--episodes must be at least 1".into()).into());
        }
        target.evaluation.episodes = n;
    }
    if let Some(seed) = opts.seed {
        target.evaluation.seed = seed;
    }
    compatible(&m.scenario, &target, &opts.scenario)?;
    let (eval, episodes) = evaluate_params(
        &m.scenario,
        m.method,
        m.seed,
        &opts.run.join("params.json"),
        &target,
    )?;
    let stem = opts
        .scenario
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario");
    let out = opts
        .out
        .clone()
        .unwrap_or_else(|| opts.run.join("evaluate").join(stem));
    let metrics = json!({
        "run": opts.run.display().to_string(),
        "trained_on": m.experiment,
        "scenario": target.name,
        "scenario_file": opts.scenario.display().to_string(),
        "method": m.method.name(),
        "seed": m.seed,
        "evaluation": { "episodes": target.evaluation.episodes, "seed": target.evaluation.seed },
        "eval": eval,
    });
    write_atomic(
        &out.join("metrics.json"),
        &serde_json::to_string_pretty(&metrics)?,
    )?;
    write_atomic(
        &out.join("eval_episodes.json"),
        &serde_json::to_string(&episodes)?,
    )?;
    let world = hybrid(&m.scenario, &target);
    crate::figures::trajectories_of(
        &out.join("trajectories.svg"),
        &format!(
            "{} on {}: evaluation trajectories (seed {})",
            m.method.name(),
            target.name,
            m.seed
        ),
        &world,
        &[(m.method, &episodes)],
    )?;
    Ok((eval, out))
}
