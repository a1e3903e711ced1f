//! What `summary.json` holds: every method's aggregated metrics on every experiment, with the
//! learning curves, the claims and the class-K functions, and the statistics over seeds.

use std::collections::BTreeMap;

use amcbf_ddpg::Method;
use amcbf_envs::EvalMetrics;
use serde::{Deserialize, Serialize};

pub(crate) use crate::study::claims::Claim;
use crate::study::declared::ClaimsSource;
use crate::study::metric::Metric;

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
    /// plateau rule ([`crate::study::stats::plateaued`]).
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

/// The study's plateau rule on one success curve (evaluation every `eval_every` episodes): the
/// episode from which it stayed levelled off ([`crate::study::stats::plateau_episode`]).
pub(crate) fn plateau_from(success: &[f64], eval_every: usize) -> Option<usize> {
    crate::study::stats::plateau_episode(success, eval_every, LAST_CHECKPOINTS, PLATEAU_PER_100)
}

/// The mean of a curve's last [`LAST_CHECKPOINTS`] points; `None` for an empty curve.
pub(crate) fn last_checkpoints_mean(curve: &[f64]) -> Option<f64> {
    let tail = &curve[curve.len().saturating_sub(LAST_CHECKPOINTS)..];
    (!tail.is_empty()).then(|| tail.iter().sum::<f64>() / tail.len() as f64)
}

/// Per-seed plateau episodes as one table cell: space-separated, `-` where a curve never
/// levelled off.
pub(crate) fn plateau_cell(plateaus: &[Option<usize>]) -> String {
    plateaus
        .iter()
        .map(|p| p.map_or("-".to_string(), |e| e.to_string()))
        .collect::<Vec<_>>()
        .join(" ")
}

/// See [`MethodSummary::curve_end`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct CurveEnd {
    /// Per seed: `None` when the run has fewer than two windows of checkpoints.
    pub(crate) plateaued: Vec<Option<bool>>,
    /// Per seed: the episode from which its curve stayed levelled off
    /// ([`crate::study::stats::plateau_episode`]; what a budget must reach), `None` when it had not
    /// by the end.
    #[serde(default)]
    pub(crate) plateau_episode: Vec<Option<usize>>,
    pub(crate) success_last_checkpoints: Aggregate,
}

/// Each method's summary.
pub(crate) type Methods = BTreeMap<Method, MethodSummary>;

/// Variant name to each method's metrics.
pub(crate) type Generalisation = BTreeMap<String, BTreeMap<Method, Metrics>>;

/// One experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ExperimentSummary {
    /// The declared claims of this experiment, decided ([`crate::study::claims::decide`]). Not
    /// read back: a summary read from a file has its claims decided anew.
    #[serde(default, skip_deserializing)]
    pub(crate) claims: Vec<Claim>,
    /// Each learning method's nominal controller behind the run's class-K functions, on the
    /// run's own evaluation episodes: the filter without the learned policy.
    #[serde(default)]
    pub(crate) filter_alone: BTreeMap<Method, Metrics>,
    pub(crate) generalisation: Generalisation,
    pub(crate) methods: Methods,
    /// The seeds this experiment ran (`0..seeds`; each experiment may have its own count,
    /// `evaluation.seeds`). Absent from older summaries, whose experiments all ran
    /// [`Summary::seeds`].
    #[serde(default)]
    /// The most seeds any experiment ran.
    pub(crate) seeds: u64,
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
    /// Experiment to `[seed][function]`: how far each learned function is from a straight line
    /// on the grid `z` ([`Shape`]).
    pub(crate) shape: BTreeMap<String, Vec<Vec<Shape>>>,
    pub(crate) z: Vec<f64>,
    /// With `amcbf-ctx` in the study: experiment to `[seed][c]`, its context gate `g(c)` on
    /// [`ClassKSummary::context`] (absent otherwise).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub(crate) context_gate: BTreeMap<String, Vec<Vec<f64>>>,
    /// The approach speeds of [`ClassKSummary::context_gate`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(crate) context: Vec<f64>,
}

/// How non-linear one sampled class-K function is: with `s0` its slope at 0 (the grid's
/// central difference there), `nonlinearity` is the largest `|kappa(z) - s0 z|` relative to the
/// largest `|s0 z|` on the grid (0 for a straight line), and `slope` the smallest and largest
/// slope between neighbouring grid points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Shape {
    pub(crate) nonlinearity: f64,
    pub(crate) slope: [f64; 2],
    pub(crate) slope_at_zero: f64,
}

impl Shape {
    /// The shape of the samples `k` on the grid `z` (increasing, containing 0); `None` when the
    /// grid has no interior point at 0.
    pub(crate) fn of(z: &[f64], k: &[f64]) -> Option<Shape> {
        let i = z.iter().position(|v| v.abs() < 1e-12)?;
        if i == 0 || i + 1 >= z.len() {
            return None;
        }
        let s0 = (k[i + 1] - k[i - 1]) / (z[i + 1] - z[i - 1]);
        let (dev, scale) = z.iter().zip(k).fold((0.0f64, 0.0f64), |(d, s), (zv, kv)| {
            (d.max((kv - s0 * zv).abs()), s.max((s0 * zv).abs()))
        });
        let slopes = z
            .windows(2)
            .zip(k.windows(2))
            .map(|(zw, kw)| (kw[1] - kw[0]) / (zw[1] - zw[0]));
        let slope = slopes.fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], s| {
            [lo.min(s), hi.max(s)]
        });
        Some(Shape {
            nonlinearity: if scale > 0.0 { dev / scale } else { 0.0 },
            slope,
            slope_at_zero: s0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_straight_line_has_no_nonlinearity_and_a_curve_has_some() {
        let z: Vec<f64> = (0..=40).map(|k| -1.0 + 0.1 * k as f64).collect();
        let line: Vec<f64> = z.iter().map(|v| 5.0 * v).collect();
        let s = Shape::of(&z, &line).unwrap();
        assert!(s.nonlinearity < 1e-12 && (s.slope_at_zero - 5.0).abs() < 1e-9);
        assert!((s.slope[0] - 5.0).abs() < 1e-9 && (s.slope[1] - 5.0).abs() < 1e-9);
        // tanh saturates: far from its tangent at 0 on [-1, 3].
        let bent: Vec<f64> = z.iter().map(|v| v.tanh()).collect();
        let s = Shape::of(&z, &bent).unwrap();
        assert!(s.nonlinearity > 0.5, "{s:?}");
        assert!(s.slope[0] < 0.1 && s.slope[1] > 0.95, "{s:?}");
    }
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Summary {
    pub(crate) class_k: ClassKSummary,
    /// The declaration the claims were decided against: `alpha`, the hash of `claims.toml`
    /// and the commit (absent from summaries older than the declaration; [`decide`] sets it).
    ///
    /// [`decide`]: crate::study::claims::decide
    #[serde(default)]
    pub(crate) claims_file: ClaimsSource,
    pub(crate) experiments: BTreeMap<String, ExperimentSummary>,
    pub(crate) methods: Vec<Method>,
    /// The most seeds any experiment ran.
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

/// The 95 % percentile-bootstrap interval of the mean over seeds, from a generator with a fixed
/// seed (so `summary.json` is reproducible). One seed gives the point itself.
pub(crate) fn bootstrap_ci95(xs: &[f64]) -> [f64; 2] {
    crate::study::stats::bootstrap(xs, 0x5eed_c195, crate::study::stats::mean)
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
