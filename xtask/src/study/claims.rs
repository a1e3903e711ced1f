//! The declared claims ([`crate::study::declared`]) decided on a study's `summary.json`, never
//! asserted. Each paired or level claim is decided by exact sign-flip tests on its per-seed
//! values ([`crate::study::exact`]): its direction, the opposite one and, with a margin,
//! equivalence. Over the primary family every one of those tests goes into one Holm correction
//! at the declared `alpha`; a primary claim `holds`, is `worse`, `equivalent` or `undecided`.
//! Exploratory claims get their p-values and no verdict. The bootstrap interval describes the
//! effect and decides nothing, so no verdict depends on a random draw.

use amcbf_ddpg::Method;
use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use crate::study::declared::{Arm, Declaration, Declared, Family, Test};
use crate::study::exact::{equivalence, holm, sign_flip, Direction};
use crate::study::stats::{bootstrap, mean};
use crate::study::summary::{Metrics, Shape, Summary};

/// The seed of the effect intervals' bootstrap (descriptive only).
pub(crate) const BOOTSTRAP_SEED: u64 = 0x5eed_1a7e;

/// A primary claim's verdict.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Verdict {
    /// Decided in the claimed direction.
    Holds,
    /// Decided in the opposite direction.
    Worse,
    /// Decided to be within the claim's margin of no difference.
    Equivalent,
    /// Not decided either way by these seeds.
    Undecided,
}

impl Verdict {
    /// How the report writes it.
    pub(crate) fn label(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::Worse => "worse",
            Verdict::Equivalent => "equivalent",
            Verdict::Undecided => "undecided",
        }
    }

    /// Every verdict, in tally order.
    pub(crate) const ALL: [Verdict; 4] = [
        Verdict::Holds,
        Verdict::Worse,
        Verdict::Equivalent,
        Verdict::Undecided,
    ];
}

/// One claim as decided, as `summary.json` holds it (keys in alphabetical order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Claim {
    /// The method tested (`method` or `method@variant`); `None` for a shape claim.
    pub(crate) a: Option<String>,
    /// The method(s) compared with: one set of runs (empty for a level or shape claim).
    pub(crate) b: Vec<String>,
    /// Seeds whose value differs from the threshold (for a paired claim at threshold 0: the
    /// seeds where the two methods differ).
    pub(crate) differing_seeds: usize,
    /// The sign the claim expects of `per_seed - threshold`.
    pub(crate) direction: Option<Direction>,
    /// The mean of `per_seed`.
    pub(crate) effect: Option<f64>,
    /// The numbers in words.
    pub(crate) evidence: String,
    pub(crate) family: Family,
    pub(crate) id: String,
    /// The 95 % percentile-bootstrap interval of `effect` (a description; the tests decide).
    pub(crate) interval: Option<[f64; 2]>,
    pub(crate) kind: String,
    pub(crate) margin: Option<f64>,
    /// The metric, or metrics summed (`a + b`).
    pub(crate) metric: Option<String>,
    /// The Monte Carlo error of the p-values where they were estimated (above
    /// [`crate::study::exact::EXACT_UP_TO`] seeds).
    pub(crate) monte_carlo_error: Option<f64>,
    /// Holm-adjusted over the primary family (primary claims only).
    pub(crate) p_adjusted: Option<f64>,
    /// The equivalence test's p (with a margin).
    pub(crate) p_equivalence: Option<f64>,
    pub(crate) p_equivalence_adjusted: Option<f64>,
    /// The one-sided p against the claim's direction.
    pub(crate) p_opposite: Option<f64>,
    pub(crate) p_opposite_adjusted: Option<f64>,
    /// The one-sided p in the claim's direction.
    pub(crate) p_value: Option<f64>,
    /// `A - B` (paired) or `A` (level) per seed, in seed order, over the seeds where defined;
    /// for a shape claim each seed's least non-linearity.
    pub(crate) per_seed: Vec<f64>,
    /// The seeds of `per_seed` (indices into the study's seeds).
    pub(crate) seeds: Vec<usize>,
    pub(crate) statement: String,
    pub(crate) threshold: f64,
    /// Primary claims only.
    pub(crate) verdict: Option<Verdict>,
}

/// Decides every declared claim of the summary's experiments into `summary` (each
/// experiment's `claims`, in declaration order), the effect intervals bootstrapped from
/// `bootstrap_seed`. Claims of experiments not in the study, or on a method or variant that was
/// not run (e.g. `amcbf-ctx` without `--with`), are left out. A claim on a metric the summary
/// does not hold for that arm is an error naming the claim.
pub(crate) fn decide(
    summary: &mut Summary,
    declaration: &Declaration,
    bootstrap_seed: u64,
) -> anyhow::Result<()> {
    let mut decided: Vec<(String, Claim)> = Vec::new();
    for d in &declaration.claims {
        let e = d.experiment.name();
        if !summary.experiments.contains_key(e) {
            continue;
        }
        let claim = describe(summary, d, bootstrap_seed)
            .with_context(|| format!("claims.toml: claim `{}`", d.id))?;
        decided.extend(claim.map(|c| (e.to_string(), c)));
    }
    adjust(&mut decided, declaration.source.alpha);
    summary.claims_file = declaration.source.clone();
    for x in summary.experiments.values_mut() {
        x.claims.clear();
    }
    for (e, c) in decided {
        summary
            .experiments
            .get_mut(&e)
            .expect("kept above")
            .claims
            .push(c);
    }
    Ok(())
}

/// Holm's correction over every test of the primary claims, and their verdicts.
fn adjust(decided: &mut [(String, Claim)], alpha: f64) {
    let mut family = Vec::new();
    for (_, c) in decided.iter().filter(|(_, c)| c.family == Family::Primary) {
        family.extend(c.p_value);
        family.extend(c.p_opposite);
        family.extend(c.p_equivalence);
    }
    let adjusted = holm(&family);
    let mut next = adjusted.into_iter();
    for (_, c) in decided
        .iter_mut()
        .filter(|(_, c)| c.family == Family::Primary)
    {
        let mut take = |p: Option<f64>| p.map(|_| next.next().expect("one per test"));
        c.p_adjusted = take(c.p_value);
        c.p_opposite_adjusted = take(c.p_opposite);
        c.p_equivalence_adjusted = take(c.p_equivalence);
        let below = |p: Option<f64>| p.is_some_and(|p| p < alpha);
        c.verdict = Some(if below(c.p_adjusted) {
            Verdict::Holds
        } else if below(c.p_opposite_adjusted) {
            Verdict::Worse
        } else if below(c.p_equivalence_adjusted) {
            Verdict::Equivalent
        } else {
            Verdict::Undecided
        });
    }
}

/// The metrics of `arm` on experiment `e`: `None` when its method or variant was not run.
fn arm_metrics<'s>(summary: &'s Summary, e: &str, arm: &Arm) -> Option<&'s Metrics> {
    let x = &summary.experiments[e];
    match &arm.variant {
        None => x.methods.get(&arm.method).map(|m| &m.eval),
        Some(v) => x.generalisation.get(v)?.get(&arm.method),
    }
}

/// Per seed, the sum of `metrics` of `arm` (`None` where any is undefined); `Ok(None)` when the
/// arm was not run.
fn values(
    summary: &Summary,
    e: &str,
    arm: &Arm,
    metrics: &[crate::study::metric::Metric],
) -> anyhow::Result<Option<Vec<Option<f64>>>> {
    let Some(m) = arm_metrics(summary, e, arm) else {
        return Ok(None);
    };
    let x = &summary.experiments[e];
    let seeds = if x.seeds > 0 { x.seeds } else { summary.seeds };
    let mut sum = vec![Some(0.0); seeds as usize];
    for metric in metrics {
        let Some(agg) = m.get(metric) else {
            bail!(
                "{} on {e}{} has no metric `{metric}`",
                arm.method.name(),
                arm.variant
                    .as_ref()
                    .map_or(String::new(), |v| format!(" (variant {v})"))
            );
        };
        for (s, v) in sum.iter_mut().zip(&agg.per_seed) {
            *s = match (*s, v) {
                (Some(a), Some(b)) => Some(a + b),
                _ => None,
            };
        }
    }
    Ok(Some(sum))
}

/// Seeds where every series is defined: their indices and the series' values there.
fn defined(series: &[&[Option<f64>]]) -> (Vec<usize>, Vec<Vec<f64>>) {
    let n = series.first().map_or(0, |s| s.len());
    let seeds: Vec<usize> = (0..n)
        .filter(|&i| series.iter().all(|s| s[i].is_some()))
        .collect();
    let vals = series
        .iter()
        .map(|s| seeds.iter().map(|&i| s[i].expect("defined")).collect())
        .collect();
    (seeds, vals)
}

/// One claim with its tests (not yet adjusted); `Ok(None)` when an arm was not run.
fn describe(summary: &Summary, d: &Declared, bootstrap_seed: u64) -> anyhow::Result<Option<Claim>> {
    let e = d.experiment.name();
    let base = blank(d);
    match &d.test {
        Test::Shape { threshold } => Ok(Some(shape(summary, e, *threshold, base))),
        Test::Level {
            metric,
            a,
            direction,
            threshold,
        } => {
            let Some(va) = values(summary, e, a, metric)? else {
                return Ok(None);
            };
            let (seeds, v) = defined(&[&va]);
            let claim = Claim {
                a: Some(a.label()),
                kind: "level".to_string(),
                metric: Some(metric_label(metric)),
                ..base
            };
            Ok(Some(tested(
                claim,
                seeds,
                v[0].clone(),
                *direction,
                *threshold,
                None,
                bootstrap_seed,
            )))
        }
        Test::Paired {
            metric,
            a,
            b,
            direction,
            threshold,
            margin,
        } => paired(
            summary,
            e,
            (a, b),
            metric,
            (*direction, *threshold, *margin),
            base,
            bootstrap_seed,
        ),
    }
}

/// Claim `d` before its test: its id, family and statement, everything else empty.
fn blank(d: &Declared) -> Claim {
    Claim {
        a: None,
        b: Vec::new(),
        differing_seeds: 0,
        direction: None,
        effect: None,
        evidence: String::new(),
        family: d.family,
        id: d.id.clone(),
        interval: None,
        kind: String::new(),
        margin: None,
        metric: None,
        monte_carlo_error: None,
        p_adjusted: None,
        p_equivalence: None,
        p_equivalence_adjusted: None,
        p_opposite: None,
        p_opposite_adjusted: None,
        p_value: None,
        per_seed: Vec::new(),
        seeds: Vec::new(),
        statement: d.statement.clone(),
        threshold: 0.0,
        verdict: None,
    }
}

/// A paired claim: `a` against the first of `b` (several `b` declared as one set of runs; where
/// they differ, the first decides and the evidence says so), tested on the per-seed differences.
#[allow(clippy::too_many_arguments)]
fn paired(
    summary: &Summary,
    e: &str,
    (a, b): (&Arm, &[Arm]),
    metric: &[crate::study::metric::Metric],
    (direction, threshold, margin): (Direction, f64, Option<f64>),
    base: Claim,
    bootstrap_seed: u64,
) -> anyhow::Result<Option<Claim>> {
    let Some(va) = values(summary, e, a, metric)? else {
        return Ok(None);
    };
    let mut bs = Vec::new();
    for arm in b {
        match values(summary, e, arm, metric)? {
            Some(v) => bs.push((arm, v)),
            None => return Ok(None),
        }
    }
    // Several `b` are declared one set of runs: where they differ, the first decides
    // and the evidence says so.
    let (first, vb) = &bs[0];
    let differ: Vec<String> = bs[1..]
        .iter()
        .filter(|(_, v)| v != vb)
        .map(|(arm, _)| arm.label())
        .collect();
    let (seeds, v) = defined(&[&va, vb]);
    let diff: Vec<f64> = v[0].iter().zip(&v[1]).map(|(x, y)| x - y).collect();
    let claim = Claim {
        a: Some(a.label()),
        b: if differ.is_empty() {
            b.iter().map(Arm::label).collect()
        } else {
            vec![first.label()]
        },
        kind: "paired".to_string(),
        metric: Some(metric_label(metric)),
        evidence: if differ.is_empty() {
            String::new()
        } else {
            format!(
                "declared the same runs as {}, but they differ here: decided against {} alone; ",
                differ.join(", "),
                first.label()
            )
        },
        ..base
    };
    Ok(Some(tested(
        claim,
        seeds,
        diff,
        direction,
        threshold,
        margin,
        bootstrap_seed,
    )))
}

/// `metric` or `a + b`.
fn metric_label(metrics: &[crate::study::metric::Metric]) -> String {
    metrics
        .iter()
        .map(|m| m.name())
        .collect::<Vec<_>>()
        .join(" + ")
}

/// `claim` with its per-seed values and its tests.
fn tested(
    claim: Claim,
    seeds: Vec<usize>,
    per_seed: Vec<f64>,
    direction: Direction,
    threshold: f64,
    margin: Option<f64>,
    bootstrap_seed: u64,
) -> Claim {
    let shifted: Vec<f64> = per_seed.iter().map(|x| x - threshold).collect();
    let n = per_seed.len();
    if n == 0 {
        return Claim {
            direction: Some(direction),
            threshold,
            margin,
            evidence: format!("{}no seed where it is defined", claim.evidence),
            ..claim
        };
    }
    let effect = mean(&per_seed);
    let interval = bootstrap(&per_seed, bootstrap_seed, mean);
    let p = sign_flip(&shifted, direction);
    let q = sign_flip(&shifted, direction.opposite());
    let eq = margin.map(|m| equivalence(&shifted, m));
    let differing = shifted.iter().filter(|x| **x != 0.0).count();
    let mc = [Some(p), Some(q), eq]
        .into_iter()
        .flatten()
        .filter_map(|p| p.monte_carlo_error)
        .fold(None, |acc: Option<f64>, e| {
            Some(acc.map_or(e, |a| a.max(e)))
        });
    let what = match claim.kind.as_str() {
        "level" => format!(
            "{} {}",
            claim.a.as_deref().unwrap_or(""),
            claim.metric.as_deref().unwrap_or("")
        ),
        _ => format!(
            "{} {} - {}",
            claim.metric.as_deref().unwrap_or(""),
            claim.a.as_deref().unwrap_or(""),
            claim.b.first().map_or("", |s| s.as_str())
        ),
    };
    let evidence = format!(
        "{}{what}: {effect:+.3} [{:+.3}, {:+.3}] over {n} seeds, {differing} differing from {threshold}; p {} ({}), {} against{}",
        claim.evidence,
        interval[0],
        interval[1],
        fmt_p(p.p),
        direction_word(direction),
        fmt_p(q.p),
        eq.map_or(String::new(), |e| format!(", equivalence within {} p {}", margin.unwrap_or(0.0), fmt_p(e.p))),
    );
    Claim {
        differing_seeds: differing,
        direction: Some(direction),
        effect: Some(effect),
        evidence,
        interval: Some(interval),
        margin,
        monte_carlo_error: mc,
        p_equivalence: eq.map(|e| e.p),
        p_opposite: Some(q.p),
        p_value: Some(p.p),
        per_seed,
        seeds,
        threshold,
        ..claim
    }
}

/// `greater` or `less`.
fn direction_word(d: Direction) -> &'static str {
    match d {
        Direction::Greater => "greater",
        Direction::Less => "less",
    }
}

/// A p-value as the report writes it: three significant figures.
pub(crate) fn fmt_p(p: f64) -> String {
    if p >= 0.001 {
        format!("{p:.3}")
    } else {
        format!("{p:.2e}")
    }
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

/// The shape claim of experiment `e`: every learned function class-K and further than
/// `threshold` from a straight line. Exact, not estimated: every seed's function is sampled.
fn shape(summary: &Summary, e: &str, threshold: f64, base: Claim) -> Claim {
    let z = &summary.class_k.z;
    let learned = summary
        .class_k
        .amcbf_all_functions
        .get(e)
        .map_or(&[][..], |v| v.as_slice());
    let all_class_k = learned
        .iter()
        .all(|fns| fns.iter().all(|k| is_class_k(z, k)));
    let per_seed: Vec<f64> = learned
        .iter()
        .map(|fns| {
            fns.iter()
                .filter_map(|k| Shape::of(z, k))
                .map(|s| s.nonlinearity)
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let slopes = learned
        .iter()
        .flat_map(|fns| fns.iter().filter_map(|k| Shape::of(z, k)))
        .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], s| {
            [lo.min(s.slope_at_zero), hi.max(s.slope_at_zero)]
        });
    let least = per_seed.iter().copied().fold(f64::INFINITY, f64::min);
    let holds = all_class_k && !per_seed.is_empty() && least > threshold;
    Claim {
        a: Some(Method::Amcbf.name().to_string()),
        effect: least.is_finite().then_some(least),
        evidence: format!(
            "all learned samples strictly increasing with kappa(0) = 0: {all_class_k}; smallest non-linearity over seeds and functions {least:.3} (threshold {threshold}); slopes at 0 from {:.2} to {:.2}; {}",
            slopes[0],
            slopes[1],
            if holds { "every function is non-linear" } else { "not every function is non-linear" }
        ),
        kind: "shape".to_string(),
        seeds: (0..per_seed.len()).collect(),
        per_seed,
        threshold,
        ..base
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A primary paired claim, not yet tested.
    fn untested() -> Claim {
        Claim {
            a: Some("amcbf".to_string()),
            b: vec!["linear".to_string()],
            differing_seeds: 0,
            direction: None,
            effect: None,
            evidence: String::new(),
            family: Family::Primary,
            id: "made_up".to_string(),
            interval: None,
            kind: "paired".to_string(),
            margin: None,
            metric: Some("mean_return".to_string()),
            monte_carlo_error: None,
            p_adjusted: None,
            p_equivalence: None,
            p_equivalence_adjusted: None,
            p_opposite: None,
            p_opposite_adjusted: None,
            p_value: None,
            per_seed: Vec::new(),
            seeds: Vec::new(),
            statement: "made up".to_string(),
            threshold: 0.0,
            verdict: None,
        }
    }

    /// A primary paired claim on made-up per-seed differences, tested and decided alone.
    fn decided(per_seed: &[f64], margin: Option<f64>) -> Claim {
        let seeds = (0..per_seed.len()).collect();
        let claim = tested(
            untested(),
            seeds,
            per_seed.to_vec(),
            Direction::Greater,
            0.0,
            margin,
            BOOTSTRAP_SEED,
        );
        let mut family = vec![(String::new(), claim)];
        adjust(&mut family, 0.05);
        family.pop().unwrap().1
    }

    #[test]
    fn made_up_differences_get_the_verdict_they_must() {
        // All ten positive: p = 1/1024, Holm over its three tests at most 3/1024.
        let all = decided(
            &[0.5, 1.0, 2.0, 0.1, 0.3, 0.7, 1.1, 0.2, 0.9, 0.4],
            Some(0.05),
        );
        assert_eq!(all.verdict, Some(Verdict::Holds), "{}", all.evidence);
        assert!((all.p_value.unwrap() - 1.0 / 1024.0).abs() < 1e-15);
        assert_eq!(all.differing_seeds, 10);
        // Three of ten positive, the rest exactly zero: p = 1/8 whatever the bootstrap says.
        let three = decided(
            &[0.56, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0],
            Some(0.05),
        );
        assert_eq!(
            three.verdict,
            Some(Verdict::Undecided),
            "{}",
            three.evidence
        );
        assert!((three.p_value.unwrap() - 0.125).abs() < 1e-15);
        assert_eq!(three.differing_seeds, 3);
        // The same within a margin of 0.6: every difference is inside it, so equivalent.
        let within = decided(
            &[0.56, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0],
            Some(0.6),
        );
        assert_eq!(
            within.verdict,
            Some(Verdict::Equivalent),
            "{}",
            within.evidence
        );
        // Small differences of both signs well inside the margin: equivalent, not a win.
        let level = decided(
            &[0.01, -0.02, 0.0, 0.03, -0.01, 0.02, -0.03, 0.01, 0.0, -0.01],
            Some(0.5),
        );
        assert_eq!(
            level.verdict,
            Some(Verdict::Equivalent),
            "{}",
            level.evidence
        );
        // All negative: decided the other way.
        let worse = decided(
            &[-0.5, -1.0, -2.0, -0.1, -0.3, -0.7, -1.1, -0.2, -0.9, -0.4],
            None,
        );
        assert_eq!(worse.verdict, Some(Verdict::Worse), "{}", worse.evidence);
    }

    #[test]
    fn no_verdict_or_p_value_depends_on_the_bootstrap_seed() {
        let d = [0.56, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0, -0.02, 0.3, 0.0];
        let tests = |seed: u64| {
            let c = tested(
                untested(),
                (0..d.len()).collect(),
                d.to_vec(),
                Direction::Greater,
                0.0,
                Some(0.05),
                seed,
            );
            (c.p_value, c.p_opposite, c.p_equivalence, c.interval)
        };
        let (p, q, e, interval) = tests(BOOTSTRAP_SEED);
        let mut moved = false;
        for seed in 1..20 {
            let (p2, q2, e2, i2) = tests(seed);
            assert_eq!((p, q, e), (p2, q2, e2), "seed {seed}");
            moved |= i2 != interval;
        }
        // The interval does move with the seed: the test would catch a verdict read from it.
        assert!(moved);
    }
}
