//! Project commands, run as `cargo xtask <command>` (see `.cargo/config.toml`).

mod bench;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "xtask", about = "amcbf project commands")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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

/// The workspace root, found from this crate's manifest directory.
pub(crate) fn project_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace root")
        .to_path_buf()
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Bench { quick, json, only } => {
            let path = json.unwrap_or_else(|| project_root().join("results/bench.json"));
            bench::run(quick, only.as_deref().unwrap_or(""), &path)
        }
    }
}
