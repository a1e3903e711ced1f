//! `cargo xtask budgets`: each experiment's training budget from the study's level rule,
//! measured on tuning seeds.
//!
//! The learners a budget must serve ([`METHODS`]) train on the tuning split (random streams
//! and evaluation episodes of their own, never the reported ones) at a long budget
//! (`--episodes`, by default twice the scenario's). Each run's curve of the metric its
//! experiment's claims compare (the return on optimality, success elsewhere:
//! [`crate::commands::tune::metric_of`]) gives the episode at which it first reached the level it
//! holds over its second half, within the claims' margin ([`crate::study::stats::level_reached`]).
//! The suggested budget is the smallest multiple of 100 at or above the latest of those
//! episodes ([`suggested`]); runs still rising through their second half are counted beside it,
//! since their level is an underestimate. Beside it the table keeps the earlier plateau rule
//! (the episode from which the success curve stayed levelled off,
//! [`crate::study::stats::plateau_episode`]), which a single late dip of a learned policy undoes.
//! The table goes to `budgets.md` and `budgets.json` (with every run's curves, so that
//! `--curves` can derive it again); the scenario files are not rewritten (their
//! `training.episodes` comments cite the measurement).

use std::path::PathBuf;
use std::time::Instant;

use amcbf_ddpg::{CurvePoint, Method};
use amcbf_envs::Scenario;
use anyhow::Context;
use serde_json::json;

use crate::output::write_atomic;
use crate::study::declared::{Family, Test};
use crate::study::experiment::{self, Experiment};
use crate::study::metric::Metric;
use crate::study::stats::{level_reached, Level};
use crate::study::summary::{
    last_checkpoints_mean, plateau_cell, plateau_from, LAST_CHECKPOINTS, PLATEAU_PER_100,
};

/// The learners whose curves decide a budget: AM-CBF and the two strongest baselines.
pub(crate) const METHODS: [Method; 3] = [Method::Amcbf, Method::LinearTuned, Method::Shielded];

/// What `budgets` was asked for.
pub(crate) struct Options {
    pub(crate) seeds: u64,
    pub(crate) jobs: usize,
    pub(crate) only: Option<Vec<Experiment>>,
    pub(crate) quick: bool,
    /// Episodes every run trains (default: twice each scenario's budget).
    pub(crate) episodes: Option<usize>,
    pub(crate) out: PathBuf,
}

/// The budget the episodes at which the runs reached their levels call for: the smallest
/// multiple of 100 at or above the latest one; `None` without any.
pub(crate) fn suggested(reached: &[Option<usize>]) -> Option<usize> {
    reached
        .iter()
        .flatten()
        .max()
        .map(|&p| p.div_ceil(100) * 100)
}

/// The margin of "no practical difference" that experiment `e`'s primary claims declare on the
/// metric it compares (claims.toml): how close to its level a run must come.
fn margin_of(e: Experiment) -> anyhow::Result<f64> {
    let metric = crate::commands::tune::metric_of(e);
    let declared = crate::study::declared::project()?;
    declared
        .claims
        .iter()
        .filter(|c| c.experiment == e && c.family == Family::Primary)
        .find_map(|c| match &c.test {
            Test::Paired {
                metric: m, margin, ..
            } if m.as_slice() == [metric] => *margin,
            _ => None,
        })
        .with_context(|| {
            format!(
                "claims.toml: no primary claim of {e} on {} declares a margin, which the level rule needs",
                metric.name()
            )
        })
}

fn load(path: &std::path::Path, overrides: &[String]) -> anyhow::Result<Scenario> {
    Scenario::load_with_overrides(path, overrides).map_err(|e| anyhow::anyhow!("{e}"))
}

/// One tuning run's success curve.
struct Measured {
    experiment: Experiment,
    method: Method,
    seed: u64,
    /// Episodes it trained.
    episodes: usize,
    eval_every: usize,
    success: Vec<f64>,
    /// The curve of the metric the experiment's claims compare ([`crate::commands::tune::metric_of`]).
    values: Vec<f64>,
}

impl Measured {
    /// The run of `method` and `seed` on `experiment`, from its scenario and learning curve.
    fn new(
        experiment: Experiment,
        method: Method,
        seed: u64,
        s: &Scenario,
        curve: &[CurvePoint],
    ) -> anyhow::Result<Self> {
        let metric = crate::commands::tune::metric_of(experiment);
        let values = curve
            .iter()
            .map(|p| metric.of(&p.eval))
            .collect::<Option<Vec<f64>>>()
            .with_context(|| {
                format!(
                    "{experiment} {} seed {seed}: a checkpoint without {}",
                    method.name(),
                    metric.name()
                )
            })?;
        Ok(Self {
            experiment,
            method,
            seed,
            episodes: s.training.episodes,
            eval_every: s.training.eval_every,
            success: curve.iter().map(|p| p.eval.success_rate).collect(),
            values,
        })
    }

    /// The episode from which its success curve stayed levelled off (the earlier rule).
    fn plateau(&self) -> Option<usize> {
        plateau_from(&self.success, self.eval_every)
    }

    /// Where its metric's curve reached the level of its second half, within `margin`.
    fn level(&self, margin: f64) -> Option<Level> {
        level_reached(&self.values, self.eval_every, LAST_CHECKPOINTS, margin)
    }
}

/// Trains every learner of [`METHODS`] on the tuning seeds of each chosen experiment.
fn train_all(opts: &Options, root: &std::path::Path) -> anyhow::Result<Vec<Measured>> {
    let mut plans: Vec<(Experiment, Scenario)> = Vec::new();
    for e in experiment::chosen(opts.only.as_deref()) {
        let path = root.join(e.scenario_file());
        let name = load(&path, &[])?.name;
        let mut overrides = vec![
            crate::TUNING_SPLIT.to_string(),
            crate::commands::tune::tuned_override(&name)?,
        ];
        if opts.quick {
            overrides.extend(crate::study::runs::quick_overrides(&path)?);
        }
        let base = load(&path, &overrides)?;
        let episodes = opts.episodes.unwrap_or(2 * base.training.episodes);
        overrides.push(format!("training.episodes={episodes}"));
        // The plateau rule reads every checkpoint of the curve: all evaluate every episode.
        if base.evaluation.curve_episodes.is_some() {
            overrides.push(format!(
                "evaluation.curve_episodes={}",
                base.evaluation.episodes
            ));
        }
        plans.push((e, load(&path, &overrides)?));
    }
    let runs: Vec<(&Scenario, Method, u64, String)> = plans
        .iter()
        .flat_map(|(e, s)| {
            METHODS.into_iter().flat_map(move |m| {
                (0..opts.seeds)
                    .map(move |seed| (s, m, seed, format!("{e} {} seed {seed}", m.name())))
            })
        })
        .collect();
    let curves = crate::commands::tune::learning_curves("budgets", opts.jobs, &runs)?;
    runs.iter()
        .zip(curves)
        .map(|((s, method, seed, _), curve)| {
            let e = Experiment::of_name(&s.name).expect("a committed experiment");
            Measured::new(e, *method, *seed, s, &curve)
        })
        .collect()
}

/// The runs' curves as an earlier `budgets.json` keeps them (`--curves`), for the experiments
/// chosen.
fn read_curves(opts: &Options, files: &[PathBuf]) -> anyhow::Result<Vec<Measured>> {
    #[derive(serde::Deserialize)]
    struct Row {
        experiment: String,
        method: Option<String>,
        #[serde(default)]
        seeds: Vec<u64>,
        #[serde(default)]
        episodes: Vec<usize>,
        eval_every: Option<usize>,
        #[serde(default)]
        success: Vec<Vec<f64>>,
        metric: Option<String>,
        #[serde(default)]
        values: Vec<Vec<f64>>,
    }
    #[derive(serde::Deserialize)]
    struct File {
        rows: Vec<Row>,
    }
    let mut out = Vec::new();
    for file in files {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let doc: File =
            serde_json::from_str(&text).with_context(|| format!("reading {}", file.display()))?;
        for (i, row) in doc.rows.into_iter().enumerate() {
            let at = format!("{}: rows[{i}]", file.display());
            let Some(method) = row.method else {
                continue; // an experiment's summary row
            };
            let e = Experiment::of_name(&row.experiment)
                .with_context(|| format!("{at}: unknown experiment '{}'", row.experiment))?;
            if !experiment::chosen(opts.only.as_deref()).contains(&e) {
                continue;
            }
            let method = Method::parse(&method)
                .with_context(|| format!("{at}: unknown method '{method}'"))?;
            let eval_every = row.eval_every.with_context(|| {
                format!("{at}: no eval_every (a budgets.json without curves; run budgets again)")
            })?;
            let metric = crate::commands::tune::metric_of(e);
            let values = match row.metric.as_deref().map(Metric::parse) {
                _ if metric == Metric::SuccessRate => row.success.clone(),
                Some(Some(m)) if m == metric && !row.values.is_empty() => row.values,
                _ => anyhow::bail!(
                    "{at}: no {} curves for {e} (this budgets.json keeps success only; run budgets again)",
                    metric.name()
                ),
            };
            let n = row.seeds.len();
            anyhow::ensure!(
                row.episodes.len() == n && row.success.len() == n && values.len() == n,
                "{at}: seeds, episodes, success and values differ in length"
            );
            for (k, seed) in row.seeds.into_iter().enumerate() {
                out.push(Measured {
                    experiment: e,
                    method,
                    seed,
                    episodes: row.episodes[k],
                    eval_every,
                    success: row.success[k].clone(),
                    values: values[k].clone(),
                });
            }
        }
    }
    anyhow::ensure!(
        !out.is_empty(),
        "budgets --curves: no run of the experiments chosen"
    );
    Ok(out)
}

/// The tuning runs of [`METHODS`] in the run folders under `from` (as `train --tuning` or
/// `reproduce --tuning` wrote them); a run on the reported split is refused by its folder.
fn read_all(opts: &Options, from: &[PathBuf]) -> anyhow::Result<Vec<Measured>> {
    let mut out = Vec::new();
    for r in crate::study::collect(from)? {
        let m = &r.manifest;
        if !METHODS.contains(&m.method) {
            continue;
        }
        let Some(e) = Experiment::of_name(&m.experiment) else {
            continue;
        };
        if !experiment::chosen(opts.only.as_deref()).contains(&e) {
            continue;
        }
        anyhow::ensure!(
            m.scenario.evaluation.split == amcbf_envs::EvalSplit::Tuning,
            "{}: not a tuning run (budgets are measured on the tuning split only)",
            r.dir.display()
        );
        out.push(Measured::new(
            e,
            m.method,
            m.seed,
            &m.scenario,
            &r.result().curve,
        )?);
    }
    anyhow::ensure!(
        !out.is_empty(),
        "budgets --from: no tuning run of {} found",
        { METHODS.map(|m| m.name()).join(", ") }
    );
    out.sort_by_key(|r| {
        (
            r.experiment,
            METHODS.iter().position(|m| *m == r.method),
            r.seed,
        )
    });
    Ok(out)
}

/// Where `budgets` takes its runs from.
pub(crate) enum Source<'a> {
    /// It trains them.
    Train,
    /// The tuning run folders under these (`--from`).
    Runs(&'a [PathBuf]),
    /// The curves of earlier `budgets.json` files (`--curves`).
    Curves(&'a [PathBuf]),
}

/// Measures (or reads) the runs and writes the table.
pub(crate) fn run(opts: &Options, source: Source<'_>) -> anyhow::Result<()> {
    anyhow::ensure!(opts.seeds > 0, "--seeds must be at least 1");
    if let Some(n) = opts.episodes {
        anyhow::ensure!(n > 0, "--episodes must be at least 1");
    }
    let t0 = Instant::now();
    let root = crate::workspace::project_root();
    let commit = crate::workspace::commit(&root);
    let listed = |paths: &[PathBuf]| {
        paths
            .iter()
            .map(|d| format!("`{}`", d.display()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let trains = matches!(source, Source::Train);
    let (runs, source) = match source {
        Source::Train => (
            train_all(opts, &root)?,
            format!(
                "tuning seeds 0 to {}, trained by this command",
                opts.seeds - 1
            ),
        ),
        Source::Runs(dirs) => (
            read_all(opts, dirs)?,
            format!("the tuning runs in {}", listed(dirs)),
        ),
        Source::Curves(files) => (
            read_curves(opts, files)?,
            format!("the tuning runs' curves in {}", listed(files)),
        ),
    };
    // Only a command that trained its runs has a wall time worth giving.
    let wall = if trains {
        format!("; wall time {:.0} s", t0.elapsed().as_secs_f64())
    } else {
        String::new()
    };
    let mut md = format!(
        "# Training budgets from the level rule (as generated)\n\nProduced by `cargo xtask \
         budgets`: {} on {source} (the tuning split: random streams and evaluation episodes of \
         their own), each at a long budget. Each run's curve of the metric its experiment's \
         claims compare (the return on optimality, success elsewhere) has a `level`, its mean \
         over the second half of the run; `reached at`: the first episode at which the mean of \
         its last {LAST_CHECKPOINTS} checkpoints came within the claims' margin of that level; \
         `rising`: the runs whose last quarter is above their third by more than the margin \
         (their level is an underestimate). The suggested budget is the smallest multiple of \
         100 at or above the latest `reached at` of the experiment's runs. `plateau from`, the \
         earlier rule, beside it: the episode from which the success curve stayed levelled off \
         (the mean of its last {LAST_CHECKPOINTS} checkpoints moving by less than \
         {PLATEAU_PER_100} per 100 episodes against the {LAST_CHECKPOINTS} before), `-` where it \
         never did; one late dip of a learned policy undoes it. `scenario budget`: the committed \
         file's `training.episodes`. Commit {commit}{wall}.\n\n\
         | experiment | trained | method | seeds | metric (margin) | level | reached at | rising | plateau from | last-5 success | scenario budget | suggested |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
        METHODS.map(|m| format!("`{}`", m.name())).join(", "),
    );
    let mut table = Vec::new();
    for e in Experiment::ALL {
        experiment_rows(e, &runs, &root, &mut md, &mut table)?;
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    write_atomic(&opts.out.join("budgets.md"), &md)?;
    let doc = json!({ "commit": commit, "quick": opts.quick, "rows": table });
    write_atomic(
        &opts.out.join("budgets.json"),
        &(serde_json::to_string_pretty(&doc)? + "\n"),
    )?;
    println!(
        "budgets: {} runs in {:.1} s; table: {}",
        runs.len(),
        t0.elapsed().as_secs_f64(),
        opts.out.join("budgets.md").display()
    );
    Ok(())
}

/// Experiment `e`'s rows of the table and of its JSON: per method the levels, the episodes
/// they were reached at, the earlier rule's plateaus and the last checkpoints of its runs, and
/// the budget the latest reached level suggests.
fn experiment_rows(
    e: Experiment,
    runs: &[Measured],
    root: &std::path::Path,
    md: &mut String,
    table: &mut Vec<serde_json::Value>,
) -> anyhow::Result<()> {
    let mine: Vec<&Measured> = runs.iter().filter(|r| r.experiment == e).collect();
    if mine.is_empty() {
        return Ok(());
    }
    let metric = crate::commands::tune::metric_of(e);
    let margin = margin_of(e)?;
    let budget = load(&root.join(e.scenario_file()), &[])?.training.episodes;
    let levels: Vec<Option<Level>> = mine.iter().map(|r| r.level(margin)).collect();
    let pick = suggested(
        &levels
            .iter()
            .map(|l| l.map(|l| l.reached))
            .collect::<Vec<_>>(),
    );
    let rising = levels.iter().flatten().filter(|l| l.rising).count();
    let short = levels.iter().filter(|l| l.is_none()).count();
    let mut trained: Vec<usize> = mine.iter().map(|r| r.episodes).collect();
    trained.sort_unstable();
    trained.dedup();
    let trained = trained
        .iter()
        .map(|t| t.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let pick_cell = suggested_cell(pick, rising, short, levels.len());
    let mut first = true;
    for m in METHODS {
        let rows: Vec<&&Measured> = mine.iter().filter(|r| r.method == m).collect();
        if rows.is_empty() {
            continue;
        }
        let plateaus: Vec<Option<usize>> = rows.iter().map(|r| r.plateau()).collect();
        let levels: Vec<Option<Level>> = rows.iter().map(|r| r.level(margin)).collect();
        let last: Vec<Option<f64>> = rows
            .iter()
            .map(|r| last_checkpoints_mean(&r.success))
            .collect();
        let seeds: Vec<String> = rows.iter().map(|r| r.seed.to_string()).collect();
        let cells = |f: &dyn Fn(&Level) -> String| {
            levels
                .iter()
                .map(|l| l.as_ref().map_or("-".to_string(), f))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let digits = if metric == Metric::SuccessRate { 3 } else { 1 };
        md.push_str(&format!(
            "| {e} | {trained} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            m.name(),
            seeds.join(" "),
            if first {
                format!("{} ({margin})", metric.name())
            } else {
                String::new()
            },
            cells(&|l| format!("{:.digits$}", l.level)),
            cells(&|l| l.reached.to_string()),
            cells(&|l| if l.rising { "yes" } else { "no" }.to_string()),
            plateau_cell(&plateaus),
            last.iter()
                .map(|x| x.map_or("-".into(), |x| format!("{x:.3}")))
                .collect::<Vec<String>>()
                .join(" "),
            if first {
                budget.to_string()
            } else {
                String::new()
            },
            if first {
                pick_cell.clone()
            } else {
                String::new()
            },
        ));
        first = false;
        let mut row = json!({
            "experiment": e.to_string(),
            "method": m.name(),
            "episodes": rows.iter().map(|r| r.episodes).collect::<Vec<_>>(),
            "seeds": rows.iter().map(|r| r.seed).collect::<Vec<_>>(),
            "metric": metric.name(),
            "margin": margin,
            "level": levels.iter().map(|l| l.map(|l| l.level)).collect::<Vec<_>>(),
            "reached": levels.iter().map(|l| l.map(|l| l.reached)).collect::<Vec<_>>(),
            "rising": levels.iter().map(|l| l.map(|l| l.rising)).collect::<Vec<_>>(),
            "plateau_episode": plateaus,
            "last_checkpoints_success": last,
            // Each seed's curves (a checkpoint every `eval_every` episodes), so that the table
            // can be derived again (`--curves`) and checked by eye and by other rules.
            "eval_every": rows.first().map(|r| r.eval_every),
            "success": rows.iter().map(|r| &r.success).collect::<Vec<_>>(),
        });
        // The compared metric's curves, where they are not the success curves already there.
        if metric != Metric::SuccessRate {
            row["values"] = json!(rows.iter().map(|r| &r.values).collect::<Vec<_>>());
        }
        table.push(row);
    }
    table.push(json!({
        "experiment": e.to_string(),
        "scenario_budget": budget,
        "suggested": pick,
        "rising": rising,
        "too_short": short,
    }));
    Ok(())
}

/// The suggested budget's cell: the pick, a lower bound while `rising` of `runs` runs were
/// still rising, or `-` when every run was too short for the rule (`short` of them).
fn suggested_cell(pick: Option<usize>, rising: usize, short: usize, runs: usize) -> String {
    let mut cell = match pick {
        Some(p) if rising == 0 => p.to_string(),
        Some(p) => format!("at least {p} ({rising} of {runs} runs still rising)"),
        None => {
            return format!(
                "- (every run shorter than {} checkpoints)",
                4 * LAST_CHECKPOINTS
            )
        }
    };
    if short > 0 {
        cell.push_str(&format!(" ({short} of {runs} runs too short for the rule)"));
    }
    cell
}

/// The arguments of `budgets`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Tuning seeds per method (seeds 0..N of the tuning split).
    #[arg(long, default_value_t = 3)]
    pub(crate) seeds: u64,
    /// Only these experiments (comma-separated).
    #[arg(long, value_delimiter = ',', value_enum)]
    pub(crate) only: Option<Vec<crate::study::experiment::Experiment>>,
    /// Episodes every run trains (default: twice each scenario's budget).
    #[arg(long)]
    pub(crate) episodes: Option<usize>,
    /// Parallel runs (default: all cores).
    #[arg(long)]
    pub(crate) jobs: Option<usize>,
    /// Tiny budgets (a smoke test of the command; its numbers mean nothing).
    #[arg(long)]
    pub(crate) quick: bool,
    /// Folder of the table (`budgets.md`, `budgets.json`).
    #[arg(long, default_value = "results/budgets")]
    pub(crate) out: PathBuf,
    /// Read the tuning runs in these folders (as `train --tuning` or `reproduce --tuning`
    /// wrote them) instead of training (repeatable).
    #[arg(long, conflicts_with = "curves")]
    pub(crate) from: Vec<PathBuf>,
    /// Derive the table again from the runs' curves in these `budgets.json` files (as this
    /// command wrote them) instead of training (repeatable).
    #[arg(long)]
    pub(crate) curves: Vec<PathBuf>,
}

/// The `budgets` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    let opts = Options {
        seeds: args.seeds,
        jobs: crate::jobs_or_cores(args.jobs),
        only: args.only,
        quick: args.quick,
        episodes: args.episodes,
        out: args.out,
    };
    let source = if !args.from.is_empty() {
        Source::Runs(&args.from)
    } else if !args.curves.is_empty() {
        Source::Curves(&args.curves)
    } else {
        Source::Train
    };
    run(&opts, source)?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_suggested_budget_is_the_next_hundred_at_or_above_the_latest_plateau() {
        assert_eq!(suggested(&[Some(260), Some(380), Some(340)]), Some(400));
        assert_eq!(suggested(&[Some(400), None, Some(120)]), Some(400));
        assert_eq!(suggested(&[Some(401)]), Some(500));
        assert_eq!(suggested(&[None, None]), None);
        assert_eq!(suggested(&[]), None);
    }
}
