//! Project commands, run as `cargo xtask <command>` (see `.cargo/config.toml`). The command
//! line is a library too, so that the workspace's end-to-end tests drive the very same parser
//! and commands in process: [`main_with`].

mod bench;
mod commands;
mod output;
mod report;
mod study;
mod workspace;

use commands::{ablations, budgets, check_scenario, reproduce, tune};
use study::{experiment, runs};
use workspace::project_root;

use std::path::{Path, PathBuf};

/// `--jobs`, or every core when it is not given; at least 1.
pub(crate) fn jobs_or_cores(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1)
}

/// Seeds per method of the default study (the study protocol).
pub(crate) const STUDY_SEEDS: u64 = 10;
/// Seeds per method of `reproduce --quick` (tiny budgets: a check of the pipeline, not a study).
const QUICK_SEEDS: u64 = 5;
/// Seeds per row of `reproduce --study ablations`.
const ABLATION_SEEDS: u64 = 3;

/// The override of `--tuning`: evaluate on the tuning episodes, with tuning random streams.
const TUNING_SPLIT: &str = "evaluation.split=tuning";

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "xtask", about = "amcbf project commands")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Reproduces the paper's three experiments across seeds, with figures and a report.
    Reproduce(ReproduceArgs),
    /// Assembles `summary.json`, `summary.csv`, the figures and `report.md` from run folders
    /// made anywhere (shards of `reproduce`, or `train` commands of its `--plan`).
    Report {
        /// Folders to search for run folders (recursively); repeatable.
        #[arg(long, required = true, num_args = 1..)]
        from: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Decides the declared claims (`claims.toml`) on a `summary.json` and prints the answers
    /// as tables; with `--readme`, rewrites the README's answers table from the summary its
    /// marker names instead.
    Answers(AnswersArgs),
    /// Evaluates a trained run (a folder written by `train` or `reproduce`) on another
    /// scenario, with that scenario's filter: `metrics.json`, `eval_episodes.json` and
    /// `trajectories.svg`. Exit status 2 when the scenario does not fit the run's policy.
    Evaluate(commands::train::EvaluateOptions),
    /// Validates scenario files: exit 0 when all are valid, else one line per problem.
    CheckScenario {
        /// Scenario files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Trains (or, for `nominal`, only evaluates) one run and writes its files.
    Train(TrainArgs),
    /// Picks the gains of the `linear-tuned` baseline: trains it at every candidate gain on the
    /// tuning split and writes the best to `linear-tuned.toml` (xtask/src/commands/tune.rs).
    Tune(TuneArgs),
    /// Measures each experiment's training budget by the study's plateau rule: `amcbf`,
    /// `linear-tuned` and `shielded` at a long budget on the tuning split, and the episode from
    /// which each success curve stayed levelled off (xtask/src/commands/budgets.rs).
    Budgets(BudgetsArgs),
    /// Picks each experiment's number of seeds by a power rule on a tuning pilot
    /// (xtask/src/commands/seeds.rs): per primary claim, the fewest seeds at which resamples of
    /// the pilot's per-seed differences are decided with the asked power; `seeds.md` and
    /// `seeds.json` in `--out`.
    Seeds(commands::seeds::Options),
    /// Fuzzes the inputs users and files give the crates (scenario files, checkpoints,
    /// params.json, QP problems) with AFL++ (needs `cargo install cargo-afl`), each harness from
    /// its corpus in fuzz/corpus/; crashes are kept in fuzz/regressions/ and fail the command.
    Fuzz(FuzzArgs),
    /// Measures the performance table (DESIGN section 5) and writes it as JSON.
    Bench(BenchArgs),
}

/// The arguments of `tune`.
#[derive(clap::Args)]
struct TuneArgs {
    /// Tuning seeds per candidate (seeds 0..N of the tuning split).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Only these experiments (comma-separated); the others keep their picks.
    #[arg(long, value_delimiter = ',', value_enum)]
    only: Option<Vec<experiment::Experiment>>,
    /// Parallel runs (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Tiny budgets (a smoke test of the command; its picks mean nothing).
    #[arg(long)]
    quick: bool,
    /// Folder of the table of every candidate's scores.
    #[arg(long, default_value = "results/tune")]
    out: PathBuf,
    /// The pick file to write, merged with the picks it holds (default: the project's
    /// `linear-tuned.toml`).
    #[arg(long)]
    picks: Option<PathBuf>,
    /// Scenario override `key=value` for every tuning run (repeatable), validated like the
    /// file, e.g. `--set training.products=f32`; recorded with the picks. The tuning split
    /// and the candidate gains come after it.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

/// The arguments of `budgets`.
#[derive(clap::Args)]
struct BudgetsArgs {
    /// Tuning seeds per method (seeds 0..N of the tuning split).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Only these experiments (comma-separated).
    #[arg(long, value_delimiter = ',', value_enum)]
    only: Option<Vec<experiment::Experiment>>,
    /// Episodes every run trains (default: twice each scenario's budget).
    #[arg(long)]
    episodes: Option<usize>,
    /// Parallel runs (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Tiny budgets (a smoke test of the command; its numbers mean nothing).
    #[arg(long)]
    quick: bool,
    /// Folder of the table (`budgets.md`, `budgets.json`).
    #[arg(long, default_value = "results/budgets")]
    out: PathBuf,
    /// Read the tuning runs in these folders (as `train --tuning` or `reproduce --tuning`
    /// wrote them) instead of training (repeatable).
    #[arg(long)]
    from: Vec<PathBuf>,
}

/// The arguments of `fuzz`.
#[derive(clap::Args)]
struct FuzzArgs {
    /// Minutes per harness.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Only this harness (scenario, checkpoint, params, qp).
    #[arg(long)]
    only: Option<String>,
    /// Harnesses fuzzed at once (default: the machine's cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Write the seed corpora into fuzz/corpus/ instead (after a format changes).
    #[arg(long)]
    write_corpus: bool,
    /// Folder of the record (record.md).
    #[arg(long, default_value = "results/fuzz")]
    out: PathBuf,
}

/// The arguments of `bench`.
#[derive(clap::Args)]
struct BenchArgs {
    /// Fewer repetitions, for a quick look.
    #[arg(long)]
    quick: bool,
    /// Where to write the JSON table (default: results/bench.json).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Only rows whose name starts with this prefix.
    #[arg(long)]
    only: Option<String>,
}

/// The arguments of `reproduce`.
#[derive(clap::Args)]
struct ReproduceArgs {
    /// Tiny budgets: the whole pipeline in well under a minute.
    #[arg(long)]
    quick: bool,
    /// Seeds per experiment and method (seeds 0..N; tuning runs have streams of their own).
    /// Default: each experiment's `evaluation.seeds` (picked by `cargo xtask seeds`'s power
    /// rule), 10 where its scenario has none; 5 with `--quick`, whose tiny budgets only check
    /// the pipeline; 3 with `--study ablations`.
    #[arg(long)]
    seeds: Option<u64>,
    /// Only these experiments (comma-separated: optimality, stability, feasibility).
    #[arg(long, value_delimiter = ',', value_enum)]
    only: Option<Vec<experiment::Experiment>>,
    /// Methods beyond the study's seven to run beside them (comma-separated; today
    /// `amcbf-ctx`, the contextual class-K function), with their rows in the report.
    #[arg(long, value_delimiter = ',', value_parser = extra_method)]
    with: Vec<amcbf_ddpg::Method>,
    /// Parallel runs (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "results")]
    out: PathBuf,
    /// Scenario override `key=value` applied to every experiment (repeatable), validated
    /// like the file, e.g. `--set training.critic=single`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// `main` (the three experiments, every method) or `ablations` (each change switched
    /// off, the paper-exact learner, the linear-gain, slope-bound and horizon sweeps, on
    /// optimality and stability, and with `--only feasibility` the two sweeps on the
    /// second-order car; `ablations.md` and `ablations.json` in the output folder).
    #[arg(long, value_enum, default_value = "main")]
    study: Study,
    /// With `--study ablations`: only these rows (comma-separated names, e.g.
    /// `default,no-walls`).
    #[arg(long, value_delimiter = ',')]
    rows: Option<Vec<String>>,
    /// Print the runs, one `cargo xtask train` command line each (with its output folder),
    /// and exit.
    #[arg(long)]
    plan: bool,
    /// Run only the K-th of N deterministic slices of the plan (e.g. `2/4`); merge the
    /// slices' folders with `cargo xtask report --from`.
    #[arg(long, value_name = "K/N")]
    shard: Option<reproduce::Shard>,
    /// Train every run again, ignoring complete or interrupted run folders in `--out`.
    #[arg(long)]
    fresh: bool,
    /// A tuning run: evaluated on the scenarios' tuning episodes (`evaluation.tuning_seed`),
    /// never on the reported ones (default output folder
    /// `results/tuning`), with random streams of its own (the run seed plus
    /// 1,000,000); the same as `--set evaluation.split=tuning`.
    #[arg(long)]
    tuning: bool,
}

/// The arguments of `answers`.
#[derive(clap::Args)]
struct AnswersArgs {
    /// The summary to decide (default: the one the README's marker names).
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Rewrite the README's table (between its `<!-- answers from FILE -->` and
    /// `<!-- end of answers -->` markers).
    #[arg(long, conflicts_with = "summary")]
    readme: bool,
    /// Print the decided claims as JSON (`{"alpha": .., "experiments": {name: [claim]}}`,
    /// each claim with the keys summary.json gives it) instead of the tables.
    #[arg(long, conflicts_with = "readme")]
    json: bool,
    /// The seed of the effect intervals' bootstrap (descriptive: no verdict or p-value
    /// depends on it).
    #[arg(long, default_value_t = crate::study::claims::BOOTSTRAP_SEED)]
    bootstrap_seed: u64,
}

/// The arguments of `train`.
#[derive(clap::Args)]
struct TrainArgs {
    /// Scenario file.
    #[arg(long)]
    scenario: PathBuf,
    /// Method.
    #[arg(long, value_enum)]
    method: amcbf_ddpg::Method,
    /// Run seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Training episodes (default: the scenario's).
    #[arg(long)]
    episodes: Option<usize>,
    /// Output folder (default: `results/train/<scenario>/<method>/seed-<seed>`); the run's
    /// checkpoint is written there as checkpoint.safetensors. A complete folder of the same
    /// settings is kept; an interrupted one resumes from its checkpoint.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Train again from the start, ignoring what is in the output folder.
    #[arg(long)]
    fresh: bool,
    /// Scenario override `key=value` (repeatable), validated like the file, e.g.
    /// `--set training.critic=single`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// A tuning run: evaluated on the scenarios' tuning episodes (`evaluation.tuning_seed`),
    /// never on the reported ones, with random streams of its own (the run seed plus
    /// 1,000,000); the same as `--set evaluation.split=tuning`.
    #[arg(long)]
    tuning: bool,
}

/// What `reproduce` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Study {
    /// The paper's three experiments.
    Main,
    /// The ablation study.
    Ablations,
}

/// Runs the command line `args` (the first item is the program name) and returns the exit
/// status: 0 on success, 1 on failure, 2 when the input is refused (a bad argument, or a
/// scenario the run cannot be evaluated on).
pub fn main_with<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    match run(cli) {
        Ok(true) => 0,
        Ok(false) => 1,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<Refused>().is_some() {
                2
            } else {
                1
            }
        }
    }
}

/// An input the command refuses outright (exit status 2), e.g. a scenario a trained run cannot
/// be evaluated on; the message names the mismatch.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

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

fn run(cli: Cli) -> anyhow::Result<bool> {
    // Tracing events (one per training episode) go to stderr when RUST_LOG asks for them.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .try_init();
    match cli.command {
        Command::CheckScenario { files } => Ok(check_scenario::run(&files)),
        Command::Reproduce(args) => reproduce_command(args),
        Command::Answers(args) => answers_command(args),
        Command::Report { from, out } => {
            reproduce::report(&from, &out)?;
            Ok(true)
        }
        Command::Evaluate(args) => evaluate_command(args),
        Command::Train(args) => train_command(args),
        Command::Tune(args) => tune_command(args),
        Command::Seeds(opts) => {
            commands::seeds::run(&opts)?;
            Ok(true)
        }
        Command::Budgets(args) => budgets_command(args),
        Command::Fuzz(args) => fuzz_command(args),
        Command::Bench(args) => bench_command(args),
    }
}

/// The `evaluate` command.
fn evaluate_command(opts: commands::train::EvaluateOptions) -> anyhow::Result<bool> {
    let (eval, out) = commands::train::evaluate(&opts)?;
    println!("{}", serde_json::to_string_pretty(&eval)?);
    println!("wrote {}", out.display());
    Ok(true)
}

/// The `tune` command.
fn tune_command(args: TuneArgs) -> anyhow::Result<bool> {
    tune::run(&tune::Options {
        seeds: args.seeds,
        jobs: jobs_or_cores(args.jobs),
        only: args.only,
        quick: args.quick,
        out: args.out,
        picks: args
            .picks
            .unwrap_or_else(|| project_root().join(tune::PICK_FILE)),
        overrides: args.set,
    })?;
    Ok(true)
}

/// The `budgets` command.
fn budgets_command(args: BudgetsArgs) -> anyhow::Result<bool> {
    let from = (!args.from.is_empty()).then_some(args.from);
    let opts = budgets::Options {
        seeds: args.seeds,
        jobs: jobs_or_cores(args.jobs),
        only: args.only,
        quick: args.quick,
        episodes: args.episodes,
        out: args.out,
    };
    budgets::run(&opts, from.as_deref())?;
    Ok(true)
}

/// The `fuzz` command.
fn fuzz_command(args: FuzzArgs) -> anyhow::Result<bool> {
    commands::fuzz::run(&commands::fuzz::Options {
        minutes: args.minutes,
        only: args.only,
        jobs: jobs_or_cores(args.jobs),
        write_corpus: args.write_corpus,
        out: args.out,
    })?;
    Ok(true)
}

/// The `bench` command.
fn bench_command(args: BenchArgs) -> anyhow::Result<bool> {
    let path = args
        .json
        .unwrap_or_else(|| project_root().join("results/bench.json"));
    bench::run(args.quick, args.only.as_deref().unwrap_or(""), &path)?;
    Ok(true)
}

/// The `reproduce` command.
fn reproduce_command(args: ReproduceArgs) -> anyhow::Result<bool> {
    let ReproduceArgs {
        quick,
        seeds,
        only,
        with,
        jobs,
        out,
        set,
        study,
        rows,
        plan,
        shard,
        fresh,
        tuning,
    } = args;
    let (mut set, mut out) = (set, out);
    if tuning {
        set.push(TUNING_SPLIT.to_string());
        if out == Path::new("results") {
            out = PathBuf::from("results/tuning");
        }
    }
    if study == Study::Ablations {
        let seeds = seeds.unwrap_or(ABLATION_SEEDS);
        let jobs = jobs_or_cores(jobs);
        anyhow::ensure!(seeds > 0, "--seeds must be at least 1");
        ablations::run(
            seeds,
            jobs,
            &out,
            &set,
            only.as_deref(),
            rows.as_deref(),
            quick,
        )?;
        return Ok(true);
    }
    // The default study: each experiment at its scenario's `evaluation.seeds`.
    let seeds = seeds.or(quick.then_some(QUICK_SEEDS));
    reproduce::run(&reproduce::Options {
        quick,
        seeds,
        only,
        with,
        jobs,
        out,
        overrides: set,
        plan,
        shard,
        fresh,
    })?;
    Ok(true)
}

/// The `answers` command.
fn answers_command(args: AnswersArgs) -> anyhow::Result<bool> {
    let AnswersArgs {
        summary,
        readme,
        json,
        bootstrap_seed,
    } = args;
    let root = project_root();
    if readme {
        report::answers::rewrite_readme(&root)?;
        println!("wrote {}", root.join("README.md").display());
        return Ok(true);
    }
    let path = match summary {
        Some(p) => p,
        None => report::answers::readme_summary(&root)?,
    };
    if json {
        println!("{}", report::answers::json(&path, bootstrap_seed)?);
    } else {
        print!("{}", report::answers::tables(&path, bootstrap_seed)?);
    }
    Ok(true)
}

/// The `train` command.
fn train_command(args: TrainArgs) -> anyhow::Result<bool> {
    let TrainArgs {
        scenario,
        method,
        seed,
        episodes,
        out,
        fresh,
        mut set,
        tuning,
    } = args;
    let stem = scenario
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario")
        .to_string();
    let out = out.unwrap_or_else(|| {
        project_root().join(format!(
            "results/train/{stem}/{}/seed-{seed}",
            method.name()
        ))
    });
    if tuning {
        set.push(TUNING_SPLIT.to_string());
    }
    if let Some(e) = episodes {
        // A budget is a setting like any other: recorded and fingerprinted.
        set.push(format!("training.episodes={e}"));
    }
    if method == amcbf_ddpg::Method::LinearTuned
        && !set.iter().any(|o| o.starts_with("class_k.tuned_gains"))
    {
        // The pick of `cargo xtask tune` for this scenario, before the user's settings.
        let name = amcbf_envs::Scenario::load(&scenario)
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .name;
        set.insert(0, tune::tuned_override(&name)?);
    }
    let t0 = std::time::Instant::now();
    let (record, outcome) = commands::train::train(&scenario, &set, method, seed, &out, fresh)?;
    let r = record.result();
    println!("{}", serde_json::to_string_pretty(&r.eval)?);
    let how = match outcome {
        runs::Outcome::Reused => "reused the complete run folder".to_string(),
        runs::Outcome::Resumed { from_episode } => {
            format!("resumed from episode {from_episode}")
        }
        runs::Outcome::Trained { why: Some(why) } => {
            format!("trained again, because {why}")
        }
        runs::Outcome::Trained { why: None } => "trained".to_string(),
        runs::Outcome::Copied { from } => format!("copied from {}", from.name()),
    };
    println!(
        "{how}; wall time {:.1} s, {} updates ({} skipped)",
        t0.elapsed().as_secs_f64(),
        r.updates,
        r.skipped_updates
    );
    println!("wrote {}", out.display());
    Ok(true)
}
