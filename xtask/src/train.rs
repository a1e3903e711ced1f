//! `cargo xtask train --scenario FILE --method METHOD --seed N [--episodes E] [--out DIR]`:
//! one run, writing `metrics.json`, `returns.csv` and `params.json` to `DIR`.

use std::path::Path;

use amcbf_envs::{evaluate, nominal_action, EvalMetrics, Kappa, Scenario};
use anyhow::{bail, Context};
use serde_json::json;

use crate::output::write_atomic;

/// The methods of DESIGN 2.6.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Method {
    /// Learned class-K, multi-step training (H from the scenario).
    Amcbf,
    /// Learned class-K, single-step training (H = 0).
    #[value(name = "amcbf-h0")]
    AmcbfH0,
    /// DDPG with the fixed linear class-K.
    Linear,
    /// No learning: the goal-seeking controller behind the linear CBF.
    Nominal,
}

impl Method {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Method::Amcbf => "amcbf",
            Method::AmcbfH0 => "amcbf-h0",
            Method::Linear => "linear",
            Method::Nominal => "nominal",
        }
    }
}

/// Everything one run produced.
pub(crate) struct RunResult {
    pub(crate) eval: EvalMetrics,
    pub(crate) returns: Vec<f64>,
}

/// Runs one method on one scenario and writes its files into `out`.
pub(crate) fn run(
    scenario_path: &Path,
    method: Method,
    seed: u64,
    episodes: Option<usize>,
    out: &Path,
) -> anyhow::Result<RunResult> {
    let scenario = Scenario::load(scenario_path).map_err(|e| anyhow::anyhow!("{e}"))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (result, params) = match method {
        Method::Nominal => {
            let kappa = Kappa::linear(&scenario)?;
            let (eval, _) = evaluate(&scenario, &kappa, &mut |state, _obs| {
                nominal_action(&scenario, state)
            });
            let params = json!({ "method": "nominal", "class_k": { "linear_gains": scenario.class_k.linear_gains } });
            (
                RunResult {
                    eval,
                    returns: Vec::new(),
                },
                params,
            )
        }
        _ => bail!("method {} arrives with the DDPG trainer", method.name()),
    };
    let trained = episodes.unwrap_or(scenario.training.episodes);
    let metrics = json!({
        "scenario": scenario.name,
        "method": method.name(),
        "seed": seed,
        "episodes": if method == Method::Nominal { 0 } else { trained },
        "eval": result.eval,
    });
    write_atomic(
        &out.join("metrics.json"),
        &serde_json::to_string_pretty(&metrics)?,
    )?;
    let mut csv = String::from("episode,return\n");
    for (k, r) in result.returns.iter().enumerate() {
        csv.push_str(&format!("{k},{r}\n"));
    }
    write_atomic(&out.join("returns.csv"), &csv)?;
    write_atomic(&out.join("params.json"), &serde_json::to_string(&params)?)?;
    Ok(result)
}
