//! The answers of a study as tables: per experiment, each claim's effect, interval, p-values,
//! the seeds that differ and the verdict. The report and the README's table are both made here
//! (`cargo xtask report --readme` rewrites the README's from the summary its marker names), so
//! that the README cannot drift from the study.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::study::claims::{fmt_p, Claim, Verdict};
use crate::study::declared::Family;
use crate::study::summary::Summary;

/// The README's table sits between this marker, which names the summary it is rendered from
/// (relative to the workspace root), and [`README_END`].
pub(crate) const README_BEGIN: &str = "<!-- answers from ";
/// The end of the README's table.
pub(crate) const README_END: &str = "<!-- end of answers -->";

/// A number as the tables write it: signed, three decimals, two at 10 and above.
fn num(x: f64) -> String {
    if x.abs() >= 10.0 {
        format!("{x:+.2}")
    } else {
        format!("{x:+.3}")
    }
}

/// The effect and interval cells of a claim.
fn effect_cells(c: &Claim) -> (String, String) {
    let effect = c.effect.map_or("n/a".to_string(), num);
    let interval = c.interval.map_or("n/a".to_string(), |[lo, hi]| {
        format!("[{}, {}]", num(lo), num(hi))
    });
    (effect, interval)
}

/// The verdict cell: the word, and for `worse` and `equivalent` the test that decided it.
fn verdict_cell(c: &Claim, alpha: f64) -> String {
    match c.verdict {
        Some(Verdict::Holds) => {
            let within = c.p_equivalence_adjusted.is_some_and(|p| p < alpha);
            if within {
                "**holds** (and within the margin)".to_string()
            } else {
                "**holds**".to_string()
            }
        }
        Some(Verdict::Worse) => format!(
            "**worse** (adjusted p {})",
            c.p_opposite_adjusted.map_or("n/a".to_string(), fmt_p)
        ),
        Some(Verdict::Equivalent) => format!(
            "**equivalent** within ±{} (adjusted p {})",
            c.margin.unwrap_or(0.0),
            c.p_equivalence_adjusted.map_or("n/a".to_string(), fmt_p)
        ),
        Some(Verdict::Undecided) => "undecided".to_string(),
        None => "—".to_string(),
    }
}

/// `k of n`: the seeds whose values differ from the claim's threshold.
fn seeds_cell(c: &Claim) -> String {
    if c.kind == "shape" {
        return "—".to_string();
    }
    format!("{} of {}", c.differing_seeds, c.per_seed.len())
}

/// The primary claims of `experiments` in one table, the experiment in the first column.
pub(crate) fn primary_table(summary: &Summary, experiments: &[String]) -> String {
    let mut t = String::from(
        "| experiment | claim | effect | 95 % interval | p | adjusted p | seeds that differ | verdict |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for e in experiments {
        for c in summary.experiments[e]
            .claims
            .iter()
            .filter(|c| c.family == Family::Primary)
        {
            let (effect, interval) = effect_cells(c);
            t.push_str(&format!(
                "| {e} | {} | {effect} | {interval} | {} | {} | {} | {} |\n",
                c.statement,
                c.p_value.map_or("n/a".to_string(), fmt_p),
                c.p_adjusted.map_or("n/a".to_string(), fmt_p),
                seeds_cell(c),
                verdict_cell(c, summary.claims_file.alpha)
            ));
        }
    }
    t
}

/// The exploratory claims of experiment `e`: their p-values and no verdict.
pub(crate) fn exploratory_table(summary: &Summary, e: &str) -> String {
    let mut t = String::from(
        "| claim | effect | 95 % interval | p | seeds that differ |\n| --- | --- | --- | --- | --- |\n",
    );
    for c in summary.experiments[e]
        .claims
        .iter()
        .filter(|c| c.family == Family::Exploratory)
    {
        let (effect, interval) = effect_cells(c);
        t.push_str(&format!(
            "| `{}`: {} | {effect} | {interval} | {} | {} |\n",
            c.id,
            c.statement,
            c.p_value.map_or("—".to_string(), fmt_p),
            seeds_cell(c)
        ));
    }
    t
}

/// The summary at `path`, its claims decided anew against the declaration in `claims.toml`.
pub(crate) fn decided_summary(path: &Path, bootstrap_seed: u64) -> anyhow::Result<Summary> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut summary: Summary =
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let declaration = crate::study::declared::project()?;
    crate::study::claims::decide(&mut summary, &declaration, bootstrap_seed)?;
    Ok(summary)
}

/// The claims of the summary at `path`, decided anew, as JSON: the declared `alpha` and each
/// experiment's claims with the keys `summary.json` gives them.
pub(crate) fn json(path: &Path, bootstrap_seed: u64) -> anyhow::Result<String> {
    let summary = decided_summary(path, bootstrap_seed)?;
    let experiments: serde_json::Map<String, serde_json::Value> = experiments_of(&summary)
        .into_iter()
        .map(|e| {
            let claims = serde_json::to_value(&summary.experiments[&e].claims)?;
            Ok((e, claims))
        })
        .collect::<Result<_, serde_json::Error>>()?;
    Ok(serde_json::to_string_pretty(&serde_json::json!({
        "alpha": summary.claims_file.alpha,
        "experiments": experiments,
    }))?)
}

/// The summary the README's answers marker names (relative to `root`).
pub(crate) fn readme_summary(root: &Path) -> anyhow::Result<PathBuf> {
    let path = root.join("README.md");
    let readme =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let (_, rel) = marker(&readme)?
        .with_context(|| format!("{}: no `{README_BEGIN}...-->` marker", path.display()))?;
    Ok(root.join(rel))
}

/// The answers marker of `readme`: where it starts and the summary it names.
fn marker(readme: &str) -> anyhow::Result<Option<(usize, String)>> {
    let Some(begin) = readme.find(README_BEGIN) else {
        return Ok(None);
    };
    let line = readme[begin..].lines().next().unwrap_or("");
    let rel = line[README_BEGIN.len()..]
        .trim_end()
        .strip_suffix("-->")
        .context("README: the answers marker must end with -->")?
        .trim();
    Ok(Some((begin, rel.to_string())))
}

/// Every experiment's answers in `summary` (decided anew): the primary table, then each
/// experiment's exploratory claims.
pub(crate) fn tables(path: &Path, bootstrap_seed: u64) -> anyhow::Result<String> {
    let summary = decided_summary(path, bootstrap_seed)?;
    let experiments = experiments_of(&summary);
    let mut out = format!(
        "Decided against claims.toml (FNV-1a {}), alpha {}, on {}\n\n{}",
        summary.claims_file.file_hash,
        summary.claims_file.alpha,
        path.display(),
        primary_table(&summary, &experiments)
    );
    for e in &experiments {
        out.push_str(&format!(
            "\n{e}, exploratory:\n\n{}",
            exploratory_table(&summary, e)
        ));
    }
    Ok(out)
}

/// The experiments of `summary`, in report order.
fn experiments_of(summary: &Summary) -> Vec<String> {
    crate::study::experiment::Experiment::ALL
        .iter()
        .map(|e| e.name().to_string())
        .filter(|e| summary.experiments.contains_key(e))
        .collect()
}

/// The README's answers block rendered anew: the marker line, the table of the summary it
/// names, and the end marker. `None` when `readme` has no marker.
pub(crate) fn readme_block(
    readme: &str,
    root: &Path,
) -> anyhow::Result<Option<(usize, usize, String)>> {
    let Some((begin, rel)) = marker(readme)? else {
        return Ok(None);
    };
    let line = readme[begin..].lines().next().unwrap_or("");
    let after = begin + line.len();
    let end = readme[after..]
        .find(README_END)
        .map(|i| after + i + README_END.len())
        .with_context(|| format!("README: no `{README_END}` after the answers marker"))?;
    let summary = decided_summary(&root.join(&rel), crate::study::claims::BOOTSTRAP_SEED)?;
    let block = format!(
        "{line}\n{}{README_END}",
        primary_table(&summary, &experiments_of(&summary))
    );
    Ok(Some((begin, end, block)))
}

/// Rewrites the README's answers block from the summary its marker names.
pub(crate) fn rewrite_readme(root: &Path) -> anyhow::Result<()> {
    let path = root.join("README.md");
    let readme =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let (begin, end, block) = readme_block(&readme, root)?
        .with_context(|| format!("{}: no `{README_BEGIN}...-->` marker", path.display()))?;
    let new = format!("{}{block}{}", &readme[..begin], &readme[end..]);
    crate::output::write_atomic(&path, &new)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_readme_table_is_what_the_committed_study_renders() {
        let root = crate::workspace::project_root();
        let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
        let (begin, end, block) = readme_block(&readme, &root)
            .unwrap()
            .expect("README.md has an answers marker");
        assert_eq!(
            &readme[begin..end],
            block,
            "README.md's answers differ from the study: run `cargo xtask answers --readme`"
        );
        // One number edited in the table is caught: the first digit of its first p-value row.
        let row = readme[begin..end].lines().nth(3).expect("a table row");
        let digit = row.find(|c: char| c.is_ascii_digit()).expect("a number");
        let mut edited = readme.clone();
        let at = begin + readme[begin..].find(row).unwrap() + digit;
        let old = edited.as_bytes()[at];
        let new = if old == b'9' { "1" } else { "9" };
        edited.replace_range(at..at + 1, new);
        let (b2, e2, again) = readme_block(&edited, &root).unwrap().unwrap();
        assert_ne!(&edited[b2..e2], again);
    }
}
