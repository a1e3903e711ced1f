//! `cargo xtask seeds`: each experiment's number of seeds, chosen by a power rule on a tuning
//! pilot before the reported run.
//!
//! The pilot is a study on the tuning split (`reproduce --tuning --seeds N --out DIR`: random
//! streams and evaluation episodes of its own, never the reported ones). Each primary claim of
//! `claims.toml` gives its per-seed differences there. For a candidate count `n`, `draws`
//! resamples of `n` differences (with replacement, from the pilot's) are each tested as the
//! study will test them: the exact sign-flip test in the claim's direction, in the opposite one
//! and, with a margin, for equivalence, each at the Bonferroni level `alpha / K` over the `K`
//! tests of the primary family (Holm rejects at least what Bonferroni does, so this is a
//! conservative bound on the study's power). The claim's power at `n` is the share of resamples
//! that some test decides (`holds`, `worse` or `equivalent`); its count is the smallest `n` with
//! power at least `power`, up to `cap`. An exact test on `n` seeds cannot give a p below `2^-n`,
//! so no count below `log2(K / alpha)` decides anything, and the scan starts there.
//!
//! An experiment's count is the largest count of its claims that the cap decides; claims the cap
//! cannot decide are listed with their power, since more seeds would not be expected to decide
//! them either. `--write` puts each count into its scenario as `evaluation.seeds`, with a
//! comment that says where it came from.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::output::write_atomic;
use crate::study::claims::Claim;
use crate::study::declared::{Declaration, Family, Test};
use crate::study::exact::{equivalence, sign_flip};
use crate::study::experiment::Experiment;
use crate::study::Study;

/// What `seeds` was asked for.
#[derive(clap::Args)]
pub(crate) struct Options {
    /// The pilot: a study on the tuning split (`reproduce --tuning --seeds N --out DIR`).
    #[arg(long, default_value = "results/pilot")]
    pub(crate) from: PathBuf,
    /// The most seeds an experiment may be given.
    #[arg(long, default_value_t = 30)]
    pub(crate) cap: u64,
    /// The power a claim's count must reach.
    #[arg(long, default_value_t = 0.8)]
    pub(crate) power: f64,
    /// Resamples per claim and count.
    #[arg(long, default_value_t = 400)]
    pub(crate) draws: usize,
    /// Write each experiment's count into its scenario (`evaluation.seeds`, with a comment).
    #[arg(long)]
    pub(crate) write: bool,
    /// Folder of the table.
    #[arg(long, default_value = "results/seeds")]
    pub(crate) out: PathBuf,
}

/// One primary claim's power curve.
#[derive(Clone, Debug, Serialize)]
struct ClaimPower {
    id: String,
    /// The pilot's per-seed values (`per_seed` of the claim on the pilot).
    pilot: Vec<f64>,
    /// Their mean.
    pilot_effect: Option<f64>,
    /// The smallest count with the asked power, up to the cap; `None`: the cap does not decide
    /// the claim.
    needed: Option<u64>,
    /// `(n, power)` for every count scanned.
    curve: Vec<(u64, f64)>,
}

/// One experiment's pick.
#[derive(Clone, Debug, Serialize)]
struct Pick {
    experiment: String,
    seeds: u64,
    claims: Vec<ClaimPower>,
}

/// The number of tests in the primary family of `declaration`: two one-sided tests a claim,
/// and an equivalence test where it has a margin.
fn family_size(declaration: &Declaration) -> usize {
    declaration
        .claims
        .iter()
        .filter(|c| c.family == Family::Primary)
        .map(|c| match &c.test {
            Test::Paired { margin, .. } => 2 + usize::from(margin.is_some()),
            Test::Level { .. } => 2,
            Test::Shape { .. } => 0,
        })
        .sum()
}

/// The smallest `n` whose exact sign-flip test can reach a p below `level`: `2^-n < level`.
fn smallest_deciding(level: f64) -> u64 {
    let mut n = 1;
    while 0.5_f64.powi(n as i32) >= level {
        n += 1;
    }
    n
}

/// Whether a resample `x` (already shifted by the claim's threshold) is decided at `level`.
fn decided(x: &[f64], c: &Claim, level: f64) -> bool {
    let Some(direction) = c.direction else {
        return false;
    };
    sign_flip(x, direction).p < level
        || sign_flip(x, direction.opposite()).p < level
        || c.margin.is_some_and(|m| equivalence(x, m).p < level)
}

/// The power of claim `c` at `n` seeds: the share of `draws` resamples of its pilot values
/// decided at `level`. Each resample's generator is seeded from the claim, `n` and the draw.
fn power_at(c: &Claim, n: u64, draws: usize, level: f64) -> f64 {
    let shifted: Vec<f64> = c.per_seed.iter().map(|v| v - c.threshold).collect();
    if shifted.is_empty() {
        return 0.0;
    }
    let seed = u64::from_str_radix(&amcbf_nets::Fnv1a::of(c.id.as_bytes()), 16).unwrap_or(0);
    let hits = (0..draws)
        .into_par_iter()
        .filter(|&k| {
            let mut rng = StdRng::seed_from_u64(seed ^ (n << 32) ^ k as u64);
            let x: Vec<f64> = (0..n)
                .map(|_| shifted[rng.random_range(0..shifted.len())])
                .collect();
            decided(&x, c, level)
        })
        .count();
    hits as f64 / draws as f64
}

/// The power curve of one claim, from `start` seeds up to the first count with `target` power or
/// the cap.
fn scan(c: &Claim, start: u64, opts: &Options, level: f64) -> ClaimPower {
    let mut curve = Vec::new();
    let mut needed = None;
    for n in start..=opts.cap.max(start) {
        let p = power_at(c, n, opts.draws, level);
        curve.push((n, p));
        if p >= opts.power {
            needed = Some(n);
            break;
        }
    }
    ClaimPower {
        id: c.id.clone(),
        pilot: c.per_seed.clone(),
        pilot_effect: c.effect,
        needed,
        curve,
    }
}

/// Runs the power rule and writes `seeds.md` and `seeds.json` (and, with `write`, the counts into
/// the scenarios).
pub(crate) fn run(opts: &Options) -> anyhow::Result<()> {
    if !(opts.power > 0.0 && opts.power < 1.0) {
        bail!("--power must be in (0, 1), got {}", opts.power);
    }
    if opts.draws == 0 {
        bail!("--draws must be at least 1");
    }
    let records = crate::study::collect(std::slice::from_ref(&opts.from))?;
    let study =
        Study::new(records).with_context(|| format!("the pilot in {}", opts.from.display()))?;
    for (e, s) in &study.scenarios {
        if s.evaluation.split != amcbf_envs::EvalSplit::Tuning {
            bail!(
                "{}: {e} was evaluated on the reported episodes; the power rule takes a tuning pilot (`cargo xtask reproduce --tuning --seeds N --out DIR`)",
                opts.from.display()
            );
        }
    }
    let declaration = crate::study::declared::project()?;
    let summary = study.summary(&declaration)?;
    let k = family_size(&declaration);
    let alpha = declaration.source.alpha;
    let level = alpha / k as f64;
    let start = smallest_deciding(level);
    if opts.cap < start {
        bail!(
            "--cap {}: below {start} seeds no claim can be decided at alpha {alpha} over {k} tests",
            opts.cap
        );
    }
    let mut picks = Vec::new();
    for e in &study.experiments {
        let claims: Vec<ClaimPower> = summary.experiments[e]
            .claims
            .iter()
            .filter(|c| c.family == Family::Primary)
            .map(|c| scan(c, start, opts, level))
            .collect();
        let seeds = claims
            .iter()
            .filter_map(|c| c.needed)
            .max()
            .unwrap_or(start);
        picks.push(Pick {
            experiment: e.clone(),
            seeds,
            claims,
        });
    }
    let pilot_seeds = study.seeds_label();
    let md = table(&picks, opts, k, alpha, start, &pilot_seeds);
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    write_atomic(&opts.out.join("seeds.md"), &md)?;
    write_atomic(
        &opts.out.join("seeds.json"),
        &serde_json::to_string_pretty(&serde_json::json!({
            "alpha": alpha,
            "family_tests": k,
            "level": level,
            "power": opts.power,
            "cap": opts.cap,
            "draws": opts.draws,
            "pilot": opts.from.display().to_string(),
            "pilot_seeds": pilot_seeds,
            "claims_file_hash": declaration.source.file_hash,
            "picks": picks,
        }))?,
    )?;
    print!("{md}");
    if opts.write {
        write_picks(&picks, opts, alpha, k, &pilot_seeds)?;
    }
    Ok(())
}

/// Writes each pick into its scenario file's `evaluation.seeds`, with a comment that says where
/// it came from.
fn write_picks(
    picks: &[Pick],
    opts: &Options,
    alpha: f64,
    k: usize,
    pilot_seeds: &str,
) -> anyhow::Result<()> {
    let root = crate::workspace::project_root();
    let table = opts.out.join("seeds.md");
    for p in picks {
        let Some(x) = Experiment::of_name(&p.experiment) else {
            continue;
        };
        let path = root.join(x.scenario_file());
        let comment = format!(
            "# Seeds of the study: `cargo xtask seeds`: the most any primary claim needs for\n\
             # {:.0} % power at alpha {alpha} / {k} tests, resampling a tuning pilot of {pilot_seeds},\n\
             # cap {}; the table is {}.",
            opts.power * 100.0,
            opts.cap,
            table.display()
        );
        write_seeds(&path, p.seeds, &comment)?;
        println!(
            "wrote evaluation.seeds = {} into {}",
            p.seeds,
            path.display()
        );
    }
    Ok(())
}

/// The markdown table of the picks.
fn table(picks: &[Pick], opts: &Options, k: usize, alpha: f64, start: u64, pilot: &str) -> String {
    let mut md = format!(
        "# Seeds by the power rule\n\n\
         Pilot: {} ({pilot}, tuning split). Each primary claim's per-seed values resampled \
         {} times at each count; a resample is decided when a test reaches alpha / K = {alpha} / {k} \
         = {:.2e} (Bonferroni, a conservative bound on Holm); power = the share decided. Counts \
         start at {start}, the fewest seeds whose exact test can reach that level; the cap is {}.\n\n\
         | experiment | claim | pilot values | pilot effect | power at the pick | needed for {:.0} % |\n\
         | --- | --- | --- | --- | --- | --- |\n",
        opts.from.display(),
        opts.draws,
        alpha / k as f64,
        opts.cap,
        opts.power * 100.0
    );
    for p in picks {
        for c in &p.claims {
            let at_pick = c
                .curve
                .iter()
                .find(|(n, _)| *n == p.seeds)
                .or(c.curve.last())
                .map_or("n/a".to_string(), |(n, pw)| format!("{pw:.2} at {n}"));
            let values: Vec<String> = c.pilot.iter().map(|v| format!("{v:+.3}")).collect();
            md.push_str(&format!(
                "| {} | `{}` | {} | {} | {at_pick} | {} |\n",
                p.experiment,
                c.id,
                values.join(", "),
                c.pilot_effect
                    .map_or("n/a".to_string(), |v| format!("{v:+.3}")),
                c.needed.map_or(
                    format!(
                        "not decided at the cap ({:.2} at {})",
                        c.curve.last().map_or(0.0, |x| x.1),
                        opts.cap
                    ),
                    |n| n.to_string()
                ),
            ));
        }
    }
    md.push_str("\n| experiment | seeds |\n| --- | --- |\n");
    for p in picks {
        md.push_str(&format!("| {} | {} |\n", p.experiment, p.seeds));
    }
    md
}

/// Sets `evaluation.seeds = seeds` in the scenario file at `path`, with `comment` above it,
/// replacing an earlier pick (its comment included); the file must still load afterwards, or it
/// is left as it was.
fn write_seeds(path: &Path, seeds: u64, comment: &str) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines: Vec<&str> = text.lines().collect();
    let Some(header) = lines.iter().position(|l| l.trim() == "[evaluation]") else {
        bail!("{}: no [evaluation] section", path.display());
    };
    // Drop an earlier pick: its comment block and its key.
    let end = lines[header + 1..]
        .iter()
        .position(|l| l.trim_start().starts_with('['))
        .map_or(lines.len(), |i| header + 1 + i);
    let mut i = header + 1;
    while i < end.min(lines.len()) {
        if lines[i].starts_with("# Seeds of the study:") {
            let mut j = i + 1;
            while j < lines.len() && lines[j].starts_with("# ") && !lines[j].starts_with("# Seeds")
            {
                j += 1;
            }
            lines.drain(i..j);
            continue;
        }
        if lines[i].trim_start().starts_with("seeds =")
            || lines[i].trim_start().starts_with("seeds=")
        {
            lines.remove(i);
            continue;
        }
        i += 1;
    }
    let key = format!("seeds = {seeds}");
    let mut new: Vec<&str> = lines[..=header].to_vec();
    new.extend(comment.lines());
    new.push(&key);
    new.extend(&lines[header + 1..]);
    let out = format!("{}\n", new.join("\n"));
    let parsed = amcbf_envs::Scenario::parse(&out, path).map_err(|e| anyhow::anyhow!("{e}"))?;
    if parsed.evaluation.seeds != Some(seeds) {
        bail!("{}: evaluation.seeds did not take", path.display());
    }
    write_atomic(path, &out)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_count_below_ten_decides_at_alpha_over_39_tests() {
        // 2^-10 = 0.00098 < 0.05 / 39 = 0.00128 <= 2^-9.
        assert_eq!(smallest_deciding(0.05 / 39.0), 10);
        assert_eq!(smallest_deciding(0.05), 5);
    }

    #[test]
    fn a_pick_is_written_once_and_replaced_by_the_next() {
        let root = crate::workspace::project_root();
        let dir = std::env::temp_dir().join(format!("amcbf-seeds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("stability.toml");
        std::fs::copy(root.join("scenarios/stability.toml"), &path).unwrap();
        write_seeds(&path, 17, "# Seeds of the study: pick-one\n# pick.").unwrap();
        write_seeds(&path, 23, "# Seeds of the study: pick-two\n# pick.").unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.matches("seeds = ").count(), 1, "{text}");
        assert_eq!(text.matches("# Seeds of the study").count(), 1);
        assert!(text.contains("pick-two") && !text.contains("pick-one"));
        let s = amcbf_envs::Scenario::load(&path).unwrap();
        assert_eq!(s.evaluation.seeds, Some(23));
        // Everything else is the file as it was.
        let mut original =
            amcbf_envs::Scenario::load(&root.join("scenarios/stability.toml")).unwrap();
        original.evaluation.seeds = Some(23);
        assert_eq!(s, original);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
