//! The paper's claims, each decided from the numbers of `summary.json` (never asserted).

use std::collections::BTreeMap;

use amcbf_ddpg::Method::{self, Amcbf, Linear, Nominal};

use crate::experiment::Experiment;
use crate::summary::{Claim, Generalisation, Methods, Metrics};

fn mean(methods: &Methods, method: Method, metric: &str) -> Option<f64> {
    methods[method.name()].eval[metric].mean
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("n/a".to_string(), |x| format!("{x:.3}"))
}

/// `mean [lo, hi]` of one metric: the mean over seeds with its 95 % bootstrap interval.
fn with_ci(methods: &Methods, method: Method, metric: &str) -> String {
    crate::report::cell(&methods[method.name()].eval[metric])
}

impl Claim {
    fn new(id: impl Into<String>, statement: &str, holds: bool, evidence: String) -> Self {
        Self {
            evidence,
            holds,
            id: id.into(),
            statement: statement.to_string(),
        }
    }
}

/// Thresholds of the claims, fixed before the final run (issue 10).
const SUCCESS_THRESHOLD: f64 = 0.9;
const COLLISION_SLACK: f64 = 0.05;
const TRAP_THRESHOLD: f64 = 0.5;
const ESCAPE_THRESHOLD: f64 = 0.5;

/// Whether sampled values increase strictly and vanish at `z = 0`.
fn is_class_k(z: &[f64], k: &[f64]) -> bool {
    let increasing = k.windows(2).all(|w| w[1] > w[0]);
    let zero = z
        .iter()
        .position(|v| v.abs() < 1e-12)
        .is_none_or(|i| k[i].abs() < 1e-9);
    increasing && zero
}

/// The claims of experiment `e`, given the aggregated metrics of every method, the learned
/// class-K samples (`[seed][function][z]`) and the linear gains.
pub(crate) fn evaluate(
    e: Experiment,
    methods: &Methods,
    learned: &[Vec<Vec<f64>>],
    gains: &[f64],
    z: &[f64],
) -> Vec<Claim> {
    let mut claims = Vec::new();
    let m = |method: Method, metric: &str| mean(methods, method, metric);
    let ci = |method: Method, metric: &str| with_ci(methods, method, metric);
    match e {
        Experiment::Optimality => {
            let (sa, sl) = (m(Amcbf, "success_rate"), m(Linear, "success_rate"));
            let (ca, cn) = (m(Amcbf, "collision_rate"), m(Nominal, "collision_rate"));
            claims.push(Claim::new(
                "optimality.competent",
                "Both learners reach the goal (>= 0.9 of episodes) and AM-CBF collides no more than nominal + 0.05",
                matches!((sa, sl, ca, cn), (Some(a), Some(l), Some(c), Some(n))
                    if a >= SUCCESS_THRESHOLD && l >= SUCCESS_THRESHOLD && c <= n + COLLISION_SLACK),
                format!("success rate: amcbf {}, linear {}; collision rate: amcbf {}, nominal {} (mean [95 % bootstrap interval over seeds])",
                    ci(Amcbf, "success_rate"), ci(Linear, "success_rate"), ci(Amcbf, "collision_rate"), ci(Nominal, "collision_rate")),
            ));
            let (ra, rl) = (m(Amcbf, "mean_return"), m(Linear, "mean_return"));
            claims.push(Claim::new(
                "optimality.return",
                "AM-CBF's evaluation return is above the linear baseline's",
                matches!((ra, rl), (Some(a), Some(l)) if a > l),
                format!(
                    "mean discounted return: amcbf {}, linear {}",
                    ci(Amcbf, "mean_return"),
                    ci(Linear, "mean_return")
                ),
            ));
            let (pa, pl) = (m(Amcbf, "path_length"), m(Linear, "path_length"));
            let (sa, sl) = (m(Amcbf, "success_rate"), m(Linear, "success_rate"));
            claims.push(Claim::new(
                "optimality.path",
                "AM-CBF's successful paths are no longer than the linear baseline's",
                matches!((pa, pl), (Some(a), Some(l)) if a <= l),
                format!("path length of successful episodes: amcbf {} (success {}), linear {} (success {}); undefined when a method never succeeds", ci(Amcbf, "path_length"), fmt(sa), ci(Linear, "path_length"), fmt(sl)),
            ));
        }
        Experiment::Stability => {
            let (kn, kl) = (m(Nominal, "trapped_rate"), m(Linear, "trapped_rate"));
            claims.push(Claim::new(
                "stability.trap",
                "The nominal CBF controller and the linear baseline get trapped",
                matches!((kn, kl), (Some(n), Some(l)) if n >= TRAP_THRESHOLD && l >= TRAP_THRESHOLD),
                format!("trapped rate: nominal {}, linear {} (holds when both >= 0.5)", ci(Nominal, "trapped_rate"), ci(Linear, "trapped_rate")),
            ));
            let (sa, sl, sn) = (
                m(Amcbf, "success_rate"),
                m(Linear, "success_rate"),
                m(Nominal, "success_rate"),
            );
            claims.push(Claim::new(
                "stability.escape",
                "AM-CBF reaches the goal where they are stuck",
                matches!((sa, sl, sn), (Some(a), Some(l), Some(n)) if a >= ESCAPE_THRESHOLD && a > l && a > n),
                format!("success rate: amcbf {}, linear {}, nominal {}; trapped: amcbf {}; final distance: amcbf {}, linear {}, nominal {} (holds when amcbf success >= 0.5 and above both)",
                    ci(Amcbf, "success_rate"), ci(Linear, "success_rate"), ci(Nominal, "success_rate"), ci(Amcbf, "trapped_rate"),
                    ci(Amcbf, "final_distance"), ci(Linear, "final_distance"), ci(Nominal, "final_distance")),
            ));
        }
        Experiment::Feasibility => {
            let (il, cl) = (m(Linear, "infeasible_rate"), m(Linear, "collision_rate"));
            let (ia, ca) = (m(Amcbf, "infeasible_rate"), m(Amcbf, "collision_rate"));
            let baseline_fails = matches!((il, cl), (Some(i), Some(c)) if i + c > 0.0);
            let amcbf_clean = matches!((ia, ca), (Some(i), Some(c)) if i == 0.0 && c == 0.0);
            claims.push(Claim::new(
                "feasibility.infeasibility",
                "The linear baseline meets infeasibility or collision where AM-CBF does not",
                baseline_fails && amcbf_clean,
                format!("episodes with an infeasible QP / with a collision: linear {} / {}, amcbf {} / {}", ci(Linear, "infeasible_rate"), ci(Linear, "collision_rate"), ci(Amcbf, "infeasible_rate"), ci(Amcbf, "collision_rate")),
            ));
        }
    }
    let all_class_k = learned
        .iter()
        .all(|fns| fns.iter().all(|k| is_class_k(z, k)));
    let scale =
        z.iter().fold(0.0f64, |a, v| a.max(v.abs())) * gains.iter().fold(0.0f64, |a, g| a.max(*g));
    let max_diff = learned
        .iter()
        .flat_map(|fns| {
            fns.iter().zip(gains).map(|(k, g)| {
                z.iter()
                    .zip(k)
                    .fold(0.0f64, |a, (zv, kv)| a.max((kv - g * zv).abs()))
            })
        })
        .fold(f64::INFINITY, f64::min);
    claims.push(Claim::new(
        format!("{e}.class_k"),
        "The learned functions are class-K and differ from the linear one",
        all_class_k && max_diff > 0.05 * scale,
        format!("all learned samples strictly increasing with kappa(0) = 0: {all_class_k}; smallest (over seeds and functions) largest deviation from the linear function on z in [-1, 3]: {max_diff:.3} (threshold {:.3})", 0.05 * scale),
            ));
    claims
}

/// How far below its own training-scenario success AM-CBF may fall on a variant.
const TRANSFER_SLACK: f64 = 0.1;

/// The paper's adaptation claim ("adaptive to different or even unseen tasks"), decided on the
/// experiment's variant scenarios (none: no claim). `generalisation` is
/// `{variant: {method: {metric: aggregate}}}`.
pub(crate) fn adaptation(
    e: Experiment,
    methods: &Methods,
    generalisation: &Generalisation,
) -> Option<Claim> {
    if generalisation.is_empty() {
        return None;
    }
    let variants = generalisation;
    let own = mean(methods, Amcbf, "success_rate");
    let at =
        |v: &BTreeMap<String, Metrics>, method: Method, metric: &str| v[method.name()][metric].mean;
    let mut holds = true;
    let mut evidence = Vec::new();
    for (name, v) in variants {
        let (a, l) = (at(v, Amcbf, "success_rate"), at(v, Linear, "success_rate"));
        let (ca, cn) = (
            at(v, Amcbf, "collision_rate"),
            at(v, Nominal, "collision_rate"),
        );
        holds &= matches!((a, l, own, ca, cn), (Some(a), Some(l), Some(o), Some(ca), Some(cn))
            if a >= l && a >= o - TRANSFER_SLACK && ca <= cn + COLLISION_SLACK);
        evidence.push(format!(
            "{name}: success amcbf {}, linear {}; collision amcbf {}, nominal {}",
            crate::report::cell(&v[Amcbf.name()]["success_rate"]),
            crate::report::cell(&v[Linear.name()]["success_rate"]),
            crate::report::cell(&v[Amcbf.name()]["collision_rate"]),
            crate::report::cell(&v[Nominal.name()]["collision_rate"]),
        ));
    }
    Some(Claim::new(
        format!("{e}.adaptation"),
        "Trained on this scenario, AM-CBF adapts to unseen variants: on each, its success is at least the linear baseline's and within 0.1 of its own here, and it collides no more than nominal + 0.05",
        holds,
        format!("{}; amcbf success on the training scenario {}", evidence.join("; "), with_ci(methods, Amcbf, "success_rate")),
            ))
}
