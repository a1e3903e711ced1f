//! The paper's claims, each decided from the numbers of `summary.json` (never asserted), by
//! intervals: a claim **holds** when its 95 % bootstrap interval clears its threshold, is
//! **inconclusive** when the interval straddles it, and **does not hold** otherwise
//! ([`Verdict`]). Comparisons of two methods are paired by seed ([`crate::study::verdict::paired`]);
//! levels of one method use the interquartile mean over seeds.

use std::collections::BTreeMap;

use amcbf_ddpg::Method::{
    self, Amcbf, AmcbfCtx, AmcbfH0, Linear, LinearMax, LinearTuned, Nominal, Shielded,
};

use crate::study::experiment::Experiment;
use crate::study::metric::Metric;
use crate::study::summary::{Claim, Generalisation, Methods, Metrics, Shape};
use crate::study::thresholds::Thresholds;
use crate::study::verdict::{iqm_with_interval, paired, Paired, Verdict};

impl Claim {
    fn new(
        id: impl Into<String>,
        statement: &str,
        verdict: Verdict,
        evidence: String,
        comparisons: Vec<(String, Paired)>,
    ) -> Self {
        Self {
            comparisons: comparisons.into_iter().collect(),
            evidence,
            id: id.into(),
            statement: statement.to_string(),
            verdict,
        }
    }
}

/// The per-seed values of `metric` for `method` in `metrics` (`None` where undefined).
fn per_seed(metrics: &BTreeMap<Method, Metrics>, method: Method, metric: Metric) -> &[Option<f64>] {
    &metrics[&method][&metric].per_seed
}

/// `a - b` paired by seed on `metric`, over the seeds where both are defined.
fn compare(
    metrics: &BTreeMap<Method, Metrics>,
    a: Method,
    b: Method,
    metric: Metric,
    higher_is_better: bool,
) -> Option<Paired> {
    let (xs, ys) = both_defined(per_seed(metrics, a, metric), per_seed(metrics, b, metric));
    paired(&xs, &ys, higher_is_better)
}

/// The seeds where both `a` and `b` are defined: their values, in seed order.
fn both_defined(a: &[Option<f64>], b: &[Option<f64>]) -> (Vec<f64>, Vec<f64>) {
    a.iter()
        .zip(b)
        .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
        .unzip()
}

/// The verdict of "`a - b` on `metric` is above `threshold`" (or below it), and the comparison.
fn difference(
    metrics: &BTreeMap<Method, Metrics>,
    (a, b): (Method, Method),
    metric: Metric,
    above: bool,
    threshold: f64,
) -> (Verdict, Option<Paired>) {
    let p = compare(metrics, a, b, metric, above);
    let v = match &p {
        Some(p) if above => Verdict::above(p.interval, threshold),
        Some(p) => Verdict::below(p.interval, threshold),
        None => Verdict::Inconclusive,
    };
    (v, p)
}

/// The IQM of `method`'s `metric` over seeds with its interval, and the verdict of "above
/// `threshold`" (or below it).
fn level(
    metrics: &BTreeMap<Method, Metrics>,
    method: Method,
    metric: Metric,
    above: bool,
    threshold: f64,
) -> (Verdict, String) {
    let xs: Vec<f64> = per_seed(metrics, method, metric)
        .iter()
        .flatten()
        .copied()
        .collect();
    match iqm_with_interval(&xs) {
        Some((m, ci)) => {
            let v = if above {
                Verdict::above(ci, threshold)
            } else {
                Verdict::below(ci, threshold)
            };
            (
                v,
                format!("{} IQM {m:.3} [{:.3}, {:.3}]", method.name(), ci[0], ci[1]),
            )
        }
        None => (Verdict::Inconclusive, format!("{} n/a", method.name())),
    }
}

/// Several verdicts that must all hold: any that does not hold decides; otherwise any
/// inconclusive one does.
fn all(verdicts: &[Verdict]) -> Verdict {
    if verdicts.contains(&Verdict::DoesNotHold) {
        Verdict::DoesNotHold
    } else if verdicts.contains(&Verdict::Inconclusive) {
        Verdict::Inconclusive
    } else {
        Verdict::Holds
    }
}

/// `name: mean difference [lo, hi], P(improvement)` of a comparison.
fn describe(name: &str, p: &Option<Paired>) -> String {
    match p {
        Some(p) => format!(
            "{name}: {:+.3} [{:+.3}, {:+.3}], P(improvement) {:.2}",
            p.mean_difference, p.interval[0], p.interval[1], p.probability_of_improvement
        ),
        None => format!("{name}: n/a"),
    }
}

/// The comparisons that were defined, by name.
fn named(list: Vec<(&str, Option<Paired>)>) -> Vec<(String, Paired)> {
    list.into_iter()
        .filter_map(|(n, p)| Some((n.to_string(), p?)))
        .collect()
}

/// Whether sampled values increase strictly and vanish at `z = 0`.
fn is_class_k(z: &[f64], k: &[f64]) -> bool {
    let increasing = k.windows(2).all(|w| w[1] > w[0]);
    let zero = z
        .iter()
        .position(|v| v.abs() < 1e-12)
        .is_none_or(|i| k[i].abs() < 1e-9);
    increasing && zero
}

/// "AM-CBF's `metric` is above `other`'s, paired by seed": the claim `{e}.{id}`, its statement
/// opening with `idea`.
fn amcbf_above(
    e: Experiment,
    m: &Methods,
    metric: Metric,
    other: Method,
    id: &str,
    idea: &str,
) -> Claim {
    let evals = eval_map(m);
    let (v, p) = difference(&evals, (Amcbf, other), metric, true, 0.0);
    let pair = format!("amcbf - {}", other.name());
    Claim::new(
        format!("{e}.{id}"),
        &format!(
            "{idea}: AM-CBF's {metric} is above {}, paired by seed",
            match other {
                AmcbfH0 => "amcbf-h0's (H = 0)".to_string(),
                LinearMax => "that of the linear CBF at the slope bound (linear-max)".to_string(),
                LinearTuned => {
                    "that of the linear CBF at the gains picked on the tuning split (linear-tuned)"
                        .to_string()
                }
                Shielded => "that of TD3 with the filter in the environment (shielded)".to_string(),
                _ => format!("{}'s", other.name()),
            }
        ),
        v,
        describe(&format!("{metric} {pair}"), &p),
        named(vec![(&pair, p)]),
    )
}

/// The claims every experiment makes on its main metric: multi-step training, the learned
/// class-K function against the linear one at the bound and against a tuned linear one, and
/// training through the filter.
fn the_ideas(e: Experiment, methods: &Methods, metric: Metric) -> [Claim; 4] {
    [
        // Multi-step training: AM-CBF (H from the scenario) against single-step training.
        amcbf_above(
            e,
            methods,
            metric,
            AmcbfH0,
            "multi_step",
            "Multi-step training helps",
        ),
        // The learned class-K function against the most a linear one at the bound can do (the
        // function AM-CBF's networks can at most become).
        amcbf_above(
            e,
            methods,
            metric,
            LinearMax,
            "learned_kappa",
            "Learning the class-K function helps",
        ),
        // The learned class-K function against the linear one whose gain was tuned like the
        // learner's hyper-parameters (on the tuning split, never on these episodes).
        amcbf_above(
            e,
            methods,
            metric,
            LinearTuned,
            "tuned_baseline",
            "AM-CBF beats a tuned linear CBF",
        ),
        // Training through the filter against TD3 with the filter in the environment.
        amcbf_above(
            e,
            methods,
            metric,
            Shielded,
            "through_filter",
            "Training through the filter helps",
        ),
    ]
}

/// With `amcbf-ctx` in the study: "the contextual class-K function helps", its `metric` above
/// AM-CBF's, paired by seed (the claim `{e}.context`).
fn context_helps(e: Experiment, m: &Methods, metric: Metric) -> Option<Claim> {
    if !m.contains_key(&AmcbfCtx) {
        return None;
    }
    let evals = eval_map(m);
    let (v, p) = difference(&evals, (AmcbfCtx, Amcbf), metric, true, 0.0);
    let pair = "amcbf-ctx - amcbf";
    Some(Claim::new(
        format!("{e}.context"),
        &format!(
            "A context helps the class-K function: the {metric} of amcbf-ctx (its last function \
             gated by the approach speed) is above AM-CBF's, paired by seed"
        ),
        v,
        describe(&format!("{metric} {pair}"), &p),
        named(vec![(pair, p)]),
    ))
}

/// Every method's evaluation metrics.
fn eval_map(methods: &Methods) -> BTreeMap<Method, Metrics> {
    methods.iter().map(|(m, s)| (*m, s.eval.clone())).collect()
}

/// The claims of experiment `e`, given the aggregated metrics of every method, the learned
/// class-K samples (`[seed][function][z]`) and the linear gains.
pub(crate) fn evaluate(
    e: Experiment,
    methods: &Methods,
    learned: &[Vec<Vec<f64>>],
    gains: &[f64],
    z: &[f64],
    th: &Thresholds,
) -> Vec<Claim> {
    let m = eval_map(methods);
    let mut claims = Vec::new();
    match e {
        Experiment::Optimality => {
            let (va, ea) = level(&m, Amcbf, Metric::SuccessRate, true, th.success);
            let (vl, el) = level(&m, Linear, Metric::SuccessRate, true, th.success);
            let (vc, pc) = difference(
                &m,
                (Amcbf, Nominal),
                Metric::CollisionRate,
                false,
                th.collision_slack,
            );
            claims.push(Claim::new(
                "optimality.competent",
                &format!("Both learners reach the goal (success IQM above {}) and AM-CBF collides no more than nominal + {} (paired)", th.success, th.collision_slack),
                all(&[va, vl, vc]),
                format!("success: {ea}, {el}; {}", describe("collision amcbf - nominal", &pc)),
                named(vec![("collision amcbf - nominal", pc)]),
            ));
            let (v, p) = difference(&m, (Amcbf, Linear), Metric::MeanReturn, true, 0.0);
            claims.push(Claim::new(
                "optimality.return",
                "AM-CBF's evaluation return is above the linear baseline's (paired by seed)",
                v,
                describe("mean_return amcbf - linear", &p),
                named(vec![("return amcbf - linear", p)]),
            ));
            let (v, p) = difference(&m, (Amcbf, Linear), Metric::PathLength, false, 0.0);
            claims.push(Claim::new(
                "optimality.path",
                "AM-CBF's successful paths are shorter than the linear baseline's (paired by seed, over seeds where both succeed)",
                v,
                describe("path_length amcbf - linear", &p),
                named(vec![("path amcbf - linear", p)]),
            ));
            claims.extend(the_ideas(e, methods, Metric::MeanReturn));
            claims.extend(context_helps(e, methods, Metric::MeanReturn));
        }
        Experiment::Stability => {
            let (vn, en) = level(&m, Nominal, Metric::TrappedRate, true, th.trap);
            let (vl, el) = level(&m, Linear, Metric::TrappedRate, true, th.trap);
            claims.push(Claim::new(
                "stability.trap",
                &format!("The nominal CBF controller and the linear baseline get trapped (trapped IQM above {})", th.trap),
                all(&[vn, vl]),
                format!("trapped: {en}, {el}"),
                Vec::new(),
            ));
            let (vl, pl) = difference(&m, (Amcbf, Linear), Metric::SuccessRate, true, 0.0);
            let (vn, pn) = difference(&m, (Amcbf, Nominal), Metric::SuccessRate, true, 0.0);
            claims.push(Claim::new(
                "stability.escape",
                "AM-CBF reaches the goal more often than the linear baseline and nominal (paired by seed)",
                all(&[vl, vn]),
                format!("{}; {}", describe("success amcbf - linear", &pl), describe("success amcbf - nominal", &pn)),
                named(vec![("success amcbf - linear", pl), ("success amcbf - nominal", pn)]),
            ));
            claims.extend(the_ideas(e, methods, Metric::SuccessRate));
            claims.extend(context_helps(e, methods, Metric::SuccessRate));
        }
        Experiment::Feasibility => {
            // Episodes that met an infeasible QP or a collision, per seed.
            let bad = |method: Method| -> Vec<Option<f64>> {
                per_seed(&m, method, Metric::InfeasibleRate)
                    .iter()
                    .zip(per_seed(&m, method, Metric::CollisionRate))
                    .map(|(i, c)| Some((*i)? + (*c)?))
                    .collect()
            };
            let (xs, ys) = both_defined(&bad(Linear), &bad(Amcbf));
            // Higher is better here: linear's rate minus AM-CBF's, above 0.
            let p = paired(&xs, &ys, true);
            let v = p
                .as_ref()
                .map_or(Verdict::Inconclusive, |p| Verdict::above(p.interval, 0.0));
            claims.push(Claim::new(
                "feasibility.infeasibility",
                "The linear baseline meets infeasibility or collision more often than AM-CBF (infeasible + collision rate, paired by seed)",
                v,
                describe("infeasible + collision linear - amcbf", &p),
                named(vec![("infeasible + collision linear - amcbf", p)]),
            ));
            claims.extend(the_ideas(e, methods, Metric::SuccessRate));
            claims.extend(context_helps(e, methods, Metric::SuccessRate));
        }
    }
    let all_class_k = learned
        .iter()
        .all(|fns| fns.iter().all(|k| is_class_k(z, k)));
    // Exact, not estimated: every seed's function is sampled, so there is no interval. The
    // least non-linear function decides: a learned function that is a straight line (at
    // whatever slope) is a linear CBF.
    let shapes: Vec<Shape> = learned
        .iter()
        .flat_map(|fns| fns.iter().filter_map(|k| Shape::of(z, k)))
        .collect();
    let least = shapes
        .iter()
        .map(|s| s.nonlinearity)
        .fold(f64::INFINITY, f64::min);
    let slopes = shapes
        .iter()
        .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], s| {
            [lo.min(s.slope_at_zero), hi.max(s.slope_at_zero)]
        });
    let holds = all_class_k && !shapes.is_empty() && least > th.nonlinearity;
    claims.push(Claim::new(
        format!("{e}.class_k"),
        &format!("The learned functions are class-K and not linear (non-linearity above {} in every seed and function)", th.nonlinearity),
        if holds { Verdict::Holds } else { Verdict::DoesNotHold },
        format!("all learned samples strictly increasing with kappa(0) = 0: {all_class_k}; smallest non-linearity over seeds and functions {least:.3} (threshold {}); slopes at 0 from {:.2} to {:.2} (linear gains {gains:?})", th.nonlinearity, slopes[0], slopes[1]),
        Vec::new(),
    ));
    claims
}

/// The paper's adaptation claim ("adaptive to different or even unseen tasks"), decided on the
/// experiment's variant scenarios (none: no claim): on each variant, AM-CBF's success above the
/// linear baseline's, not more than 0.1 below its own on the training scenario, and its
/// collisions no more than nominal + 0.05, each paired by seed.
pub(crate) fn adaptation(
    e: Experiment,
    methods: &Methods,
    generalisation: &Generalisation,
    th: &Thresholds,
) -> Option<Claim> {
    if generalisation.is_empty() {
        return None;
    }
    let own = eval_map(methods);
    let mut verdicts = Vec::new();
    let mut evidence = Vec::new();
    let mut comparisons = Vec::new();
    for (name, v) in generalisation {
        let (vl, pl) = difference(v, (Amcbf, Linear), Metric::SuccessRate, true, 0.0);
        let (vc, pc) = difference(
            v,
            (Amcbf, Nominal),
            Metric::CollisionRate,
            false,
            th.collision_slack,
        );
        // The variant's AM-CBF against its own training-scenario runs, seed by seed.
        let (xs, ys) = both_defined(
            per_seed(v, Amcbf, Metric::SuccessRate),
            per_seed(&own, Amcbf, Metric::SuccessRate),
        );
        let po = paired(&xs, &ys, true);
        let vo = po.as_ref().map_or(Verdict::Inconclusive, |p| {
            Verdict::above(p.interval, -th.transfer_slack)
        });
        verdicts.extend([vl, vc, vo]);
        evidence.push(format!(
            "{name}: {}; {}; {}",
            describe("success amcbf - linear", &pl),
            describe("success amcbf here - on its own scenario", &po),
            describe("collision amcbf - nominal", &pc)
        ));
        comparisons.extend(named(vec![
            (&format!("{name}: success amcbf - linear"), pl),
            (&format!("{name}: success amcbf - own scenario"), po),
            (&format!("{name}: collision amcbf - nominal"), pc),
        ]));
    }
    Some(Claim::new(
        format!("{e}.adaptation"),
        &format!("Trained on this scenario, AM-CBF adapts to unseen variants: on each, its success is above the linear baseline's and no more than {} below its own here, and it collides no more than nominal + {} (all paired by seed)", th.transfer_slack, th.collision_slack),
        all(&verdicts),
        evidence.join("; "),
        comparisons,
    ))
}
