//! Project commands, run as `cargo xtask <command>` (see `.cargo/config.toml`).

mod ablations;
mod bench;
mod check_scenario;
mod claims;
mod figures;
mod output;
mod report;
mod reproduce;
mod train;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// The tape allocates one matrix per recorded node; mimalloc keeps those pages instead of
/// returning and re-faulting them on every update as glibc's malloc does.
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(name = "xtask", about = "amcbf project commands")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Reproduces the paper's three experiments across seeds, with figures and a report.
    Reproduce {
        /// Tiny budgets: the whole pipeline in well under a minute.
        #[arg(long)]
        quick: bool,
        /// Seeds per experiment and method (seeds 0..N; tuning used seeds 100 and up).
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        /// Only these experiments (comma-separated: optimality, stability, feasibility).
        #[arg(long, value_delimiter = ',')]
        only: Option<Vec<String>>,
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
        /// off, the paper-exact learner, the linear-gain sweep and H = 0, on optimality and
        /// stability; `ablations.md` and `ablations.json` in the output folder).
        #[arg(long, value_enum, default_value = "main")]
        study: Study,
        /// With `--study ablations`: only these rows (comma-separated names, e.g.
        /// `default,no-walls`).
        #[arg(long, value_delimiter = ',')]
        rows: Option<Vec<String>>,
    },
    /// Validates scenario files: exit 0 when all are valid, else one line per problem.
    CheckScenario {
        /// Scenario files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Trains (or, for `nominal`, only evaluates) one run and writes its files.
    Train {
        /// Scenario file.
        #[arg(long)]
        scenario: PathBuf,
        /// Method.
        #[arg(long, value_enum)]
        method: train::MethodArg,
        /// Run seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Training episodes (default: the scenario's).
        #[arg(long)]
        episodes: Option<usize>,
        /// Output folder (default: `results/train/<scenario>/<method>/seed-<seed>`); the run's
        /// checkpoint is written there as checkpoint.json.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Resume from a checkpoint written by an earlier run of the same command.
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Scenario override `key=value` (repeatable), validated like the file, e.g.
        /// `--set training.critic=single`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Measures the performance table (DESIGN section 5) and writes it as JSON.
    Bench {
        /// Fewer repetitions, for a quick look.
        #[arg(long)]
        quick: bool,
        /// Where to write the JSON table (default: results/bench.json).
        #[arg(long)]
        json: Option<PathBuf>,
        /// Only rows whose name starts with this prefix.
        #[arg(long)]
        only: Option<String>,
    },
}

/// What `reproduce` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Study {
    /// The paper's three experiments.
    Main,
    /// The ablation study.
    Ablations,
}

/// The grid on which trained class-K functions are sampled for figures and `summary.json`.
pub(crate) fn reproduce_grid() -> Vec<f64> {
    (0..=40).map(|k| -1.0 + 0.1 * k as f64).collect()
}

/// The workspace root, found from this crate's manifest directory.
pub(crate) fn project_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace root")
        .to_path_buf()
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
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
        Command::Reproduce {
            quick,
            seeds,
            only,
            jobs,
            out,
            set,
            study,
            rows,
        } => {
            if study == Study::Ablations {
                let jobs = jobs
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
                    .max(1);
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
            reproduce::run(&reproduce::Options {
                quick,
                seeds,
                only,
                jobs,
                out,
                overrides: set,
            })?;
            Ok(true)
        }
        Command::Train {
            scenario,
            method,
            seed,
            episodes,
            out,
            resume,
            set,
        } => {
            let stem = scenario
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("scenario")
                .to_string();
            let method = amcbf_ddpg::Method::from(method);
            let out = out.unwrap_or_else(|| {
                project_root().join(format!(
                    "results/train/{stem}/{}/seed-{seed}",
                    method.name()
                ))
            });
            let t0 = std::time::Instant::now();
            let r = train::run(&scenario, &set, method, seed, episodes, &out, resume)?;
            println!("{}", serde_json::to_string_pretty(&r.output.eval)?);
            println!(
                "wall time {:.1} s, {} updates ({} skipped)",
                t0.elapsed().as_secs_f64(),
                r.output.updates,
                r.output.skipped_updates
            );
            println!("wrote {}", out.display());
            Ok(true)
        }
        Command::Bench { quick, json, only } => {
            let path = json.unwrap_or_else(|| project_root().join("results/bench.json"));
            bench::run(quick, only.as_deref().unwrap_or(""), &path)?;
            Ok(true)
        }
    }
}
