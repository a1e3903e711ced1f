//! `cargo xtask reproduce [--quick] [--seeds N] [--only EXP,...] [--jobs N] [--out DIR]
//! [--plan] [--shard K/N] [--fresh]`: every method on every experiment across seeds, in
//! parallel, into run folders under `DIR/runs` (reused when complete, resumed when
//! interrupted); then `summary.json`, `summary.csv`, `timings.json`, the figures and
//! `report.md`. `--plan` prints the runs as `xtask train` commands; `--shard K/N` does only the
//! K-th of N slices of the plan, to be merged with `xtask report --from`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use amcbf_ddpg::Method;
use anyhow::{bail, Context};
use indicatif::{MultiProgress, ProgressBar};
use serde_json::json;

use crate::output::write_atomic;
use crate::study::claims::{Claim, Verdict};
use crate::study::declared::Family;
use crate::study::experiment::{self, Experiment};
use crate::study::metric::Metric;
use crate::study::runs::{execute, quick_overrides, Outcome, RunSpec};
use crate::study::summary::Summary;
use crate::study::{Provenance, Study};

/// The K-th (1-based) of N deterministic slices of the plan: runs `K-1, K-1+N, K-1+2N, ...`
/// (interleaved, so each slice gets a share of every experiment and method).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Shard {
    pub(crate) k: usize,
    pub(crate) n: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("'{s}': a shard is K/N with 1 <= K <= N, e.g. 1/4");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (usize, usize) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if k == 0 || n == 0 || k > n {
            return Err(bad());
        }
        Ok(Self { k, n })
    }
}

impl Shard {
    fn takes(self, index: usize) -> bool {
        index % self.n == self.k - 1
    }
}

/// Options of the command.
pub(crate) struct Options {
    pub(crate) quick: bool,
    /// Seeds of every experiment (`--seeds`); `None`: each experiment's `evaluation.seeds`, or
    /// [`crate::STUDY_SEEDS`] where its scenario has none.
    pub(crate) seeds: Option<u64>,
    pub(crate) only: Option<Vec<Experiment>>,
    /// Methods of [`Method::EXTRA`] run beside [`Method::ALL`].
    pub(crate) with: Vec<Method>,
    pub(crate) jobs: Option<usize>,
    pub(crate) out: PathBuf,
    /// Scenario overrides `key=value`, applied to every experiment.
    pub(crate) overrides: Vec<String>,
    /// Print the plan instead of running it.
    pub(crate) plan: bool,
    pub(crate) shard: Option<Shard>,
    /// Ignore (and overwrite) what is in the run folders.
    pub(crate) fresh: bool,
}

impl Options {
    /// The default study's plan for one experiment, `method` beside the study's own methods
    /// where it is not one of them (one seed, nothing run).
    pub(crate) fn single(experiment: Experiment, method: Method) -> Self {
        Self {
            quick: false,
            seeds: Some(1),
            only: Some(vec![experiment]),
            with: if Method::ALL.contains(&method) {
                Vec::new()
            } else {
                vec![method]
            },
            jobs: None,
            out: PathBuf::from("results"),
            overrides: Vec::new(),
            plan: true,
            shard: None,
            fresh: false,
        }
    }

    /// The command line that reproduces these options (for the report).
    fn command(&self) -> String {
        let mut c = String::from("cargo xtask reproduce");
        if self.quick {
            c.push_str(" --quick");
        }
        if let Some(seeds) = self.seeds {
            c.push_str(&format!(" --seeds {seeds}"));
        }
        if let Some(only) = &self.only {
            let names: Vec<&str> = only.iter().map(|e| e.name()).collect();
            c.push_str(&format!(" --only {}", names.join(",")));
        }
        if !self.with.is_empty() {
            let names: Vec<&str> = self.with.iter().map(|m| m.name()).collect();
            c.push_str(&format!(" --with {}", names.join(",")));
        }
        for o in &self.overrides {
            c.push_str(&format!(" --set {o}"));
        }
        c
    }
}

/// Every run of the options, in a fixed order (experiment, method, seed), with its folder.
pub(crate) fn plan(opts: &Options) -> anyhow::Result<Vec<RunSpec>> {
    if opts.seeds == Some(0) {
        bail!("--seeds must be at least 1");
    }
    let root = crate::workspace::project_root();
    let mut specs = Vec::new();
    for e in experiment::chosen(opts.only.as_deref()) {
        let file = root.join(e.scenario_file());
        let mut overrides = if opts.quick {
            quick_overrides(&file)?
        } else {
            Vec::new()
        };
        overrides.extend(opts.overrides.iter().cloned());
        // The scenario and its variants are loaded and checked once per experiment.
        let base = RunSpec::new(&file, &overrides, Method::Nominal, 0, opts.out.clone())?;
        // `linear-tuned` gets the pick of `cargo xtask tune` (before the user's overrides, which
        // may replace it); the other methods' settings, and so their run folders, stay as they are.
        let tuned = if overrides
            .iter()
            .any(|o| o.starts_with("class_k.tuned_gains"))
        {
            base.clone()
        } else {
            let mut with = vec![crate::commands::tune::tuned_override(&base.scenario.name)?];
            with.extend(overrides.iter().cloned());
            RunSpec::new(&file, &with, Method::Nominal, 0, opts.out.clone())?
        };
        for method in Method::ALL.into_iter().chain(opts.with.iter().copied()) {
            let spec = if method == Method::LinearTuned {
                &tuned
            } else {
                &base
            };
            let seeds = opts
                .seeds
                .unwrap_or_else(|| base.scenario.evaluation.seeds.unwrap_or(crate::STUDY_SEEDS));
            for seed in 0..seeds {
                let dir = opts
                    .out
                    .join(format!("runs/{e}/{}/seed-{seed}", method.name()));
                specs.push(spec.for_run(method, seed, dir));
            }
        }
    }
    Ok(specs)
}

/// One line of progress output above the bars (on stderr also when the bars are hidden, as in a
/// batch job's log).
fn say(multi: &MultiProgress, line: &str) {
    if multi.is_hidden() {
        eprintln!("{line}");
    } else {
        let _ = multi.println(line);
    }
}

/// Runs done, kept, continued and copied by one command.
#[derive(Default)]
struct Counts {
    reused: AtomicUsize,
    resumed: AtomicUsize,
    trained: AtomicUsize,
    copied: AtomicUsize,
}

impl Counts {
    fn line(&self) -> String {
        format!(
            "{} reused, {} resumed, {} trained, {} copied",
            self.reused.load(Ordering::Relaxed),
            self.resumed.load(Ordering::Relaxed),
            self.trained.load(Ordering::Relaxed),
            self.copied.load(Ordering::Relaxed)
        )
    }
}

/// For each run, the index of the first earlier run of `specs` that trains the same
/// ([`RunSpec::twin_key`]), if any.
fn twins(specs: &[&RunSpec]) -> anyhow::Result<Vec<Option<usize>>> {
    let mut first = std::collections::HashMap::new();
    specs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            Ok(s.twin_key()?.and_then(|key| match first.entry(key) {
                std::collections::hash_map::Entry::Occupied(e) => Some(*e.get()),
                std::collections::hash_map::Entry::Vacant(e) => {
                    e.insert(i);
                    None
                }
            }))
        })
        .collect()
}

/// The expected cost of a run, for ordering only: environment steps times updates per step,
/// times the rollout's length for the multi-step learner.
fn expected_cost(spec: &RunSpec) -> f64 {
    let s = &spec.scenario;
    let t = &s.training;
    if spec.method == Method::Nominal {
        return 0.0;
    }
    let steps = (t.episodes * s.episode.max_steps) as f64 / t.update_every.max(1) as f64;
    let horizon = if spec.method.multi_step() {
        t.horizon
    } else {
        0
    };
    steps * (1.0 + 0.5 * horizon as f64)
}

/// Runs `work` on every item on `jobs` threads, the most expensive first (longest processing
/// time first), so that the long runs do not all end up in the tail with one core idle. Results
/// come back in the order of `items`; scheduling does not change them.
fn longest_first<T: Send>(
    items: &[&RunSpec],
    jobs: usize,
    work: impl Fn(&RunSpec) -> T + Sync,
) -> Vec<T> {
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by(|&a, &b| expected_cost(items[b]).total_cmp(&expected_cost(items[a])));
    let next = AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<T>>> =
        items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(items.len()).max(1) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(&i) = order.get(k) else { break };
                let r = work(items[i]);
                *slots[i].lock().expect("no worker panics holding a slot") = Some(r);
            });
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .expect("no worker panics holding a slot")
                .expect("every item ran")
        })
        .collect()
}

pub(crate) fn run(opts: &Options) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let root = crate::workspace::project_root();
    // The claims are read now, so that a bad declaration stops the study before it trains.
    crate::study::declared::project()?;
    let all = plan(opts)?;
    let chosen: Vec<&RunSpec> = all
        .iter()
        .enumerate()
        .filter(|(i, _)| opts.shard.is_none_or(|s| s.takes(*i)))
        .map(|(_, s)| s)
        .collect();
    if opts.plan {
        for spec in &chosen {
            println!("{}", spec.train_command(&root));
        }
        return Ok(());
    }
    let jobs = crate::jobs_or_cores(opts.jobs);
    let counts = Counts::default();
    let done = train_chosen(opts, &chosen, jobs, &counts)?;
    let wall = t0.elapsed().as_secs_f64();
    if let Some(shard) = opts.shard {
        println!(
            "reproduce --shard {}/{}: {} of {} runs ({}) in {wall:.1} s on {jobs} jobs; merge the shards' folders with `cargo xtask report --from DIR... --out DIR`",
            shard.k,
            shard.n,
            chosen.len(),
            all.len(),
            counts.line()
        );
        return Ok(());
    }
    let records = all
        .iter()
        .map(|spec| crate::study::runs::load(&spec.dir))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let study = Study::new(records)?;
    let timings = timings(opts, &all, &done, &study, wall, jobs);
    write_atomic(
        &opts.out.join("timings.json"),
        &serde_json::to_string_pretty(&timings)?,
    )?;
    let claims = write_all(
        &study,
        &opts.out,
        &Provenance {
            command: opts.command(),
            wall: Some((wall, jobs)),
        },
    )?;
    println!(
        "reproduce: {} runs ({} experiments x {} methods x {}; {}) in {wall:.1} s on {jobs} jobs; {}; report: {}",
        all.len(),
        study.experiments.len(),
        study.methods.len(),
        study.seeds_label(),
        counts.line(),
        tally(&claims),
        opts.out.join("report.md").display()
    );
    Ok(())
}

/// Trains (or reuses, resumes, copies) the chosen runs on `jobs` threads with progress bars,
/// longest first; a run that trains exactly as an earlier one is copied after it. Each run's
/// wall time and outcome, in `chosen`'s order.
fn train_chosen(
    opts: &Options,
    chosen: &[&RunSpec],
    jobs: usize,
    counts: &Counts,
) -> anyhow::Result<Vec<(f64, Outcome)>> {
    let multi = MultiProgress::new();
    let overall = multi.add(ProgressBar::new(chosen.len() as u64));
    overall.set_style(crate::output::bar_style(
        "overall [{bar:30}] {pos}/{len} runs, {elapsed} {msg}",
    ));
    let style = crate::output::bar_style("  {prefix:32} [{bar:20}] {pos}/{len} {msg}");
    // A run that trains exactly as an earlier one of this command (`RunSpec::twin_key`) is
    // trained once and copied after it: `linear-tuned` at the gains of `linear` or `linear-max`.
    let twin_of = twins(chosen)?;
    let work = |spec: &RunSpec, twin: Option<&RunSpec>| -> anyhow::Result<(f64, Outcome)> {
        let name = format!(
            "{}/{}/seed-{}",
            spec.experiment,
            spec.method.name(),
            spec.seed
        );
        let bar = multi.insert_before(
            &overall,
            ProgressBar::new(if spec.method == Method::Nominal {
                0
            } else {
                spec.scenario.training.episodes as u64
            }),
        );
        bar.set_style(style.clone());
        bar.set_prefix(name.clone());
        let t = Instant::now();
        let (_, outcome) = execute(spec, twin, opts.fresh, &mut |p| {
            bar.set_position(p.done as u64);
            bar.set_message(format!("return {:.0}", p.last.ret));
        })
        .with_context(|| format!("run {name}"))?;
        tally_outcome(&outcome, counts, &multi, &name);
        bar.finish_and_clear();
        overall.inc(1);
        overall.set_message(counts.line());
        Ok((t.elapsed().as_secs_f64(), outcome))
    };
    let firsts: Vec<&RunSpec> = chosen
        .iter()
        .zip(&twin_of)
        .filter(|(_, t)| t.is_none())
        .map(|(s, _)| *s)
        .collect();
    let mut trained = longest_first(&firsts, jobs, |spec| work(spec, None)).into_iter();
    let mut results: Vec<anyhow::Result<(f64, Outcome)>> = Vec::with_capacity(chosen.len());
    for (spec, twin) in chosen.iter().zip(&twin_of) {
        let r = match *twin {
            None => trained.next().expect("one result per first run"),
            // The run copied comes earlier: its result is in.
            Some(i) => match &results[i] {
                Ok(_) => work(spec, Some(chosen[i])),
                Err(e) => Err(anyhow::anyhow!("the run it copies failed: {e:#}")),
            },
        };
        results.push(r);
    }
    overall.finish_and_clear();
    results.into_iter().collect()
}

/// Counts a run's outcome and says, above the bars, when it resumed or was redone and why.
fn tally_outcome(outcome: &Outcome, counts: &Counts, multi: &MultiProgress, name: &str) {
    let counter = match outcome {
        Outcome::Reused => &counts.reused,
        Outcome::Resumed { from_episode } => {
            say(
                multi,
                &format!("{name}: resumed from its checkpoint at episode {from_episode}"),
            );
            &counts.resumed
        }
        Outcome::Trained { why: Some(why) } => {
            say(multi, &format!("{name}: redone, because {why}"));
            &counts.trained
        }
        Outcome::Trained { why: None } => &counts.trained,
        Outcome::Copied { .. } => &counts.copied,
    };
    counter.fetch_add(1, Ordering::Relaxed);
}

/// `timings.json`: the study's wall time and each run's.
fn timings(
    opts: &Options,
    all: &[RunSpec],
    done: &[(f64, Outcome)],
    study: &Study,
    wall: f64,
    jobs: usize,
) -> serde_json::Value {
    json!({
        "wall_seconds": wall,
        "jobs": jobs,
        "quick": opts.quick,
        "runs": all.iter().zip(done).zip(&study.runs).map(|((spec, (seconds, outcome)), rec)| json!({
            "experiment": spec.experiment, "method": spec.method.name(), "seed": spec.seed,
            "seconds": seconds,
            "training_seconds": rec.result().seconds,
            "outcome": match outcome {
                Outcome::Reused => "reused",
                Outcome::Resumed { .. } => "resumed",
                Outcome::Trained { .. } => "trained",
                Outcome::Copied { .. } => "copied",
            },
            "updates": rec.result().updates,
        })).collect::<Vec<_>>(),
    })
}

/// The `report` command: the summary, figures and report of run folders made anywhere.
pub(crate) fn report(from: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let roots = from
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(" ");
    let records = crate::study::collect(from)?;
    let study = Study::new(records).with_context(|| format!("--from {roots}"))?;
    let claims = write_all(
        &study,
        out,
        &Provenance {
            command: format!("cargo xtask report --from {roots}"),
            wall: None,
        },
    )?;
    println!(
        "report: {} runs ({} experiments x {} methods x {}); {}; report: {}",
        study.runs.len(),
        study.experiments.len(),
        study.methods.len(),
        study.seeds_label(),
        tally(&claims),
        out.join("report.md").display()
    );
    Ok(())
}

/// Writes `summary.json`, `summary.csv`, the figures and `report.md` into `out`; returns the
/// decided claims.
pub(crate) fn write_all(
    study: &Study,
    out: &Path,
    provenance: &Provenance,
) -> anyhow::Result<Vec<Claim>> {
    let summary = study.summary(&crate::study::declared::project()?)?;
    write_atomic(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    write_atomic(
        &out.join("summary.csv"),
        &summary_csv(&summary, &study.experiments),
    )?;
    let figures: Vec<(String, PathBuf)> =
        crate::report::figures::draw_all(&out.join("figures"), study, &summary)?;
    let report = crate::report::render(study, &summary, &figures, out, provenance);
    write_atomic(&out.join("report.md"), &report)?;
    Ok(study
        .experiments
        .iter()
        .flat_map(|e| summary.experiments[e].claims.clone())
        .collect())
}

fn summary_csv(summary: &Summary, experiments: &[String]) -> String {
    let mut csv = String::from("experiment,method,metric,mean,std,per_seed\n");
    let fmt = |v: &Option<f64>| v.map_or(String::new(), |x| x.to_string());
    for e in experiments {
        for &m in &summary.methods {
            for metric in Metric::TABLE {
                let a = &summary.method(e, m).eval[&metric];
                let per: Vec<String> = a.per_seed.iter().map(fmt).collect();
                csv.push_str(&format!(
                    "{e},{},{metric},{},{},{}\n",
                    m.name(),
                    fmt(&a.mean),
                    fmt(&a.std),
                    per.join(";")
                ));
            }
        }
    }
    csv
}

/// `primary: H hold, W worse, E equivalent, U undecided of P; X exploratory` of the claims.
pub(crate) fn tally(claims: &[Claim]) -> String {
    let primary: Vec<&Claim> = claims
        .iter()
        .filter(|c| c.family == Family::Primary)
        .collect();
    let counts: Vec<String> = Verdict::ALL
        .iter()
        .map(|v| {
            let n = primary.iter().filter(|c| c.verdict == Some(*v)).count();
            format!(
                "{n} {}",
                if *v == Verdict::Holds {
                    "hold"
                } else {
                    v.label()
                }
            )
        })
        .collect();
    format!(
        "primary claims: {} of {}; {} exploratory",
        counts.join(", "),
        primary.len(),
        claims.len() - primary.len()
    )
}

/// The arguments of `reproduce`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Tiny budgets: the whole pipeline in well under a minute.
    #[arg(long)]
    pub(crate) quick: bool,
    /// Seeds per experiment and method (seeds 0..N; tuning runs have streams of their own).
    /// Default: each experiment's `evaluation.seeds` (picked by `cargo xtask seeds`'s power
    /// rule), 10 where its scenario has none; 5 with `--quick`, whose tiny budgets only check
    /// the pipeline; 3 with `--study ablations`.
    #[arg(long)]
    pub(crate) seeds: Option<u64>,
    /// Only these experiments (comma-separated: optimality, stability, feasibility).
    #[arg(long, value_delimiter = ',', value_enum)]
    pub(crate) only: Option<Vec<crate::study::experiment::Experiment>>,
    /// Methods beyond the study's seven to run beside them (comma-separated; today
    /// `amcbf-ctx`, the contextual class-K function), with their rows in the report.
    #[arg(long, value_delimiter = ',', value_parser = extra_method)]
    pub(crate) with: Vec<amcbf_ddpg::Method>,
    /// Parallel runs (default: all cores).
    #[arg(long)]
    pub(crate) jobs: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "results")]
    pub(crate) out: PathBuf,
    /// Scenario override `key=value` applied to every experiment (repeatable), validated
    /// like the file, e.g. `--set training.critic=single`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
    /// `main` (the three experiments, every method) or `ablations` (each change switched
    /// off, the paper-exact learner, the linear-gain, slope-bound and horizon sweeps, on
    /// optimality and stability, and with `--only feasibility` the two sweeps on the
    /// second-order car; `ablations.md` and `ablations.json` in the output folder).
    #[arg(long, value_enum, default_value = "main")]
    pub(crate) study: StudyKind,
    /// With `--study ablations`: only these rows (comma-separated names, e.g.
    /// `default,no-walls`).
    #[arg(long, value_delimiter = ',')]
    pub(crate) rows: Option<Vec<String>>,
    /// Print the runs, one `cargo xtask train` command line each (with its output folder),
    /// and exit.
    #[arg(long)]
    pub(crate) plan: bool,
    /// Run only the K-th of N deterministic slices of the plan (e.g. `2/4`); merge the
    /// slices' folders with `cargo xtask report --from`.
    #[arg(long, value_name = "K/N")]
    pub(crate) shard: Option<Shard>,
    /// Train every run again, ignoring complete or interrupted run folders in `--out`.
    #[arg(long)]
    pub(crate) fresh: bool,
    /// A tuning run: evaluated on the scenarios' tuning episodes (`evaluation.tuning_seed`),
    /// never on the reported ones (default output folder
    /// `results/tuning`), with random streams of its own (the run seed plus
    /// 1,000,000); the same as `--set evaluation.split=tuning`.
    #[arg(long)]
    pub(crate) tuning: bool,
}

/// The `reproduce` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    let (mut set, mut out) = (args.set, args.out);
    if args.tuning {
        set.push(crate::TUNING_SPLIT.to_string());
        if out == Path::new("results") {
            out = PathBuf::from("results/tuning");
        }
    }
    if args.study == StudyKind::Ablations {
        let seeds = args.seeds.unwrap_or(ABLATION_SEEDS);
        anyhow::ensure!(seeds > 0, "--seeds must be at least 1");
        crate::commands::ablations::run(
            seeds,
            crate::jobs_or_cores(args.jobs),
            &out,
            &set,
            args.only.as_deref(),
            args.rows.as_deref(),
            args.quick,
        )?;
        return Ok(true);
    }
    // The default study: each experiment at its scenario's `evaluation.seeds`.
    run(&Options {
        quick: args.quick,
        seeds: args.seeds.or(args.quick.then_some(QUICK_SEEDS)),
        only: args.only,
        with: args.with,
        jobs: args.jobs,
        out,
        overrides: set,
        plan: args.plan,
        shard: args.shard,
        fresh: args.fresh,
    })?;
    Ok(true)
}

/// Seeds per method of `reproduce --quick` (tiny budgets: a check of the pipeline, not a study).
const QUICK_SEEDS: u64 = 5;
/// Seeds per row of `reproduce --study ablations`.
const ABLATION_SEEDS: u64 = 3;

/// What `reproduce` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum StudyKind {
    /// The paper's three experiments.
    Main,
    /// The ablation study.
    Ablations,
}

/// A method of [`amcbf_ddpg::Method::EXTRA`] by name (the value of `reproduce --with`).
fn extra_method(name: &str) -> Result<amcbf_ddpg::Method, String> {
    use amcbf_ddpg::Method;
    let extra = || {
        Method::EXTRA
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match Method::parse(name) {
        Some(m) if Method::EXTRA.contains(&m) => Ok(m),
        Some(_) => Err(format!(
            "`{name}` is one of the study's methods already; --with takes {}",
            extra()
        )),
        None => Err(format!("unknown method `{name}`; --with takes {}", extra())),
    }
}
