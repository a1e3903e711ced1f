//! `cargo xtask budgets`: each experiment's training budget from the study's plateau rule,
//! measured on tuning seeds.
//!
//! The learners a budget must serve ([`METHODS`]) train on the tuning split (random streams
//! and evaluation episodes of their own, never the reported ones) at a long budget
//! (`--episodes`, by default twice the scenario's). Each run's success curve gives the episode
//! from which it stayed levelled off ([`crate::verdict::plateau_episode`]: the mean of its last
//! [`LAST_CHECKPOINTS`] checkpoints moving by less than [`PLATEAU_PER_100`] per 100 episodes).
//! The suggested budget is the smallest multiple of 100 at or above the latest of those
//! episodes ([`suggested`]); runs that never levelled off are counted beside it, since no
//! budget the runs reached can be said to serve them. The table goes to `budgets.md` and
//! `budgets.json`; the scenario files are not rewritten (their `training.episodes` comments
//! cite the measurement).

use std::path::PathBuf;
use std::time::Instant;

use amcbf_ddpg::Method;
use amcbf_envs::Scenario;
use anyhow::Context;
use serde_json::json;

use crate::experiment::{self, Experiment};
use crate::output::write_atomic;
use crate::summary::{LAST_CHECKPOINTS, PLATEAU_PER_100};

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

/// Trains every learner of [`METHODS`] on the tuning seeds of each chosen experiment and writes
/// the table.
pub(crate) fn run(opts: &Options) -> anyhow::Result<()> {
    anyhow::ensure!(opts.seeds > 0, "--seeds must be at least 1");
    if let Some(n) = opts.episodes {
        anyhow::ensure!(n > 0, "--episodes must be at least 1");
    }
    let t0 = Instant::now();
    let root = crate::workspace::project_root();
    let commit = crate::thresholds::commit(&root);
    let mut plans: Vec<(Experiment, usize, usize, Scenario)> = Vec::new();
    for e in experiment::chosen(opts.only.as_deref()) {
        let path = root.join(e.scenario_file());
        let name = load(&path, &[])?.name;
        let mut overrides = vec![
            crate::TUNING_SPLIT.to_string(),
            crate::tune::tuned_override(&name)?,
        ];
        if opts.quick {
            overrides.extend(crate::runs::quick_overrides(&path)?);
        }
        let base = load(&path, &overrides)?;
        let episodes = opts.episodes.unwrap_or(2 * base.training.episodes);
        overrides.push(format!("training.episodes={episodes}"));
        plans.push((
            e,
            base.training.episodes,
            episodes,
            load(&path, &overrides)?,
        ));
    }
    let runs: Vec<(&Scenario, Method, u64, String)> = plans
        .iter()
        .flat_map(|(e, _, _, s)| {
            METHODS.into_iter().flat_map(move |m| {
                (0..opts.seeds)
                    .map(move |seed| (s, m, seed, format!("{e} {} seed {seed}", m.name())))
            })
        })
        .collect();
    let curves = crate::tune::learning_curves("budgets", opts.jobs, &runs)?;
    let mut md = format!(
        "# Training budgets from the plateau rule (as generated)\n\nProduced by `cargo xtask \
         budgets`: {} on tuning seeds 0 to {} (the tuning split: random streams and evaluation \
         episodes of their own), each at a long budget. `plateau from`: the episode from which \
         each seed's success curve stayed levelled off (the mean of its last {LAST_CHECKPOINTS} \
         checkpoints moving by less than {PLATEAU_PER_100} per 100 episodes against the \
         {LAST_CHECKPOINTS} before), `-` where it never did. The suggested budget is the \
         smallest multiple of 100 at or above the latest plateau of the experiment's runs. \
         Commit {commit}; wall time {:.0} s on {} jobs.\n\n\
         | experiment | trained | method | plateau from | last-5 success | scenario budget | suggested |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
        METHODS.map(|m| format!("`{}`", m.name())).join(", "),
        opts.seeds - 1,
        t0.elapsed().as_secs_f64(),
        opts.jobs
    );
    let mut table = Vec::new();
    let mut k = 0;
    for (e, budget, episodes, s) in &plans {
        let every = s.training.eval_every;
        let mut all = Vec::new();
        let mut rows = Vec::new();
        for m in METHODS {
            let mut plateaus = Vec::new();
            let mut last = Vec::new();
            for _ in 0..opts.seeds {
                let success: Vec<f64> = curves[k].iter().map(|p| p.eval.success_rate).collect();
                k += 1;
                plateaus.push(crate::verdict::plateau_episode(
                    &success,
                    every,
                    LAST_CHECKPOINTS,
                    PLATEAU_PER_100,
                ));
                let tail = &success[success.len().saturating_sub(LAST_CHECKPOINTS)..];
                last.push((!tail.is_empty()).then(|| tail.iter().sum::<f64>() / tail.len() as f64));
            }
            all.extend(plateaus.iter().copied());
            rows.push((m, plateaus, last));
        }
        let pick = suggested(&all);
        let never = all.iter().filter(|p| p.is_none()).count();
        let pick_cell = match pick {
            Some(p) if never == 0 => p.to_string(),
            Some(p) => format!("{p} ({never} of {} runs never levelled off)", all.len()),
            None => format!("- (no run levelled off within {episodes})"),
        };
        for (i, (m, plateaus, last)) in rows.iter().enumerate() {
            let cell = |xs: Vec<String>| xs.join(" ");
            md.push_str(&format!(
                "| {e} | {episodes} | {} | {} | {} | {} | {} |\n",
                m.name(),
                cell(
                    plateaus
                        .iter()
                        .map(|p| p.map_or("-".into(), |p| p.to_string()))
                        .collect()
                ),
                cell(
                    last.iter()
                        .map(|x| x.map_or("-".into(), |x| format!("{x:.3}")))
                        .collect()
                ),
                if i == 0 {
                    budget.to_string()
                } else {
                    String::new()
                },
                if i == 0 {
                    pick_cell.clone()
                } else {
                    String::new()
                },
            ));
            table.push(json!({
                "experiment": e.to_string(),
                "method": m.name(),
                "episodes": episodes,
                "plateau_episode": plateaus,
                "last_checkpoints_success": last,
            }));
        }
        table.push(json!({
            "experiment": e.to_string(),
            "scenario_budget": budget,
            "suggested": pick,
            "never_levelled": never,
        }));
    }
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    write_atomic(&opts.out.join("budgets.md"), &md)?;
    let doc = json!({ "commit": commit, "seeds": opts.seeds, "quick": opts.quick, "rows": table });
    write_atomic(
        &opts.out.join("budgets.json"),
        &(serde_json::to_string_pretty(&doc)? + "\n"),
    )?;
    println!(
        "budgets: {} runs in {:.1} s on {} jobs; table: {}",
        runs.len(),
        t0.elapsed().as_secs_f64(),
        opts.jobs,
        opts.out.join("budgets.md").display()
    );
    Ok(())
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
