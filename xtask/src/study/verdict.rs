//! Verdicts from intervals, as rliable recommends (Agarwal et al. 2021, "Deep Reinforcement
//! Learning at the Edge of the Statistical Precipice"): the interquartile mean over runs with a
//! bootstrap interval, the paired per-seed difference of two methods with its interval, the
//! probability of improvement, and a three-valued verdict of a claim against its threshold.
//! Every bootstrap draws from a generator with a fixed seed, so the same runs give the same
//! numbers.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Resamples of every bootstrap.
pub(crate) const RESAMPLES: usize = 2000;

/// The seed of the verdicts' bootstraps' generator.
const BOOTSTRAP_SEED: u64 = 0x5eed_1a7e;

/// A claim's verdict from its interval.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Verdict {
    /// The whole interval clears the threshold.
    Holds,
    /// The interval straddles the threshold: these runs cannot tell.
    Inconclusive,
    /// The whole interval is on the wrong side of the threshold.
    DoesNotHold,
}

impl Verdict {
    /// The verdict of "the quantity is above `threshold`" given its interval `[lo, hi]`.
    pub(crate) fn above(interval: [f64; 2], threshold: f64) -> Verdict {
        let [lo, hi] = interval;
        if lo > threshold {
            Verdict::Holds
        } else if hi < threshold {
            Verdict::DoesNotHold
        } else {
            Verdict::Inconclusive
        }
    }

    /// The verdict of "the quantity is below `threshold`" given its interval.
    pub(crate) fn below(interval: [f64; 2], threshold: f64) -> Verdict {
        let [lo, hi] = interval;
        Verdict::above([-hi, -lo], -threshold)
    }

    /// How the report writes it.
    pub(crate) fn label(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::Inconclusive => "inconclusive",
            Verdict::DoesNotHold => "does not hold",
        }
    }
}

/// The interquartile mean: the mean of the middle half of the values (a quarter trimmed from
/// each end, by count, as `scipy.stats.trim_mean(x, 0.25)` does). `None` for no values.
pub(crate) fn iqm(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    let middle = &v[cut..v.len() - cut];
    Some(middle.iter().sum::<f64>() / middle.len() as f64)
}

/// The 95 % percentile interval of `stat` over bootstrap resamples of `xs` (resampled with
/// replacement, `RESAMPLES` times, from a generator seeded with `seed`).
pub(crate) fn bootstrap(xs: &[f64], seed: u64, stat: impl Fn(&[f64]) -> f64) -> [f64; 2] {
    let n = xs.len();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut sample = vec![0.0; n];
    let mut stats: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            for s in &mut sample {
                *s = xs[rng.random_range(0..n)];
            }
            stat(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    let at = |q: f64| stats[(q * (RESAMPLES - 1) as f64).round() as usize];
    [at(0.025), at(0.975)]
}

/// The IQM over runs with its 95 % bootstrap interval (runs resampled within the experiment:
/// rliable's stratified bootstrap with one task). `None` for no runs.
pub(crate) fn iqm_with_interval(xs: &[f64]) -> Option<(f64, [f64; 2])> {
    let point = iqm(xs)?;
    Some((
        point,
        bootstrap(xs, BOOTSTRAP_SEED, |s| iqm(s).unwrap_or(f64::NAN)),
    ))
}

/// A comparison of method `a` with method `b` on the same seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Paired {
    /// The mean over seeds of `a - b`.
    pub(crate) mean_difference: f64,
    /// Its 95 % bootstrap interval (seeds resampled, each with both methods' runs).
    pub(crate) interval: [f64; 2],
    /// `P(a > b)` over every pair of runs (`P(a < b)` where lower is better), ties counted half
    /// (the Mann-Whitney statistic divided by the number of pairs): rliable's probability of
    /// improvement of `a` over `b`.
    pub(crate) probability_of_improvement: f64,
    /// The per-seed differences.
    pub(crate) per_seed: Vec<f64>,
}

/// The paired comparison of `a` and `b` (`a[k]` and `b[k]` the same seed) on a metric where
/// higher is better (or lower, with `higher_is_better` false); `None` when the lengths differ or
/// there are no seeds.
pub(crate) fn paired(a: &[f64], b: &[f64], higher_is_better: bool) -> Option<Paired> {
    if a.len() != b.len() || a.is_empty() {
        return None;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    Some(Paired {
        mean_difference: mean(&d),
        interval: bootstrap(&d, BOOTSTRAP_SEED, mean),
        probability_of_improvement: if higher_is_better {
            probability_of_improvement(a, b)
        } else {
            probability_of_improvement(b, a)
        },
        per_seed: d,
    })
}

/// The mean of `xs` (NaN for none).
pub(crate) fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// `P(X > Y) + P(X = Y) / 2` for `X` drawn from `a` and `Y` from `b`.
pub(crate) fn probability_of_improvement(a: &[f64], b: &[f64]) -> f64 {
    let mut score = 0.0;
    for x in a {
        for y in b {
            score += if x > y {
                1.0
            } else if x == y {
                0.5
            } else {
                0.0
            };
        }
    }
    score / (a.len() * b.len()) as f64
}

/// The plateau rule of a study's budgets: a learning curve (evaluation success every
/// `eval_every` episodes) has levelled off when the mean of its last `window` points moved by
/// less than `per_100` per 100 episodes against the mean of the `window` points before them.
/// `None` while the curve is shorter than two windows.
pub(crate) fn plateaued(
    curve: &[f64],
    eval_every: usize,
    window: usize,
    per_100: f64,
) -> Option<bool> {
    if window == 0 || curve.len() < 2 * window || eval_every == 0 {
        return None;
    }
    let last = mean(&curve[curve.len() - window..]);
    let before = mean(&curve[curve.len() - 2 * window..curve.len() - window]);
    let episodes = (window * eval_every) as f64;
    Some((last - before).abs() / episodes * 100.0 < per_100)
}

/// The episode from which a learning curve stays levelled off by [`plateaued`]: the end of the
/// shortest prefix that has plateaued while every longer prefix has too (what a budget must
/// reach); `None` when the whole curve has not.
pub(crate) fn plateau_episode(
    curve: &[f64],
    eval_every: usize,
    window: usize,
    per_100: f64,
) -> Option<usize> {
    let mut from = None;
    for end in 1..=curve.len() {
        match plateaued(&curve[..end], eval_every, window, per_100) {
            Some(true) => {
                from.get_or_insert(end * eval_every);
            }
            Some(false) => from = None,
            None => {}
        }
    }
    from
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On made-up curves (a point every 20 episodes, windows of 5): a curve that rises and then
    /// holds levels off where its window means stop moving; one that keeps rising, or collapses
    /// late, has not; a flat one has from the first two windows on.
    #[test]
    fn the_plateau_episode_on_made_up_curves() {
        let rule = |c: &[f64]| plateau_episode(c, 20, 5, 0.05);
        // 0.1 to 0.8 in steps of 0.1 (episodes 20-160), then 0.8: the window means are 0.74 and
        // 0.8 at 200 and 300 (0.06 apart), 0.78 and 0.8 at 220 and 320 (0.02).
        let mut rising = vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8];
        rising.extend([0.8; 12]);
        assert_eq!(rule(&rising), Some(320));
        let steady: Vec<f64> = (0..20).map(|i| 0.02 * f64::from(i)).collect();
        assert_eq!(rule(&steady), None, "0.1 per 100 episodes");
        let mut late = vec![0.9; 15];
        late.extend([0.2; 5]);
        assert_eq!(rule(&late), None, "a late collapse undoes the plateau");
        assert_eq!(rule(&[0.5; 12]), Some(200));
        assert_eq!(rule(&[0.5; 9]), None, "shorter than two windows");
    }

    #[test]
    fn iqm_trims_a_quarter_from_each_end() {
        assert_eq!(iqm(&[]), None);
        assert_eq!(iqm(&[3.0]), Some(3.0));
        // 8 values: the middle 4.
        assert_eq!(
            iqm(&[100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -100.0]),
            Some(3.5)
        );
        // 10 values: 2 trimmed from each end.
        let xs: Vec<f64> = (0..10).map(f64::from).collect();
        assert_eq!(iqm(&xs), Some(4.5));
    }

    #[test]
    fn a_claim_whose_interval_straddles_its_threshold_is_inconclusive() {
        assert_eq!(Verdict::above([0.1, 0.4], 0.0), Verdict::Holds);
        assert_eq!(Verdict::above([-0.1, 0.4], 0.0), Verdict::Inconclusive);
        assert_eq!(Verdict::above([-0.4, -0.1], 0.0), Verdict::DoesNotHold);
        assert_eq!(Verdict::above([0.0, 0.4], 0.0), Verdict::Inconclusive);
        assert_eq!(Verdict::below([-0.4, -0.1], 0.0), Verdict::Holds);
        assert_eq!(Verdict::below([-0.1, 0.4], 0.0), Verdict::Inconclusive);
        assert_eq!(Verdict::below([0.1, 0.4], 0.0), Verdict::DoesNotHold);
        // From runs: a method better on 9 of 10 seeds by a wide margin holds; one that wins
        // half the seeds and loses the others straddles zero.
        let base = [0.5; 10];
        let better = [0.9, 0.8, 0.85, 0.9, 0.95, 0.7, 0.8, 0.9, 0.85, 0.4];
        let p = paired(&better, &base, true).unwrap();
        assert_eq!(Verdict::above(p.interval, 0.0), Verdict::Holds, "{p:?}");
        let mixed = [0.9, 0.1, 0.9, 0.1, 0.9, 0.1, 0.9, 0.1, 0.9, 0.1];
        let p = paired(&mixed, &base, true).unwrap();
        assert_eq!(
            Verdict::above(p.interval, 0.0),
            Verdict::Inconclusive,
            "{p:?}"
        );
        assert!((p.probability_of_improvement - 0.5).abs() < 1e-12);
    }

    #[test]
    fn paired_differences_and_probability_of_improvement() {
        let p = paired(&[1.0, 2.0, 3.0], &[0.0, 2.0, 5.0], true).unwrap();
        assert_eq!(p.per_seed, vec![1.0, 0.0, -2.0]);
        assert!((p.mean_difference + 1.0 / 3.0).abs() < 1e-12);
        assert!(p.interval[0] <= p.mean_difference && p.mean_difference <= p.interval[1]);
        // Pairs (a, b): 1 beats 0; 2 beats 0, ties 2; 3 beats 0 and 2: (1 + 1.5 + 2) / 9.
        assert!((p.probability_of_improvement - 4.5 / 9.0).abs() < 1e-12);
        assert!(paired(&[1.0], &[1.0, 2.0], true).is_none());
        // Lower is better: the probability that a is below b.
        let low = paired(&[1.0, 2.0, 3.0], &[0.0, 2.0, 5.0], false).unwrap();
        assert!((low.probability_of_improvement - 4.5 / 9.0).abs() < 1e-12);
        let low = paired(&[0.0, 0.0], &[1.0, 1.0], false).unwrap();
        assert_eq!(low.probability_of_improvement, 1.0);
        // The bootstrap is seeded: the same runs give the same interval.
        assert_eq!(paired(&[1.0, 2.0, 3.0], &[0.0, 2.0, 5.0], true).unwrap(), p);
    }

    #[test]
    fn the_plateau_rule_on_made_up_curves() {
        // Rising by 0.1 every 20 episodes: 0.5 per 100 episodes, not a plateau.
        let rising: Vec<f64> = (0..20).map(|k| 0.1 * k as f64 / 2.0).collect();
        assert_eq!(plateaued(&rising, 20, 5, 0.05), Some(false));
        // Flat at 0.8 with noise of +-0.01 around it: a plateau.
        let flat: Vec<f64> = (0..20)
            .map(|k| 0.8 + if k % 2 == 0 { 0.01 } else { -0.01 })
            .collect();
        assert_eq!(plateaued(&flat, 20, 5, 0.05), Some(true));
        // Too short to tell.
        assert_eq!(plateaued(&flat[..9], 20, 5, 0.05), None);
    }
}
