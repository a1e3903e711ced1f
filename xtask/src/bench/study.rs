//! The `study.` rows: a study's time against the floor of its updates' arithmetic.
//!
//! A study's `timings.json` gives every run's update count. The floor of one update of each
//! `(experiment, method)` it trained is measured as the `train.update_*.floor_f32` rows measure
//! theirs: a trainer on the run's scenario (built as `reproduce` builds it), trained in for some
//! episodes so that the filter's rows are active as in a run, one policy cycle of its real
//! updates logged (matrix products by shape and layout, QP solves and backward passes with their
//! data) and replayed alone. The study's floor is the sum over its trained runs of their updates
//! times that floor; copied runs train nothing and have none.

use std::collections::BTreeMap;
use std::path::Path;

use amcbf_ddpg::Method;
use anyhow::Context;
use serde::Deserialize;

use super::{trainer, Bench, Floor, Row};
use crate::commands::reproduce;
use crate::study::experiment::Experiment;

/// Training episodes before a trainer's cycle is logged (the actor no longer random).
const TRAINED_IN: usize = 30;

/// `timings.json` as `reproduce` writes it (the keys the floor needs).
#[derive(Deserialize)]
struct Timings {
    wall_seconds: f64,
    jobs: usize,
    runs: Vec<TimedRun>,
}

#[derive(Deserialize)]
struct TimedRun {
    experiment: String,
    method: String,
    outcome: String,
    training_seconds: f64,
    updates: usize,
}

/// `(experiment, method)` to the updates and training seconds of its trained runs.
type Groups = BTreeMap<(Experiment, Method), (usize, f64)>;

/// Whether `b` asks for any row named `study.` and below.
pub(super) fn wanted(b: &Bench) -> bool {
    "study.".starts_with(b.only) || b.only.starts_with("study.")
}

/// Rows `study.floor.<experiment>.<method>` (the floor of one update, us), `study.floor_runs`
/// (the floor of every trained run on one core, us; `ratio`: the runs' own training time over
/// it) and, when the command that wrote `timings.json` trained every run itself, `study.floor_wall`
/// (that floor over the study's jobs; `ratio`: the study's wall time over it).
pub(super) fn study_rows(b: &mut Bench, study: &Path) -> anyhow::Result<()> {
    let path = study.join("timings.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        // The whole bench goes on without a study; asked for by name, the rows need one.
        Err(e) if b.only.is_empty() && e.kind() == std::io::ErrorKind::NotFound => {
            println!(
                "{:<40} (skipped: no study at {}; give one with --study)",
                "study.floor",
                study.display()
            );
            return Ok(());
        }
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let timings: Timings =
        serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))?;
    anyhow::ensure!(
        timings.jobs > 0,
        "{}: jobs = 0: a study ran on at least one job",
        path.display()
    );
    let (groups, every_run_here) = trained_groups(&timings, &path)?;
    let mut floor_s = 0.0;
    let mut training_s = 0.0;
    for (&(experiment, method), &(updates, seconds)) in &groups {
        let name = format!("study.floor.{experiment}.{}", method.name());
        let per_update_us = update_floor(b, experiment, method, &name)?;
        let run_floor = updates as f64 * per_update_us / 1e6;
        println!(
            "{:<40} ({updates} updates: floor {run_floor:.0} s, trained in {seconds:.0} s, {:.2}x)",
            "",
            seconds / run_floor
        );
        floor_s += run_floor;
        training_s += seconds;
    }
    anyhow::ensure!(
        floor_s > 0.0,
        "{}: no trained run with updates",
        path.display()
    );
    push(
        b,
        "study.floor_runs",
        floor_s,
        training_s / floor_s,
        &format!(
            "(the trained runs' {training_s:.0} s over their floor of {floor_s:.0} s on one core)"
        ),
    );
    let on_jobs = floor_s / timings.jobs as f64;
    if every_run_here {
        push(
            b,
            "study.floor_wall",
            on_jobs,
            timings.wall_seconds / on_jobs,
            &format!(
                "(the study's wall time {:.0} s on {} jobs over its floor of {on_jobs:.0} s on them)",
                timings.wall_seconds, timings.jobs
            ),
        );
    } else {
        println!(
            "{:<40} (not measured: some runs were trained by an earlier command, so {} s is not the study's wall time; its floor on {} jobs is {on_jobs:.0} s)",
            "study.floor_wall", timings.wall_seconds, timings.jobs
        );
    }
    Ok(())
}

/// The updates and training seconds of the trained runs of each `(experiment, method)` (copied
/// runs and runs without updates left out), and whether the command that wrote the timings
/// trained every one of them itself (none reused or resumed from an earlier command).
fn trained_groups(timings: &Timings, path: &Path) -> anyhow::Result<(Groups, bool)> {
    let mut groups = Groups::new();
    let mut every_run_here = true;
    for (i, r) in timings.runs.iter().enumerate() {
        let at = || format!("{}: runs[{i}]", path.display());
        let experiment = Experiment::of_name(&r.experiment)
            .with_context(|| format!("{}: unknown experiment '{}'", at(), r.experiment))?;
        let method = Method::parse(&r.method)
            .with_context(|| format!("{}: unknown method '{}'", at(), r.method))?;
        match r.outcome.as_str() {
            "copied" => continue,
            "trained" => {}
            "reused" | "resumed" => every_run_here = false,
            other => anyhow::bail!("{}: unknown outcome '{other}'", at()),
        }
        if r.updates > 0 {
            let g = groups.entry((experiment, method)).or_default();
            g.0 += r.updates;
            g.1 += r.training_seconds;
        }
    }
    Ok((groups, every_run_here))
}

/// The floor of one update of `method` on `experiment` (us), as the row `name`.
fn update_floor(
    b: &mut Bench,
    experiment: Experiment,
    method: Method,
    name: &str,
) -> anyhow::Result<f64> {
    let opts = reproduce::Options::single(experiment, method);
    let spec = reproduce::plan(&opts)?
        .into_iter()
        .find(|s| s.method == method)
        .context("the plan has every method")?;
    let s = &spec.scenario;
    let mut t = trainer(s, method, s.training.warmup_steps)?;
    t.train(if b.quick { 4 } else { TRAINED_IN }, &mut |_| {})?;
    let cycle = s.training.policy_delay;
    let Floor {
        mut products,
        mut qp,
        ..
    } = Floor::log(&mut t, cycle);
    let f32 = s.training.products == amcbf_envs::Products::F32;
    let row = super::measure(name, b.quick, cycle, || {
        if f32 {
            products.run_f32()
        } else {
            products.run_f64()
        }
        qp.run();
    });
    let us = row.median_us;
    b.rows.push(row);
    Ok(us)
}

/// A row of the study's totals (`seconds` as `median_us`), printed with `line`.
fn push(b: &mut Bench, name: &str, seconds: f64, ratio: f64, line: &str) {
    let us = seconds * 1e6;
    println!("{name:<40} {us:>12.0} {:>12} {:>12}  {ratio:.2}x", "", "");
    println!("{:<40} {line}", "");
    b.rows.push(Row {
        name: name.to_string(),
        median_us: us,
        min_us: us,
        max_us: us,
        runs: 1,
        steps_per_s: None,
        ratio: Some(ratio),
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timings(runs: &str) -> Timings {
        serde_json::from_str(&format!(
            r#"{{"wall_seconds": 10.0, "jobs": 2, "quick": false, "runs": [{runs}]}}"#
        ))
        .unwrap()
    }

    fn run(method: &str, outcome: &str, updates: usize) -> String {
        format!(
            r#"{{"experiment": "optimality", "method": "{method}", "seed": 0, "seconds": 1.0, "training_seconds": 2.0, "outcome": "{outcome}", "updates": {updates}}}"#
        )
    }

    #[test]
    fn the_floor_counts_trained_runs_and_not_copies() {
        let t = timings(
            &[
                run("linear", "trained", 100),
                run("linear", "trained", 50),
                run("linear-tuned", "copied", 100),
                run("nominal", "trained", 0),
            ]
            .join(","),
        );
        let (groups, here) = trained_groups(&t, Path::new("t.json")).unwrap();
        assert!(here);
        let keys: Vec<_> = groups.keys().copied().collect();
        assert_eq!(keys, [(Experiment::Optimality, Method::Linear)]);
        assert_eq!(
            groups[&(Experiment::Optimality, Method::Linear)],
            (150, 4.0)
        );
    }

    #[test]
    fn a_reused_run_means_the_wall_time_is_not_the_studys() {
        let t = timings(&[run("linear", "trained", 10), run("amcbf", "reused", 10)].join(","));
        let (groups, here) = trained_groups(&t, Path::new("t.json")).unwrap();
        assert!(!here);
        assert_eq!(groups.len(), 2);
    }

    #[test]
    fn a_bad_entry_is_named_by_its_file_and_index() {
        let t = timings(&[run("linear", "trained", 10), run("lineer", "trained", 10)].join(","));
        let e = trained_groups(&t, Path::new("t.json"))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "t.json: runs[1]: unknown method 'lineer'");
        let t = timings(&run("linear", "done", 10));
        let e = trained_groups(&t, Path::new("t.json"))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "t.json: runs[0]: unknown outcome 'done'");
    }
}
