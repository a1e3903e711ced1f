//! `cargo xtask budgets`: each experiment's training budget from the study's plateau rule,
//! measured on tuning seeds.
//!
//! The learners a budget must serve ([`METHODS`]) train on the tuning split (random streams
//! and evaluation episodes of their own, never the reported ones) at a long budget
//! (`--episodes`, by default twice the scenario's). Each run's success curve gives the episode
//! from which it stayed levelled off ([`crate::study::stats::plateau_episode`]: the mean of its last
//! [`LAST_CHECKPOINTS`] checkpoints moving by less than [`PLATEAU_PER_100`] per 100 episodes).
//! The suggested budget is the smallest multiple of 100 at or above the latest of those
//! episodes ([`suggested`]); runs that never levelled off are counted beside it, since no
//! budget the runs reached can be said to serve them. The table goes to `budgets.md` and
//! `budgets.json`; the scenario files are not rewritten (their `training.episodes` comments
//! cite the measurement).

use std::path::PathBuf;
use std::time::Instant;

use amcbf_ddpg::{CurvePoint, Method};
use amcbf_envs::Scenario;
use anyhow::Context;
use serde_json::json;

use crate::output::write_atomic;
use crate::study::experiment::{self, Experiment};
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

/// The budget the plateau episodes call for: the smallest multiple of 100 at or above the
/// latest one; `None` when no run levelled off.
pub(crate) fn suggested(plateaus: &[Option<usize>]) -> Option<usize> {
    plateaus
        .iter()
        .flatten()
        .max()
        .map(|&p| p.div_ceil(100) * 100)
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
}

impl Measured {
    /// The run of `method` and `seed` on `experiment`, from its scenario and learning curve.
    fn new(
        experiment: Experiment,
        method: Method,
        seed: u64,
        s: &Scenario,
        curve: &[CurvePoint],
    ) -> Self {
        Self {
            experiment,
            method,
            seed,
            episodes: s.training.episodes,
            eval_every: s.training.eval_every,
            success: curve.iter().map(|p| p.eval.success_rate).collect(),
        }
    }

    /// The episode from which its curve stayed levelled off.
    fn plateau(&self) -> Option<usize> {
        plateau_from(&self.success, self.eval_every)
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
    Ok(runs
        .iter()
        .zip(curves)
        .map(|((s, method, seed, _), curve)| {
            let e = Experiment::of_name(&s.name).expect("a committed experiment");
            Measured::new(e, *method, *seed, s, &curve)
        })
        .collect())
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
        ));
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

/// Measures (or, with `from`, reads) the runs and writes the table.
pub(crate) fn run(opts: &Options, from: Option<&[PathBuf]>) -> anyhow::Result<()> {
    anyhow::ensure!(opts.seeds > 0, "--seeds must be at least 1");
    if let Some(n) = opts.episodes {
        anyhow::ensure!(n > 0, "--episodes must be at least 1");
    }
    let t0 = Instant::now();
    let root = crate::workspace::project_root();
    let commit = crate::workspace::commit(&root);
    let runs = match from {
        Some(dirs) => read_all(opts, dirs)?,
        None => train_all(opts, &root)?,
    };
    let source = match from {
        Some(dirs) => format!(
            "the tuning runs in {}",
            dirs.iter()
                .map(|d| format!("`{}`", d.display()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => format!(
            "tuning seeds 0 to {}, trained by this command",
            opts.seeds - 1
        ),
    };
    let mut md = format!(
        "# Training budgets from the plateau rule (as generated)\n\nProduced by `cargo xtask \
         budgets`: {} on {source} (the tuning split: random streams and evaluation episodes of \
         their own), each at a long budget. `plateau from`: the episode from which each seed's \
         success curve stayed levelled off (the mean of its last {LAST_CHECKPOINTS} checkpoints \
         moving by less than {PLATEAU_PER_100} per 100 episodes against the {LAST_CHECKPOINTS} \
         before), `-` where it never did. The suggested budget is the smallest multiple of 100 \
         at or above the latest plateau of the experiment's runs. `scenario budget`: the \
         committed file's `training.episodes`. Commit {commit}; wall time {:.0} s.\n\n\
         | experiment | trained | method | seeds | plateau from | last-5 success | scenario budget | suggested |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- |\n",
        METHODS.map(|m| format!("`{}`", m.name())).join(", "),
        t0.elapsed().as_secs_f64(),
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

/// Experiment `e`'s rows of the table and of its JSON: per method the plateaus and last
/// checkpoints of its runs, and the budget the latest plateau suggests.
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
    let budget = load(&root.join(e.scenario_file()), &[])?.training.episodes;
    let all: Vec<Option<usize>> = mine.iter().map(|r| r.plateau()).collect();
    let pick = suggested(&all);
    let never = all.iter().filter(|p| p.is_none()).count();
    let mut trained: Vec<usize> = mine.iter().map(|r| r.episodes).collect();
    trained.sort_unstable();
    trained.dedup();
    let trained = trained
        .iter()
        .map(|t| t.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let pick_cell = suggested_cell(pick, never, all.len(), &trained);
    let mut first = true;
    for m in METHODS {
        let rows: Vec<&&Measured> = mine.iter().filter(|r| r.method == m).collect();
        if rows.is_empty() {
            continue;
        }
        let plateaus: Vec<Option<usize>> = rows.iter().map(|r| r.plateau()).collect();
        let last: Vec<Option<f64>> = rows
            .iter()
            .map(|r| last_checkpoints_mean(&r.success))
            .collect();
        let seeds: Vec<String> = rows.iter().map(|r| r.seed.to_string()).collect();
        md.push_str(&format!(
            "| {e} | {trained} | {} | {} | {} | {} | {} | {} |\n",
            m.name(),
            seeds.join(" "),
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
        table.push(json!({
            "experiment": e.to_string(),
            "method": m.name(),
            "episodes": rows.iter().map(|r| r.episodes).collect::<Vec<_>>(),
            "seeds": rows.iter().map(|r| r.seed).collect::<Vec<_>>(),
            "plateau_episode": plateaus,
            "last_checkpoints_success": last,
            // Each seed's success curve (a checkpoint every `eval_every` episodes), so that a
            // plateau can be checked by eye and by other rules.
            "eval_every": rows.first().map(|r| r.eval_every),
            "success": rows.iter().map(|r| &r.success).collect::<Vec<_>>(),
        }));
    }
    table.push(json!({
        "experiment": e.to_string(),
        "scenario_budget": budget,
        "suggested": pick,
        "never_levelled": never,
    }));
    Ok(())
}

/// The suggested budget's cell: the pick, a lower bound while `never` of `runs` runs have not
/// levelled off, or `-` when none did within the budgets `trained`.
fn suggested_cell(pick: Option<usize>, never: usize, runs: usize, trained: &str) -> String {
    match pick {
        Some(p) if never == 0 => p.to_string(),
        Some(p) => format!("at least {p} ({never} of {runs} runs never levelled off)"),
        None => format!("- (no run levelled off within {trained})"),
    }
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
    #[arg(long)]
    pub(crate) from: Vec<PathBuf>,
}

/// The `budgets` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    let from = (!args.from.is_empty()).then_some(args.from);
    let opts = Options {
        seeds: args.seeds,
        jobs: crate::jobs_or_cores(args.jobs),
        only: args.only,
        quick: args.quick,
        episodes: args.episodes,
        out: args.out,
    };
    run(&opts, from.as_deref())?;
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
