//! `cargo xtask tune`: the gains of the `linear-tuned` baseline, picked on the tuning split.
//!
//! Every candidate gain trains `linear-tuned` on the tuning seeds (random streams and
//! evaluation episodes of the tuning split, never the reported ones). A run's score is the mean
//! over its last [`LAST_CHECKPOINTS`] evaluation checkpoints of the metric the experiment's
//! claims compare (the return on optimality, success elsewhere); a candidate's score is the mean
//! over seeds, and the best candidate is the pick (the smaller gain on a tie). The picks go to
//! [`PICK_FILE`], which `reproduce` and `train` read for `linear-tuned` runs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use amcbf_ddpg::{CurvePoint, Method};
use amcbf_envs::Scenario;
use anyhow::Context;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::output::write_atomic;
use crate::study::experiment::{self, Experiment};
use crate::study::metric::Metric;
use crate::study::summary::{LAST_CHECKPOINTS, PLATEAU_PER_100};
use crate::study::train::{train, Checkpointing};

/// Where the picks live, relative to the project root.
pub(crate) const PICK_FILE: &str = "linear-tuned.toml";

/// The gains every class-K function is tried at (the slope bound is added when the scenario has
/// one): each candidate gives all of a system's functions the same gain.
const GAINS: [f64; 5] = [0.3, 1.0, 2.0, 3.0, 5.0];

/// The metric an experiment's claims compare AM-CBF with its baselines on.
pub(crate) fn metric_of(e: Experiment) -> Metric {
    match e {
        Experiment::Optimality => Metric::MeanReturn,
        Experiment::Stability | Experiment::Feasibility => Metric::SuccessRate,
    }
}

/// One experiment's pick, as written to [`PICK_FILE`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Pick {
    /// The picked gains (one per class-K function).
    pub(crate) gains: Vec<f64>,
    /// The metric scored.
    pub(crate) metric: String,
    /// Tuning seeds per candidate (seeds 0..seeds of the tuning split).
    pub(crate) seeds: u64,
    /// The commit the tuning runs were made at.
    pub(crate) commit: String,
    /// The scenario overrides the tuning runs had (`tune --set`), none for the scenario files
    /// as they are.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(crate) overrides: Vec<String>,
    /// Every candidate with its score (mean over seeds) and its runs' scores, in gain order.
    pub(crate) candidates: Vec<Scored>,
}

/// One candidate of a [`Pick`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Scored {
    pub(crate) gains: Vec<f64>,
    /// The mean over seeds (absent when no run has a score).
    pub(crate) score: Option<f64>,
    /// Each tuning seed's score (NaN where the metric is undefined).
    pub(crate) per_seed: Vec<f64>,
}

/// The picks of every tuned experiment, keyed by scenario name.
pub(crate) type Picks = BTreeMap<String, Pick>;

/// The candidates for a scenario: each of [`GAINS`] and the slope bound, for every function.
pub(crate) fn candidates(s: &Scenario) -> Vec<Vec<f64>> {
    let functions = s.class_k.linear_gains.len();
    let mut gains: Vec<f64> = GAINS.to_vec();
    if let Some(bound) = s.class_k.max_slope {
        gains.push(bound);
    }
    gains.sort_by(f64::total_cmp);
    gains.dedup();
    gains.into_iter().map(|g| vec![g; functions]).collect()
}

/// A run's score: the mean of `metric` over the last [`LAST_CHECKPOINTS`] checkpoints of its
/// learning curve; `None` when the curve is empty or the metric is undefined at every one.
pub(crate) fn score(curve: &[CurvePoint], metric: Metric) -> Option<f64> {
    let last = &curve[curve.len().saturating_sub(LAST_CHECKPOINTS)..];
    let xs: Vec<f64> = last.iter().filter_map(|p| metric.of(&p.eval)).collect();
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

/// The index of the best candidate by its mean score (higher is better); the first on a tie, so
/// the smaller gain. `None` when no candidate has a score.
pub(crate) fn best(scores: &[Option<f64>]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, s) in scores.iter().enumerate() {
        if let Some(s) = *s {
            if best.is_none_or(|(_, b)| s > b) {
                best = Some((i, s));
            }
        }
    }
    best.map(|(i, _)| i)
}

fn label(gains: &[f64]) -> String {
    gains
        .iter()
        .map(|g| g.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The `--set` override that gives a scenario its tuned gains.
pub(crate) fn gains_override(gains: &[f64]) -> String {
    let list: Vec<String> = gains.iter().map(|g| format!("{g:?}")).collect();
    format!("class_k.tuned_gains=[{}]", list.join(", "))
}

/// Reads the picks from `file`; an absent file is no pick at all.
pub(crate) fn read_picks(file: &Path) -> anyhow::Result<Picks> {
    match std::fs::read_to_string(file) {
        Ok(text) => toml::from_str(&text).with_context(|| format!("reading {}", file.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Picks::new()),
        Err(e) => Err(e).with_context(|| format!("reading {}", file.display())),
    }
}

/// The override that gives `linear-tuned` runs of scenario `name` the picked gains, from the
/// project's [`PICK_FILE`]; an error names the file and the missing pick.
pub(crate) fn tuned_override(name: &str) -> anyhow::Result<String> {
    let file = crate::workspace::project_root().join(PICK_FILE);
    let picks = read_picks(&file)?;
    let pick = picks.get(name).with_context(|| {
        format!(
            "{}: no pick for scenario '{name}' (linear-tuned needs one: run `cargo xtask tune \
             --only {name}`, or give `--set class_k.tuned_gains=[...]`)",
            file.display()
        )
    })?;
    Ok(gains_override(&pick.gains))
}

/// Trains every run of `runs` (scenario, method, seed, a label for the progress bar) on `jobs`
/// threads, nothing written, and returns each one's learning curve, in order.
pub(crate) fn learning_curves(
    command: &str,
    jobs: usize,
    runs: &[(&Scenario, Method, u64, String)],
) -> anyhow::Result<Vec<Vec<CurvePoint>>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()
        .context("building the job pool")?;
    let bar = ProgressBar::new(runs.len() as u64);
    bar.set_style(crate::output::bar_style(&format!(
        "{command} [{{bar:30}}] {{pos}}/{{len}} runs, {{elapsed}} {{msg}}"
    )));
    let curves: Vec<anyhow::Result<Vec<CurvePoint>>> = pool.install(|| {
        runs.par_iter()
            .map(|(s, method, seed, what)| {
                let f = train(s, *method, *seed, &Checkpointing::default(), &mut |_| {})?;
                bar.inc(1);
                bar.set_message(what.clone());
                Ok(f.output.curve)
            })
            .collect()
    });
    bar.finish_and_clear();
    curves.into_iter().collect()
}

/// The table's sentence on `tune --set` (empty without overrides).
fn overrides_line(overrides: &[String]) -> String {
    if overrides.is_empty() {
        return String::new();
    }
    let list: Vec<String> = overrides.iter().map(|o| format!("`{o}`")).collect();
    format!(
        "Every run with the scenario overrides {} (`--set`). ",
        list.join(", ")
    )
}

/// What `tune` was asked for.
pub(crate) struct Options {
    pub(crate) seeds: u64,
    pub(crate) jobs: usize,
    pub(crate) only: Option<Vec<Experiment>>,
    pub(crate) quick: bool,
    /// Where the runs' table goes.
    pub(crate) out: PathBuf,
    /// Where the picks go (the project's [`PICK_FILE`] by default).
    pub(crate) picks: PathBuf,
    /// Scenario overrides `key=value` for every tuning run (before the tuning split and the
    /// candidate gains, which they cannot change).
    pub(crate) overrides: Vec<String>,
}

/// Runs the sweep and writes the picks (merged into those of experiments not swept) and a table.
pub(crate) fn run(opts: &Options) -> anyhow::Result<()> {
    anyhow::ensure!(opts.seeds > 0, "--seeds must be at least 1");
    // Read first: a bad pick file is refused before hours of runs, not after.
    let mut picks = read_picks(&opts.picks)?;
    let t0 = Instant::now();
    let root = crate::workspace::project_root();
    let commit = crate::workspace::commit(&root);
    let (scenarios, cells) = grid(opts, &root)?;
    let runs: Vec<(&Scenario, Method, u64, String)> = cells
        .iter()
        .map(|&(c, seed)| {
            let (e, gains, s) = &scenarios[c];
            (
                s,
                Method::LinearTuned,
                seed,
                format!("{e} [{}] seed {seed}", label(gains)),
            )
        })
        .collect();
    let curves = learning_curves("tune", opts.jobs, &runs)?;
    let mut md = format!(
        "# Tuning the linear baseline (as generated)\n\nProduced by `cargo xtask tune`: \
         `linear-tuned` at every candidate gain, tuning seeds 0 to {} (the tuning split: its own \
         random streams and evaluation episodes, never the reported ones). A run's score is the \
         mean over its last {LAST_CHECKPOINTS} evaluation checkpoints; a candidate's, the mean \
         over seeds (per seed after it). `plateau`: the episode at which each seed's success \
         curve levelled off for good by the study's plateau rule (its last-5 mean moving by less \
         than {} per 100 episodes against the 5 before, from then on), `-` where it had not by the end of the budget. \
         {}Commit {commit}; wall time {:.0} s on {} jobs.\n\n\
         | experiment | metric | gains | score | per seed | plateau | picked |\n| --- | --- | --- | --- | --- | --- | --- |\n",
        opts.seeds - 1,
        PLATEAU_PER_100,
        overrides_line(&opts.overrides),
        t0.elapsed().as_secs_f64(),
        opts.jobs
    );
    for e in experiment::chosen(opts.only.as_deref()) {
        let (name, pick, rows) = pick(e, opts, &commit, &scenarios, &cells, &curves)?;
        md.push_str(&rows);
        picks.insert(name, pick);
    }
    let header =
        "# The gains of the `linear-tuned` baseline, picked on the tuning split by `cargo \
                  xtask tune`\n# (which rewrites this file; xtask/src/commands/tune.rs gives \
                  the rule). `reproduce` and\n# `train` read it for `linear-tuned` runs.\n\n";
    write_atomic(
        &opts.picks,
        &(header.to_string() + &toml::to_string(&picks)?),
    )?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    write_atomic(&opts.out.join("tune.md"), &md)?;
    println!(
        "tune: {} runs in {:.1} s on {} jobs; picks: {}, table: {}",
        cells.len(),
        t0.elapsed().as_secs_f64(),
        opts.jobs,
        opts.picks.display(),
        opts.out.join("tune.md").display()
    );
    Ok(())
}

/// Every candidate run of the tuning grid: the scenario of each experiment and candidate gains
/// (on the tuning split, after the overrides), and the (candidate, seed) cells.
#[allow(clippy::type_complexity)]
fn grid(
    opts: &Options,
    root: &std::path::Path,
) -> anyhow::Result<(Vec<(Experiment, Vec<f64>, Scenario)>, Vec<(usize, u64)>)> {
    let mut cells = Vec::new();
    let mut scenarios = Vec::new();
    for e in experiment::chosen(opts.only.as_deref()) {
        let path = root.join(e.scenario_file());
        let mut overrides = opts.overrides.clone();
        overrides.push(crate::TUNING_SPLIT.to_string());
        if opts.quick {
            overrides.extend(crate::study::runs::quick_overrides(&path)?);
        }
        let base = Scenario::load_with_overrides(&path, &overrides)
            .map_err(|err| anyhow::anyhow!("{err}"))?;
        for gains in candidates(&base) {
            let mut with = overrides.clone();
            with.push(gains_override(&gains));
            let s = Scenario::load_with_overrides(&path, &with)
                .map_err(|err| anyhow::anyhow!("{err}"))?;
            let c = scenarios.len();
            scenarios.push((e, gains, s));
            for seed in 0..opts.seeds {
                cells.push((c, seed));
            }
        }
    }
    Ok((scenarios, cells))
}

/// Experiment `e`'s pick: each candidate's score (mean over its seeds), the best one, and the
/// table rows; returns the scenario's name, the pick and the rows.
fn pick(
    e: Experiment,
    opts: &Options,
    commit: &str,
    scenarios: &[(Experiment, Vec<f64>, Scenario)],
    cells: &[(usize, u64)],
    curves: &[Vec<CurvePoint>],
) -> anyhow::Result<(String, Pick, String)> {
    let metric = metric_of(e);
    let mine: Vec<usize> = (0..scenarios.len())
        .filter(|&c| scenarios[c].0 == e)
        .collect();
    let per_seed: Vec<Vec<Option<f64>>> = mine
        .iter()
        .map(|&c| {
            cells
                .iter()
                .zip(curves)
                .filter(|((cc, _), _)| *cc == c)
                .map(|(_, curve)| score(curve, metric))
                .collect()
        })
        .collect();
    let plateaus = plateau_cells(&mine, scenarios, cells, curves);
    let means: Vec<Option<f64>> = per_seed
        .iter()
        .map(|xs| {
            let ok: Vec<f64> = xs.iter().flatten().copied().collect();
            (!ok.is_empty()).then(|| ok.iter().sum::<f64>() / ok.len() as f64)
        })
        .collect();
    let Some(b) = best(&means) else {
        anyhow::bail!("tune: no candidate of {e} has a score ({metric} undefined)");
    };
    let mut md = String::new();
    for (i, &c) in mine.iter().enumerate() {
        let seeds: Vec<String> = per_seed[i]
            .iter()
            .map(|x| x.map_or("-".to_string(), |x| format!("{x:.3}")))
            .collect();
        md.push_str(&format!(
            "| {e} | {metric} | {} | {} | {} | {} | {} |\n",
            label(&scenarios[c].1),
            means[i].map_or("-".to_string(), |x| format!("{x:.3}")),
            seeds.join(" "),
            plateaus[i],
            if i == b { "**yes**" } else { "" }
        ));
    }
    let pick = Pick {
        gains: scenarios[mine[b]].1.clone(),
        metric: metric.to_string(),
        seeds: opts.seeds,
        commit: commit.to_string(),
        overrides: opts.overrides.clone(),
        candidates: mine
            .iter()
            .enumerate()
            .map(|(i, &c)| Scored {
                gains: scenarios[c].1.clone(),
                score: means[i],
                per_seed: per_seed[i].iter().map(|x| x.unwrap_or(f64::NAN)).collect(),
            })
            .collect(),
    };
    Ok((scenarios[mine[0]].2.name.clone(), pick, md))
}

/// Each candidate's plateau cell: the episode from which each of its seeds' success curves
/// levelled off for good.
fn plateau_cells(
    mine: &[usize],
    scenarios: &[(Experiment, Vec<f64>, Scenario)],
    cells: &[(usize, u64)],
    curves: &[Vec<CurvePoint>],
) -> Vec<String> {
    mine.iter()
        .map(|&c| {
            let at: Vec<Option<usize>> = cells
                .iter()
                .zip(curves)
                .filter(|((cc, _), _)| *cc == c)
                .map(|(_, curve)| {
                    let success: Vec<f64> = curve.iter().map(|p| p.eval.success_rate).collect();
                    crate::study::summary::plateau_from(
                        &success,
                        scenarios[c].2.training.eval_every,
                    )
                })
                .collect();
            crate::study::summary::plateau_cell(&at)
        })
        .collect()
}

/// The arguments of `tune`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Tuning seeds per candidate (seeds 0..N of the tuning split).
    #[arg(long, default_value_t = 3)]
    pub(crate) seeds: u64,
    /// Only these experiments (comma-separated); the others keep their picks.
    #[arg(long, value_delimiter = ',', value_enum)]
    pub(crate) only: Option<Vec<crate::study::experiment::Experiment>>,
    /// Parallel runs (default: all cores).
    #[arg(long)]
    pub(crate) jobs: Option<usize>,
    /// Tiny budgets (a smoke test of the command; its picks mean nothing).
    #[arg(long)]
    pub(crate) quick: bool,
    /// Folder of the table of every candidate's scores.
    #[arg(long, default_value = "results/tune")]
    pub(crate) out: PathBuf,
    /// The pick file to write, merged with the picks it holds (default: the project's
    /// `linear-tuned.toml`).
    #[arg(long)]
    pub(crate) picks: Option<PathBuf>,
    /// Scenario override `key=value` for every tuning run (repeatable), validated like the
    /// file, e.g. `--set training.products=f32`; recorded with the picks. The tuning split
    /// and the candidate gains come after it.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
}

/// The `tune` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    run(&Options {
        seeds: args.seeds,
        jobs: crate::jobs_or_cores(args.jobs),
        only: args.only,
        quick: args.quick,
        out: args.out,
        picks: args
            .picks
            .unwrap_or_else(|| crate::workspace::project_root().join(PICK_FILE)),
        overrides: args.set,
    })?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use amcbf_envs::EvalMetrics;

    fn point(episode: usize, success: f64, path: Option<f64>) -> CurvePoint {
        CurvePoint {
            episode,
            eval: EvalMetrics {
                success_rate: success,
                collision_rate: 0.0,
                out_of_arena_rate: 0.0,
                stuck_rate: 0.0,
                trapped_rate: 0.0,
                stalled_rate: 0.0,
                timeout_rate: 0.0,
                infeasible_rate: 0.0,
                infeasible_steps: 0.0,
                mean_return: -success,
                path_length: path,
                time_to_goal: None,
                min_barrier: 0.0,
                final_distance: 0.0,
            },
            episodes: 100,
        }
    }

    /// The score is the mean of the last five checkpoints, of fewer when the curve is shorter,
    /// and of those where the metric is defined.
    #[test]
    fn a_run_scores_the_mean_of_its_last_five_checkpoints() {
        let curve: Vec<CurvePoint> = [0.0, 0.9, 0.2, 0.4, 0.6, 0.8, 1.0]
            .iter()
            .enumerate()
            .map(|(i, &s)| point(20 * i, s, None))
            .collect();
        let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
        let got = score(&curve, Metric::SuccessRate).unwrap();
        assert!(
            (got - mean(&[0.2, 0.4, 0.6, 0.8, 1.0])).abs() < 1e-15,
            "{got}"
        );
        let got = score(&curve[..2], Metric::SuccessRate).unwrap();
        assert!((got - 0.45).abs() < 1e-15, "{got}");
        assert_eq!(score(&[], Metric::SuccessRate), None);
        assert_eq!(score(&curve, Metric::PathLength), None);
        let mixed = [
            point(0, 0.0, Some(3.0)),
            point(20, 0.0, None),
            point(40, 0.0, Some(5.0)),
        ];
        assert_eq!(score(&mixed, Metric::PathLength), Some(4.0));
    }

    /// The best mean wins; a tie goes to the first candidate (the smaller gain); candidates
    /// without a score are passed over.
    #[test]
    fn the_pick_is_the_best_mean_and_a_tie_goes_to_the_smaller_gain() {
        assert_eq!(best(&[Some(0.2), Some(0.7), Some(0.5)]), Some(1));
        assert_eq!(best(&[Some(0.7), Some(0.7)]), Some(0));
        assert_eq!(best(&[None, Some(-3.0), Some(-4.0)]), Some(1));
        assert_eq!(best(&[None, None]), None);
    }

    /// Every committed scenario's candidates: the sweep's gains and the slope bound, sorted,
    /// once each, one gain for every class-K function of the system.
    #[test]
    fn candidates_hold_the_sweep_and_the_slope_bound_for_every_function() {
        let root = crate::workspace::project_root();
        for e in Experiment::ALL {
            let s = Scenario::load(&root.join(e.scenario_file())).unwrap();
            let c = candidates(&s);
            let firsts: Vec<f64> = c.iter().map(|g| g[0]).collect();
            let mut want: Vec<f64> = GAINS.to_vec();
            want.extend(s.class_k.max_slope);
            want.sort_by(f64::total_cmp);
            want.dedup();
            assert_eq!(firsts, want, "{e}");
            for g in &c {
                assert_eq!(g.len(), s.class_k.linear_gains.len(), "{e}");
                assert!(g.iter().all(|x| *x == g[0]), "{e}");
                // Each candidate is a valid override of the scenario.
                let over = gains_override(g);
                let t =
                    Scenario::load_with_overrides(&root.join(e.scenario_file()), &[over]).unwrap();
                assert_eq!(t.class_k.tuned_gains.as_deref(), Some(&g[..]), "{e}");
            }
        }
    }

    /// The committed pick file has a pick for every experiment, among its candidates, and it is
    /// the best of its recorded scores; a bad file is refused naming the file and the field.
    #[test]
    fn the_committed_picks_are_the_best_of_their_candidates_and_bad_files_are_named() {
        let root = crate::workspace::project_root();
        let picks = read_picks(&root.join(PICK_FILE)).unwrap();
        for e in Experiment::ALL {
            let s = Scenario::load(&root.join(e.scenario_file())).unwrap();
            let pick = &picks[&s.name];
            assert_eq!(pick.metric, metric_of(e).to_string(), "{e}");
            let scores: Vec<Option<f64>> = pick.candidates.iter().map(|c| c.score).collect();
            let b = best(&scores).unwrap();
            assert_eq!(pick.candidates[b].gains, pick.gains, "{e}");
            let tried: Vec<Vec<f64>> = pick.candidates.iter().map(|c| c.gains.clone()).collect();
            assert_eq!(
                tried,
                candidates(&s),
                "{e}: the candidates of today's scenario"
            );
            assert_eq!(
                tuned_override(&s.name).unwrap(),
                gains_override(&pick.gains)
            );
        }
        let dir = std::env::temp_dir().join(format!("amcbf-tune-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("picks.toml");
        std::fs::write(&bad, "[optimality]\ngains = [1.0]\nmetric = 3\n").unwrap();
        let err = format!("{:#}", read_picks(&bad).unwrap_err());
        assert!(
            err.contains("picks.toml") && err.contains("metric"),
            "{err}"
        );
        assert!(read_picks(&dir.join("absent.toml")).unwrap().is_empty());
        let err = tuned_override("no-such-scenario").unwrap_err().to_string();
        assert!(
            err.contains(PICK_FILE) && err.contains("no-such-scenario"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
