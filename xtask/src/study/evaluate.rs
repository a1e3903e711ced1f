//! A trained run's policy and class-K functions on another scenario, with that scenario's
//! filter: whether the two fit, and the evaluation (for `cargo xtask evaluate` and the variants
//! of a study).

use std::path::Path;

use amcbf_ddpg::{Method, RunConfig, Trainer};
use amcbf_envs::{Env, EpisodeRecord, EvalMetrics, Scenario};
use anyhow::Context;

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
    Ok(trained(run, method, seed, params, target)?.evaluate())
}

/// The nominal controller behind the run's class-K functions (its `params.json`) on `target`'s
/// evaluation episodes: the filter without the learned policy.
pub(crate) fn evaluate_filter_alone(
    run: &Scenario,
    method: Method,
    seed: u64,
    params: &Path,
    target: &Scenario,
) -> anyhow::Result<EvalMetrics> {
    Ok(trained(run, method, seed, params, target)?
        .evaluate_filter_alone()
        .0)
}

/// The context gate of a run's contextual class-K function (its `params.json`) at the contexts
/// `c`; `None` for a method without one.
pub(crate) fn gate_samples(
    run: &Scenario,
    method: Method,
    seed: u64,
    params: &Path,
    c: &[f64],
) -> anyhow::Result<Option<Vec<f64>>> {
    if !method.contextual() {
        return Ok(None);
    }
    let t = trained(run, method, seed, params, run)?;
    Ok(t.kappa().gate().map(|g| g.values(c)))
}

/// The run's trained networks (its `params.json`) in `target`'s world.
fn trained(
    run: &Scenario,
    method: Method,
    seed: u64,
    params: &Path,
    target: &Scenario,
) -> anyhow::Result<Trainer> {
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
    Ok(trainer)
}
