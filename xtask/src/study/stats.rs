//! Descriptive statistics of a study: seeded bootstrap intervals of the mean (they describe an
//! effect; the exact tests of [`crate::study::exact`] decide), and the plateau rule of the
//! training budgets. Every bootstrap draws from a generator with a fixed seed, so the same runs
//! give the same numbers.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Resamples of every bootstrap.
pub(crate) const RESAMPLES: usize = 2000;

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

/// The interquartile mean of `xs`: the mean of its middle half, a quarter of the sorted values
/// (fractionally, as a trimmed mean) cut from each end (Agarwal et al. 2021, "Deep RL at the
/// edge of the statistical precipice"). Less moved by one outlying seed than the mean, less
/// wasteful than the median. NaN for none.
pub(crate) fn iqm(xs: &[f64]) -> f64 {
    let n = xs.len();
    if n == 0 {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let (lo, hi) = (n as f64 * 0.25, n as f64 * 0.75);
    // Each value's share of the middle half [lo, hi) of the ranks [0, n).
    let (mut sum, mut weight) = (0.0, 0.0);
    for (i, x) in v.iter().enumerate() {
        let w = ((i + 1) as f64).min(hi) - (i as f64).max(lo);
        if w > 0.0 {
            sum += w * x;
            weight += w;
        }
    }
    sum / weight
}

/// The mean of `xs` (NaN for none).
pub(crate) fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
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

/// What the level rule says of one learning curve ([`level_reached`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Level {
    /// The curve's level: its mean over the second half of its points.
    pub(crate) level: f64,
    /// The first episode at which the mean of the `window` points ending there is at least the
    /// level less the margin (what a budget must reach).
    pub(crate) reached: usize,
    /// Whether the curve was still rising: its last quarter's mean above its third quarter's
    /// by more than the margin, so that its level is an underestimate.
    pub(crate) rising: bool,
}

/// The level rule of a study's budgets: where a learning curve (a point every `eval_every`
/// episodes, higher is better), trained to twice a budget, first reaches the level it holds over
/// its second half, within `margin` (the margin its claims call no practical difference). A dip
/// late in training lowers the level it is measured against rather than undoing the rule, so a
/// run that has learned and then wavers does not read as one that never learned. `None` while the
/// curve is shorter than four windows.
pub(crate) fn level_reached(
    curve: &[f64],
    eval_every: usize,
    window: usize,
    margin: f64,
) -> Option<Level> {
    let n = curve.len();
    if window == 0 || eval_every == 0 || n < 4 * window {
        return None;
    }
    let half = n / 2;
    let level = mean(&curve[half..]);
    let three_quarters = half + (n - half) / 2;
    let rising = mean(&curve[three_quarters..]) - mean(&curve[half..three_quarters]) > margin;
    // The second half's windows average to about the level, so one of them reaches it.
    let end = (window..=n)
        .find(|&end| mean(&curve[end - window..end]) >= level - margin)
        .unwrap_or(n);
    Some(Level {
        level,
        reached: end * eval_every,
        rising,
    })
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

    #[test]
    fn the_interquartile_mean_is_the_mean_of_the_middle_half() {
        // Eight values: the middle four.
        assert_eq!(iqm(&[100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -100.0]), 3.5);
        // Ten values: ranks 2.5..7.5, so half of the third and eighth values.
        let ten: Vec<f64> = (0..10).map(f64::from).collect();
        assert!((iqm(&ten) - 4.5).abs() < 1e-12);
        assert_eq!(iqm(&[7.0]), 7.0);
        assert!(iqm(&[]).is_nan());
    }
    /// On made-up curves (a point every 20 episodes, windows of 5, margin 0.05): a curve that
    /// rises and holds reaches its level where its window mean comes within the margin; a late
    /// dip does not undo that; one still rising says so; a flat one has reached at once.
    #[test]
    fn the_level_rule_on_made_up_curves() {
        let rule = |c: &[f64]| level_reached(c, 20, 5, 0.05).unwrap();
        // 0.1 .. 1.0 over episodes 20-200, then 1.0 to episode 800: the window ending at 200
        // averages 0.8, at 220 0.88, at 240 0.94, at 260 0.98 (>= 1.0 - 0.05).
        let mut rising: Vec<f64> = (1..=10).map(|i| 0.1 * f64::from(i)).collect();
        rising.extend([1.0; 30]);
        let l = rule(&rising);
        assert_eq!((l.level, l.reached, l.rising), (1.0, 260, false));
        // The same with a dip to 0.8 for three points near the end: the level is 0.97, reached a
        // window earlier, where the earlier rule has the curve never level off.
        let mut dip = rising.clone();
        dip[36..39].copy_from_slice(&[0.8; 3]);
        let l = rule(&dip);
        assert!((l.level - 0.97).abs() < 1e-12, "{}", l.level);
        assert_eq!((l.reached, l.rising), (240, false));
        assert_eq!(plateau_episode(&dip, 20, 5, 0.05), None);
        // Still climbing through the second half: 0.4 over its third quarter, 0.8 over its last.
        let mut climbing = vec![0.0; 20];
        climbing.extend([0.4; 10]);
        climbing.extend([0.8; 10]);
        let l = rule(&climbing);
        assert!(l.rising);
        assert_eq!(l.reached, 640, "the first window averaging 0.55 or more");
        let flat = rule(&[0.5; 20]);
        assert_eq!((flat.reached, flat.rising), (100, false));
        assert_eq!(
            level_reached(&[0.5; 19], 20, 5, 0.05),
            None,
            "shorter than four windows"
        );
    }
}
