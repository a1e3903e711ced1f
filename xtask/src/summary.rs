//! What `summary.json` holds: every method's aggregated metrics on every experiment, with the
//! learning curves, the claims and the class-K functions, and the statistics over seeds.

use std::collections::BTreeMap;

use amcbf_ddpg::Method;
use amcbf_envs::EvalMetrics;
use serde::{Deserialize, Serialize};

use crate::metric::Metric;
use crate::verdict::{Paired, Verdict};

/// One metric over seeds: `{ci95, mean, per_seed, std}` (`None` where undefined, e.g. the path
/// length of a method that never reached the goal; the statistics are then over the seeds where
/// it is defined). Fields in alphabetical order, as serde writes them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Aggregate {
    pub(crate) ci95: Option<[f64; 2]>,
    pub(crate) mean: Option<f64>,
    pub(crate) per_seed: Vec<Option<f64>>,
    pub(crate) std: Option<f64>,
}

/// Each metric's aggregate.
pub(crate) type Metrics = BTreeMap<Metric, Aggregate>;

/// One seed's learning curve: evaluation success every `training.eval_every` episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct LearningCurve {
    pub(crate) collision_rate: Vec<f64>,
    pub(crate) episode: Vec<usize>,
    pub(crate) success_rate: Vec<f64>,
}

/// One method on one experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct MethodSummary {
    pub(crate) eval: Metrics,
    /// The end of the learning curve: each seed's success averaged over its last
    /// [`LAST_CHECKPOINTS`] evaluation checkpoints (reported beside the final snapshot in
    /// `eval`, which one checkpoint can swing), and whether its curve had levelled off by the
    /// plateau rule ([`crate::verdict::plateaued`]).
    pub(crate) curve_end: CurveEnd,
    pub(crate) learning_curve: Vec<LearningCurve>,
    /// `[seed][episode]`.
    pub(crate) training_returns: Vec<Vec<f64>>,
}

/// Evaluation checkpoints a run's curve-end score averages over.
pub(crate) const LAST_CHECKPOINTS: usize = 5;

/// The plateau rule: the mean of the last [`LAST_CHECKPOINTS`] checkpoints moved by less than
/// this much success per 100 episodes against the [`LAST_CHECKPOINTS`] before them.
pub(crate) const PLATEAU_PER_100: f64 = 0.05;

/// See [`MethodSummary::curve_end`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct CurveEnd {
    /// Per seed: `None` when the run has fewer than two windows of checkpoints.
    pub(crate) plateaued: Vec<Option<bool>>,
    pub(crate) success_last_checkpoints: Aggregate,
}

/// A claim of the paper and its verdict from the numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Claim {
    /// The paired comparisons it was decided on, by name.
    pub(crate) comparisons: BTreeMap<String, Paired>,
    pub(crate) evidence: String,
    pub(crate) id: String,
    pub(crate) statement: String,
    pub(crate) verdict: Verdict,
}

/// Each method's summary.
pub(crate) type Methods = BTreeMap<Method, MethodSummary>;

/// Variant name to each method's metrics.
pub(crate) type Generalisation = BTreeMap<String, BTreeMap<Method, Metrics>>;

/// One experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ExperimentSummary {
    pub(crate) claims: Vec<Claim>,
    pub(crate) generalisation: Generalisation,
    pub(crate) methods: Methods,
}

/// The class-K functions on the grid `z`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ClassKSummary {
    /// Experiment to `[seed][z]` (the first function of each seed).
    pub(crate) amcbf: BTreeMap<String, Vec<Vec<f64>>>,
    /// Experiment to `[seed][function][z]`.
    pub(crate) amcbf_all_functions: BTreeMap<String, Vec<Vec<Vec<f64>>>>,
    /// The first experiment's first linear function.
    pub(crate) linear: Vec<f64>,
    /// Experiment to `[function][z]`.
    pub(crate) linear_by_experiment: BTreeMap<String, Vec<Vec<f64>>>,
    pub(crate) z: Vec<f64>,
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Summary {
    pub(crate) class_k: ClassKSummary,
    pub(crate) experiments: BTreeMap<String, ExperimentSummary>,
    pub(crate) methods: Vec<Method>,
    pub(crate) seeds: u64,
}

impl Summary {
    /// Method `m` on experiment `e` (present for every experiment and method of the study).
    pub(crate) fn method(&self, e: &str, m: Method) -> &MethodSummary {
        &self.experiments[e].methods[&m]
    }
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// Resamples of the percentile bootstrap.
const BOOTSTRAP_RESAMPLES: usize = 2000;

/// The 95 % percentile-bootstrap interval of the mean over seeds, from a generator with a fixed
/// seed (so `summary.json` is reproducible). One seed gives the point itself.
pub(crate) fn bootstrap_ci95(xs: &[f64]) -> [f64; 2] {
    use rand::{Rng, SeedableRng};
    let n = xs.len();
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x5eed_c195);
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| (0..n).map(|_| xs[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (BOOTSTRAP_RESAMPLES - 1) as f64).round()) as usize];
    [at(0.025), at(0.975)]
}

/// One metric over seeds.
pub(crate) fn aggregate(values: &[Option<f64>]) -> Aggregate {
    let defined: Vec<f64> = values.iter().flatten().copied().collect();
    let (mean, std, ci95) = if defined.is_empty() {
        (None, None, None)
    } else {
        let (m, s) = mean_std(&defined);
        (Some(m), Some(s), Some(bootstrap_ci95(&defined)))
    };
    Aggregate {
        ci95,
        mean,
        per_seed: values.to_vec(),
        std,
    }
}

/// The aggregates of `metrics` over several seeds' evaluations.
pub(crate) fn aggregate_evals(evals: &[&EvalMetrics], metrics: &[Metric]) -> Metrics {
    metrics
        .iter()
        .map(|&metric| {
            let vals: Vec<Option<f64>> = evals.iter().map(|e| metric.of(e)).collect();
            (metric, aggregate(&vals))
        })
        .collect()
}

impl Aggregate {
    /// `mean [lo, hi]`: the mean over seeds with its 95 % bootstrap interval (`n/a` where
    /// undefined), as the report's cells and the claims' evidence show it.
    pub(crate) fn cell(&self) -> String {
        match (self.mean, self.ci95) {
            (Some(m), Some([lo, hi])) => format!("{m:.3} [{lo:.3}, {hi:.3}]"),
            _ => "n/a".to_string(),
        }
    }
}
