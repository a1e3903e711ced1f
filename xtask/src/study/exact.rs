//! Exact tests on paired per-seed differences, the tests that decide a study's claims.
//!
//! - [`sign_flip`]: the one-sided sign-flip (randomization) test of "the differences are centred
//!   above zero". Under the null each seed's difference is as likely to have either sign, so the
//!   p-value is the share of the `2^n` sign patterns whose sum is at least the observed one
//!   (Fisher's randomization test for paired data; Good, *Permutation Tests*, 2000, ch. 3).
//!   Every pattern is counted up to [`EXACT_UP_TO`] seeds, by meeting in the middle (the sums of
//!   each half's patterns, one half sorted): exact, and fast enough for the power rule's
//!   resamples. Above that a Monte Carlo estimate from a fixed seed, with its error.
//! - [`equivalence`]: two one-sided tests (Schuirmann 1987) against a margin, each a sign-flip
//!   test of the shifted differences.
//! - [`holm`]: Holm's step-down adjustment over a family (Holm 1979).
//!
//! Nothing here draws a random number below [`EXACT_UP_TO`] seeds, and above it the generator's
//! seed is fixed: the same differences give the same p-values.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Seeds up to which every sign pattern is counted (`2^20` sums per half at most).
pub(crate) const EXACT_UP_TO: usize = 40;

/// Sign patterns drawn above [`EXACT_UP_TO`] seeds.
pub(crate) const MONTE_CARLO_DRAWS: usize = 1_000_000;

/// The seed of the Monte Carlo draws.
const MONTE_CARLO_SEED: u64 = 0x51_6e_f1_1b;

/// Which sign of the differences `A - B` a claim expects.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Direction {
    /// `A - B` above zero (or above the claim's threshold).
    Greater,
    /// `A - B` below zero (or below the claim's threshold).
    Less,
}

impl Direction {
    /// The other direction.
    pub(crate) fn opposite(self) -> Direction {
        match self {
            Direction::Greater => Direction::Less,
            Direction::Less => Direction::Greater,
        }
    }

    /// `+1` for [`Direction::Greater`], `-1` for [`Direction::Less`].
    fn sign(self) -> f64 {
        match self {
            Direction::Greater => 1.0,
            Direction::Less => -1.0,
        }
    }
}

/// A one-sided p-value and, when it was estimated, its Monte Carlo standard error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PValue {
    pub(crate) p: f64,
    /// `None` when every sign pattern was counted.
    pub(crate) monte_carlo_error: Option<f64>,
}

/// The p-value of the one-sided sign-flip test of "`d` is centred on the `direction` side of
/// zero": the share of sign patterns `s` with `sum s_i |d_i|` at least the observed
/// `sum d_i` (oriented by `direction`), ties (within rounding) counted in. Zero differences leave
/// every pattern's sum as it is and are left out, which gives the same share. No differences,
/// or only zeros: p = 1.
pub(crate) fn sign_flip(d: &[f64], direction: Direction) -> PValue {
    let oriented: Vec<f64> = d
        .iter()
        .map(|x| x * direction.sign())
        .filter(|x| *x != 0.0)
        .collect();
    let n = oriented.len();
    if n == 0 {
        return PValue {
            p: 1.0,
            monte_carlo_error: None,
        };
    }
    let observed: f64 = oriented.iter().sum();
    let magnitudes: Vec<f64> = oriented.iter().map(|x| x.abs()).collect();
    // Sums of the same values in another order differ by rounding: a pattern whose sum is
    // within this of the observed one is a tie (its own pattern among them).
    let tolerance = 1e-10 * magnitudes.iter().sum::<f64>();
    let at_least = observed - tolerance;
    if n <= EXACT_UP_TO {
        let (left, right) = magnitudes.split_at(n / 2);
        let left = pattern_sums(left);
        let mut right = pattern_sums(right);
        right.sort_by(f64::total_cmp);
        let count: u64 = left
            .iter()
            .map(|l| (right.len() - right.partition_point(|r| l + r < at_least)) as u64)
            .sum();
        PValue {
            p: count as f64 / (1u64 << n) as f64,
            monte_carlo_error: None,
        }
    } else {
        let mut rng = StdRng::seed_from_u64(MONTE_CARLO_SEED);
        let hits = (0..MONTE_CARLO_DRAWS)
            .filter(|_| {
                let s: f64 = magnitudes
                    .iter()
                    .map(|m| if rng.random::<bool>() { *m } else { -m })
                    .sum();
                s >= at_least
            })
            .count();
        // The observed pattern counted among the draws (Phipson and Smyth 2010): never 0.
        let p = (hits + 1) as f64 / (MONTE_CARLO_DRAWS + 1) as f64;
        PValue {
            p,
            monte_carlo_error: Some((p * (1.0 - p) / MONTE_CARLO_DRAWS as f64).sqrt()),
        }
    }
}

/// The sums `sum s_i m_i` of every sign pattern `s` of `m` (`2^len` of them).
fn pattern_sums(m: &[f64]) -> Vec<f64> {
    let mut sums = Vec::with_capacity(1 << m.len());
    sums.push(0.0);
    for &v in m {
        let k = sums.len();
        for i in 0..k {
            let s = sums[i];
            sums[i] = s + v;
            sums.push(s - v);
        }
    }
    sums
}

/// The p-value of equivalence within `margin` (`|centre of d| < margin`) by two one-sided
/// sign-flip tests: `d + margin` above zero and `d - margin` below it; the larger p decides.
/// A margin that is not positive gives p = 1.
pub(crate) fn equivalence(d: &[f64], margin: f64) -> PValue {
    if margin.is_nan() || margin <= 0.0 {
        return PValue {
            p: 1.0,
            monte_carlo_error: None,
        };
    }
    let up: Vec<f64> = d.iter().map(|x| x + margin).collect();
    let down: Vec<f64> = d.iter().map(|x| x - margin).collect();
    let lower = sign_flip(&up, Direction::Greater);
    let upper = sign_flip(&down, Direction::Less);
    if lower.p >= upper.p {
        lower
    } else {
        upper
    }
}

/// Holm's step-down adjusted p-values of a family, in the order given: the `i`-th smallest p
/// times `m - i + 1`, made monotone and capped at 1. A hypothesis is rejected at level `alpha`
/// when its adjusted p is below `alpha`, which controls the family-wise error at `alpha`.
pub(crate) fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| p[i].total_cmp(&p[j]).then(i.cmp(&j)));
    let mut adjusted = vec![0.0; m];
    let mut running = 0.0_f64;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        adjusted[i] = running;
    }
    adjusted
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, pattern by pattern (the exact path must agree with it).
    fn brute(d: &[f64], direction: Direction) -> f64 {
        let n = d.len();
        let o: Vec<f64> = d.iter().map(|x| x * direction.sign()).collect();
        let t: f64 = o.iter().sum();
        let tol = 1e-10 * o.iter().map(|x| x.abs()).sum::<f64>();
        let hits = (0..1u64 << n)
            .filter(|mask| {
                let s: f64 = (0..n)
                    .map(|i| {
                        if mask >> i & 1 == 1 {
                            -o[i].abs()
                        } else {
                            o[i].abs()
                        }
                    })
                    .sum();
                s >= t - tol
            })
            .count();
        hits as f64 / (1u64 << n) as f64
    }

    #[test]
    fn all_positive_gives_the_smallest_p() {
        let d = [1.0, 2.0, 0.5, 3.0, 1.5, 2.5, 0.7, 1.1, 0.9, 2.2];
        assert_eq!(sign_flip(&d, Direction::Greater).p, 1.0 / 1024.0);
        assert_eq!(sign_flip(&d, Direction::Less).p, 1.0);
    }

    #[test]
    fn three_positive_and_seven_zeros_give_one_eighth() {
        let d = [0.56, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(sign_flip(&d, Direction::Greater).p, 0.125);
    }

    #[test]
    fn meet_in_the_middle_counts_as_the_definition() {
        let d = [0.3, -0.1, 0.2, 0.2, -0.4, 0.05, 0.0, 0.1, -0.2, 0.3, 0.25];
        for dir in [Direction::Greater, Direction::Less] {
            assert_eq!(sign_flip(&d, dir).p, brute(&d, dir));
        }
        // Ties: equal magnitudes whose sums tie with the observed one in many patterns.
        let e = [0.1, 0.1, -0.1, 0.1, 0.2, -0.1, 0.1];
        assert_eq!(
            sign_flip(&e, Direction::Greater).p,
            brute(&e, Direction::Greater)
        );
    }

    #[test]
    fn monte_carlo_above_the_exact_range_is_close_and_reports_its_error() {
        let d: Vec<f64> = (0..45).map(|i| (i as f64 * 0.37).sin() + 0.2).collect();
        let p = sign_flip(&d, Direction::Greater);
        let e = p.monte_carlo_error.expect("estimated");
        assert!(e > 0.0 && e < 1e-3);
        // The same input, the same estimate.
        assert_eq!(sign_flip(&d, Direction::Greater), p);
        // A clear shift: the sum is about 2.6 standard deviations of the null's above zero.
        assert!(p.p < 0.05, "{p:?}");
    }

    #[test]
    fn equivalence_within_and_outside_the_margin() {
        let within = [0.01, -0.02, 0.0, 0.01, 0.0, -0.01, 0.02, 0.0, 0.01, -0.01];
        assert_eq!(equivalence(&within, 0.05).p, 1.0 / 1024.0);
        let outside = [0.1, 0.08, 0.12, 0.09, 0.1, 0.11, 0.07, 0.1, 0.09, 0.1];
        assert_eq!(equivalence(&outside, 0.05).p, 1.0);
        assert_eq!(equivalence(&within, 0.0).p, 1.0);
    }

    #[test]
    fn holm_by_hand() {
        let adj = holm(&[0.01, 0.04, 0.03, 0.005]);
        // sorted: 0.005*4 = 0.02, 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 -> max 0.06
        let want = [0.03, 0.06, 0.06, 0.02];
        for (a, w) in adj.iter().zip(want) {
            assert!((a - w).abs() < 1e-12, "{adj:?}");
        }
        // 0.8 * 2 caps at 1, and the larger p cannot fall below it.
        assert_eq!(holm(&[0.9, 0.8]), vec![1.0, 1.0]);
        assert_eq!(holm(&[0.9, 0.2]), vec![0.9, 0.4]);
    }
}
