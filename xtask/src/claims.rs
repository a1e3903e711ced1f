//! The paper's claims, each decided from the numbers of `summary.json` (never asserted).

use std::collections::BTreeMap;

use amcbf_ddpg::Method::{self, Amcbf, Linear, Nominal};

use crate::experiment::Experiment;
use crate::metric::Metric;
use crate::summary::{Claim, Generalisation, Methods, Metrics};

fn mean(methods: &Methods, method: Method, metric: Metric) -> Option<f64> {
    methods[&method].eval[&metric].mean
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("n/a".to_string(), |x| format!("{x:.3}"))
}

/// `mean [lo, hi]` of one metric: the mean over seeds with its 95 % bootstrap interval.
fn with_ci(methods: &Methods, method: Method, metric: Metric) -> String {
    methods[&method].eval[&metric].cell()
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
    let m = |method: Method, metric: Metric| mean(methods, method, metric);
    let ci = |method: Method, metric: Metric| with_ci(methods, method, metric);
    match e {
        Experiment::Optimality => {
            let (sa, sl) = (
                m(Amcbf, Metric::SuccessRate),
                m(Linear, Metric::SuccessRate),
            );
            let (ca, cn) = (
                m(Amcbf, Metric::CollisionRate),
                m(Nominal, Metric::CollisionRate),
            );
            claims.push(Claim::new(
                "optimality.competent",
                "Both learners reach the goal (>= 0.9 of episodes) and AM-CBF collides no more than nominal + 0.05",
                matches!((sa, sl, ca, cn), (Some(a), Some(l), Some(c), Some(n))
                    if a >= SUCCESS_THRESHOLD && l >= SUCCESS_THRESHOLD && c <= n + COLLISION_SLACK),
                format!("success rate: amcbf {}, linear {}; collision rate: amcbf {}, nominal {} (mean [95 % bootstrap interval over seeds])",
                    ci(Amcbf, Metric::SuccessRate), ci(Linear, Metric::SuccessRate), ci(Amcbf, Metric::CollisionRate), ci(Nominal, Metric::CollisionRate)),
            ));
            let (ra, rl) = (m(Amcbf, Metric::MeanReturn), m(Linear, Metric::MeanReturn));
            claims.push(Claim::new(
                "optimality.return",
                "AM-CBF's evaluation return is above the linear baseline's",
                matches!((ra, rl), (Some(a), Some(l)) if a > l),
                format!(
                    "mean discounted return: amcbf {}, linear {}",
                    ci(Amcbf, Metric::MeanReturn),
                    ci(Linear, Metric::MeanReturn)
                ),
            ));
            let (pa, pl) = (m(Amcbf, Metric::PathLength), m(Linear, Metric::PathLength));
            let (sa, sl) = (
                m(Amcbf, Metric::SuccessRate),
                m(Linear, Metric::SuccessRate),
            );
            claims.push(Claim::new(
                "optimality.path",
                "AM-CBF's successful paths are no longer than the linear baseline's",
                matches!((pa, pl), (Some(a), Some(l)) if a <= l),
                format!("path length of successful episodes: amcbf {} (success {}), linear {} (success {}); undefined when a method never succeeds", ci(Amcbf, Metric::PathLength), fmt(sa), ci(Linear, Metric::PathLength), fmt(sl)),
            ));
        }
        Experiment::Stability => {
            let (kn, kl) = (
                m(Nominal, Metric::TrappedRate),
                m(Linear, Metric::TrappedRate),
            );
            claims.push(Claim::new(
                "stability.trap",
                "The nominal CBF controller and the linear baseline get trapped",
                matches!((kn, kl), (Some(n), Some(l)) if n >= TRAP_THRESHOLD && l >= TRAP_THRESHOLD),
                format!("trapped rate: nominal {}, linear {} (holds when both >= 0.5)", ci(Nominal, Metric::TrappedRate), ci(Linear, Metric::TrappedRate)),
            ));
            let (sa, sl, sn) = (
                m(Amcbf, Metric::SuccessRate),
                m(Linear, Metric::SuccessRate),
                m(Nominal, Metric::SuccessRate),
            );
            claims.push(Claim::new(
                "stability.escape",
                "AM-CBF reaches the goal where they are stuck",
                matches!((sa, sl, sn), (Some(a), Some(l), Some(n)) if a >= ESCAPE_THRESHOLD && a > l && a > n),
                format!("success rate: amcbf {}, linear {}, nominal {}; trapped: amcbf {}; final distance: amcbf {}, linear {}, nominal {} (holds when amcbf success >= 0.5 and above both)",
                    ci(Amcbf, Metric::SuccessRate), ci(Linear, Metric::SuccessRate), ci(Nominal, Metric::SuccessRate), ci(Amcbf, Metric::TrappedRate),
                    ci(Amcbf, Metric::FinalDistance), ci(Linear, Metric::FinalDistance), ci(Nominal, Metric::FinalDistance)),
            ));
        }
        Experiment::Feasibility => {
            let (il, cl) = (
                m(Linear, Metric::InfeasibleRate),
                m(Linear, Metric::CollisionRate),
            );
            let (ia, ca) = (
                m(Amcbf, Metric::InfeasibleRate),
                m(Amcbf, Metric::CollisionRate),
            );
            let baseline_fails = matches!((il, cl), (Some(i), Some(c)) if i + c > 0.0);
            let amcbf_clean = matches!((ia, ca), (Some(i), Some(c)) if i == 0.0 && c == 0.0);
            claims.push(Claim::new(
                "feasibility.infeasibility",
                "The linear baseline meets infeasibility or collision where AM-CBF does not",
                baseline_fails && amcbf_clean,
                format!("episodes with an infeasible QP / with a collision: linear {} / {}, amcbf {} / {}", ci(Linear, Metric::InfeasibleRate), ci(Linear, Metric::CollisionRate), ci(Amcbf, Metric::InfeasibleRate), ci(Amcbf, Metric::CollisionRate)),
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
    let own = mean(methods, Amcbf, Metric::SuccessRate);
    let at =
        |v: &BTreeMap<Method, Metrics>, method: Method, metric: Metric| v[&method][&metric].mean;
    let mut holds = true;
    let mut evidence = Vec::new();
    for (name, v) in variants {
        let (a, l) = (
            at(v, Amcbf, Metric::SuccessRate),
            at(v, Linear, Metric::SuccessRate),
        );
        let (ca, cn) = (
            at(v, Amcbf, Metric::CollisionRate),
            at(v, Nominal, Metric::CollisionRate),
        );
        holds &= matches!((a, l, own, ca, cn), (Some(a), Some(l), Some(o), Some(ca), Some(cn))
            if a >= l && a >= o - TRANSFER_SLACK && ca <= cn + COLLISION_SLACK);
        evidence.push(format!(
            "{name}: success amcbf {}, linear {}; collision amcbf {}, nominal {}",
            v[&Amcbf][&Metric::SuccessRate].cell(),
            v[&Linear][&Metric::SuccessRate].cell(),
            v[&Amcbf][&Metric::CollisionRate].cell(),
            v[&Nominal][&Metric::CollisionRate].cell(),
        ));
    }
    Some(Claim::new(
        format!("{e}.adaptation"),
        "Trained on this scenario, AM-CBF adapts to unseen variants: on each, its success is at least the linear baseline's and within 0.1 of its own here, and it collides no more than nominal + 0.05",
        holds,
        format!("{}; amcbf success on the training scenario {}", evidence.join("; "), with_ci(methods, Amcbf, Metric::SuccessRate)),
            ))
}
