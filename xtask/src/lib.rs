//! Project commands, run as `cargo xtask <command>` (see `.cargo/config.toml`). The command
//! line is a library too, so that the workspace's end-to-end tests drive the very same parser
//! and commands in process: [`main_with`].

mod bench;
mod commands;
mod output;
mod report;
mod study;
mod workspace;

use commands::{budgets, check_scenario, reproduce, tune};

use std::path::PathBuf;

/// `--jobs`, or every core when it is not given; at least 1.
pub(crate) fn jobs_or_cores(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1)
}

/// Seeds per method of the default study (the study protocol).
pub(crate) const STUDY_SEEDS: u64 = 10;
/// The override of `--tuning`: evaluate on the tuning episodes, with tuning random streams.
pub(crate) const TUNING_SPLIT: &str = "evaluation.split=tuning";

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
    Reproduce(reproduce::Args),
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
    Answers(commands::answers::Args),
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
    Train(commands::train::Args),
    /// Picks the gains of the `linear-tuned` baseline: trains it at every candidate gain on the
    /// tuning split and writes the best to `linear-tuned.toml` (xtask/src/commands/tune.rs).
    Tune(tune::Args),
    /// Measures each experiment's training budget by the study's level rule: `amcbf`,
    /// `linear-tuned` and `shielded` at a long budget on the tuning split, and the episode at
    /// which each run's curve reached the level of its second half (xtask/src/commands/budgets.rs).
    Budgets(budgets::Args),
    /// Picks each experiment's number of seeds by a power rule on a tuning pilot
    /// (xtask/src/commands/seeds.rs): per primary claim, the fewest seeds at which resamples of
    /// the pilot's per-seed differences are decided with the asked power; `seeds.md` and
    /// `seeds.json` in `--out`.
    Seeds(commands::seeds::Options),
    /// Fuzzes the inputs users and files give the crates (scenario files, checkpoints,
    /// params.json, QP problems) with AFL++ (needs `cargo install cargo-afl`), each harness from
    /// its corpus in fuzz/corpus/; crashes are kept in fuzz/regressions/ and fail the command.
    Fuzz(commands::fuzz::Args),
    /// Measures the performance table (DESIGN section 5) and writes it as JSON.
    Bench(bench::Args),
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

fn run(cli: Cli) -> anyhow::Result<bool> {
    // Tracing events (one per training episode) go to stderr when RUST_LOG asks for them.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .try_init();
    match cli.command {
        Command::CheckScenario { files } => Ok(check_scenario::run(&files)),
        Command::Reproduce(args) => reproduce::command(args),
        Command::Answers(args) => commands::answers::command(args),
        Command::Report { from, out } => {
            reproduce::report(&from, &out)?;
            Ok(true)
        }
        Command::Evaluate(args) => commands::train::evaluate_command(args),
        Command::Train(args) => commands::train::command(args),
        Command::Tune(args) => tune::command(args),
        Command::Seeds(opts) => {
            commands::seeds::run(&opts)?;
            Ok(true)
        }
        Command::Budgets(args) => budgets::command(args),
        Command::Fuzz(args) => commands::fuzz::command(args),
        Command::Bench(args) => bench::command(args),
    }
}
