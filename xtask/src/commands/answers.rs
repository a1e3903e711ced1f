//! `cargo xtask answers`: the declared claims decided on a `summary.json`, printed as tables or
//! JSON, or the README's answers table rewritten (the decision and the rendering are in
//! `crate::report::answers`).

use std::path::PathBuf;

/// The arguments of `answers`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// The summary to decide (default: the one the README's marker names).
    #[arg(long)]
    pub(crate) summary: Option<PathBuf>,
    /// Rewrite the README's table (between its `<!-- answers from FILE -->` and
    /// `<!-- end of answers -->` markers).
    #[arg(long, conflicts_with = "summary")]
    pub(crate) readme: bool,
    /// Print the decided claims as JSON (`{"alpha": .., "experiments": {name: [claim]}}`,
    /// each claim with the keys summary.json gives it) instead of the tables.
    #[arg(long, conflicts_with = "readme")]
    pub(crate) json: bool,
    /// The seed of the effect intervals' bootstrap (descriptive: no verdict or p-value
    /// depends on it).
    #[arg(long, default_value_t = crate::study::claims::BOOTSTRAP_SEED)]
    pub(crate) bootstrap_seed: u64,
}

/// The `answers` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    let Args {
        summary,
        readme,
        json,
        bootstrap_seed,
    } = args;
    let root = crate::workspace::project_root();
    if readme {
        crate::report::answers::rewrite_readme(&root)?;
        println!("wrote {}", root.join("README.md").display());
        return Ok(true);
    }
    let path = match summary {
        Some(p) => p,
        None => crate::report::answers::readme_summary(&root)?,
    };
    if json {
        println!("{}", crate::report::answers::json(&path, bootstrap_seed)?);
    } else {
        print!("{}", crate::report::answers::tables(&path, bootstrap_seed)?);
    }
    Ok(true)
}
