//! The `train` and `evaluate` commands: one run folder, and one trained run on another
//! scenario.

use std::path::{Path, PathBuf};

use amcbf_ddpg::Method;
use amcbf_envs::{EvalMetrics, Scenario};
use anyhow::Context;
use serde_json::json;

use crate::output::write_atomic;
use crate::study::evaluate::{compatible, evaluate_params, hybrid};
use crate::study::runs::{execute, Outcome, Record, RunSpec};
use crate::Refused;

/// The `train` command: one run folder (see [`crate::study::runs`]). A complete folder of the same
/// settings is kept and an interrupted one resumes, unless `fresh`.
pub(crate) fn train(
    scenario_path: &Path,
    overrides: &[String],
    method: Method,
    seed: u64,
    out: &Path,
    fresh: bool,
) -> anyhow::Result<(Record, Outcome)> {
    let spec = RunSpec::new(scenario_path, overrides, method, seed, out.to_path_buf())?;
    let total = spec.scenario.training.episodes;
    let bar = indicatif::ProgressBar::new(if method == Method::Nominal {
        0
    } else {
        total as u64
    });
    bar.set_style(crate::output::bar_style(
        "{prefix} [{bar:30}] {pos}/{len} episodes {msg}",
    ));
    bar.set_prefix(format!(
        "{}/{}/seed-{seed}",
        spec.scenario.name,
        method.name()
    ));
    let done = execute(&spec, None, fresh, &mut |p| {
        bar.set_position(p.done as u64);
        bar.set_message(format!("return {:.1}", p.last.ret));
    })?;
    bar.finish_and_clear();
    Ok(done)
}

/// Options of the `evaluate` command.
#[derive(clap::Args)]
pub(crate) struct EvaluateOptions {
    /// The run folder.
    #[arg(long)]
    pub(crate) run: PathBuf,
    /// The scenario file to evaluate on.
    #[arg(long)]
    pub(crate) scenario: PathBuf,
    /// Evaluation episodes (default: the scenario's).
    #[arg(long)]
    pub(crate) episodes: Option<usize>,
    /// Seed of the evaluation episodes (default: the scenario's).
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// Output folder (default: `<run>/evaluate/<scenario stem>`).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

/// The `evaluate` command; returns the metrics and where they were written.
pub(crate) fn evaluate(opts: &EvaluateOptions) -> anyhow::Result<(EvalMetrics, PathBuf)> {
    let record = crate::study::runs::load(&opts.run)
        .with_context(|| format!("--run {}", opts.run.display()))?;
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
    crate::report::figures::trajectories_of(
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

/// The arguments of `train`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Scenario file.
    #[arg(long)]
    pub(crate) scenario: PathBuf,
    /// Method.
    #[arg(long, value_enum)]
    pub(crate) method: amcbf_ddpg::Method,
    /// Run seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Training episodes (default: the scenario's).
    #[arg(long)]
    pub(crate) episodes: Option<usize>,
    /// Output folder (default: `results/train/<scenario>/<method>/seed-<seed>`); the run's
    /// checkpoint is written there as checkpoint.safetensors. A complete folder of the same
    /// settings is kept; an interrupted one resumes from its checkpoint.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Train again from the start, ignoring what is in the output folder.
    #[arg(long)]
    pub(crate) fresh: bool,
    /// Scenario override `key=value` (repeatable), validated like the file, e.g.
    /// `--set training.critic=single`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// A tuning run: evaluated on the scenarios' tuning episodes (`evaluation.tuning_seed`),
    /// never on the reported ones, with random streams of its own (the run seed plus
    /// 1,000,000); the same as `--set evaluation.split=tuning`.
    #[arg(long)]
    pub(crate) tuning: bool,
}

/// The `train` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    let Args {
        scenario,
        method,
        seed,
        episodes,
        out,
        fresh,
        mut set,
        tuning,
    } = args;
    let stem = scenario
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario")
        .to_string();
    let out = out.unwrap_or_else(|| {
        crate::workspace::project_root().join(format!(
            "results/train/{stem}/{}/seed-{seed}",
            method.name()
        ))
    });
    if tuning {
        set.push(crate::TUNING_SPLIT.to_string());
    }
    if let Some(e) = episodes {
        // A budget is a setting like any other: recorded and fingerprinted.
        set.push(format!("training.episodes={e}"));
    }
    if method == amcbf_ddpg::Method::LinearTuned
        && !set.iter().any(|o| o.starts_with("class_k.tuned_gains"))
    {
        // The pick of `cargo xtask tune` for this scenario, before the user's settings.
        let name = amcbf_envs::Scenario::load(&scenario)
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .name;
        set.insert(0, crate::commands::tune::tuned_override(&name)?);
    }
    let t0 = std::time::Instant::now();
    let (record, outcome) = train(&scenario, &set, method, seed, &out, fresh)?;
    let r = record.result();
    println!("{}", serde_json::to_string_pretty(&r.eval)?);
    use crate::study::runs::Outcome;
    let how = match outcome {
        Outcome::Reused => "reused the complete run folder".to_string(),
        Outcome::Resumed { from_episode } => format!("resumed from episode {from_episode}"),
        Outcome::Trained { why: Some(why) } => format!("trained again, because {why}"),
        Outcome::Trained { why: None } => "trained".to_string(),
        Outcome::Copied { from } => format!("copied from {}", from.name()),
    };
    println!(
        "{how}; wall time {:.1} s, {} updates ({} skipped)",
        t0.elapsed().as_secs_f64(),
        r.updates,
        r.skipped_updates
    );
    println!("wrote {}", out.display());
    Ok(true)
}

/// The `evaluate` command.
pub(crate) fn evaluate_command(opts: EvaluateOptions) -> anyhow::Result<bool> {
    let (eval, out) = evaluate(&opts)?;
    println!("{}", serde_json::to_string_pretty(&eval)?);
    println!("wrote {}", out.display());
    Ok(true)
}
