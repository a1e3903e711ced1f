//! `cargo xtask reproduce [--quick] [--seeds N] [--only EXP,...] [--jobs N] [--out DIR]`: every
//! method on every experiment across seeds, in parallel; then `summary.json`, `summary.csv`,
//! `timings.json`, the figures and `report.md`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use amcbf_ddpg::Method;
use amcbf_envs::{EpisodeRecord, Scenario};
use anyhow::{bail, Context};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::{json, Value};

use crate::output::write_atomic;
use crate::train::{train, write_run, Finished};

/// The experiments, in report order.
pub(crate) const EXPERIMENTS: [&str; 3] = ["optimality", "stability", "feasibility"];

/// The metrics of `summary.json`, in table order.
pub(crate) const METRICS: [&str; 13] = [
    "success_rate",
    "collision_rate",
    "trapped_rate",
    "stalled_rate",
    "final_distance",
    "stuck_rate",
    "infeasible_rate",
    "infeasible_steps",
    "mean_return",
    "path_length",
    "time_to_goal",
    "min_barrier",
    "out_of_arena_rate",
];

/// Options of the command.
pub(crate) struct Options {
    pub(crate) quick: bool,
    pub(crate) seeds: u64,
    pub(crate) only: Option<Vec<String>>,
    pub(crate) jobs: Option<usize>,
    pub(crate) out: PathBuf,
    /// Scenario overrides `key=value`, applied to every experiment.
    pub(crate) overrides: Vec<String>,
}

/// One finished run.
pub(crate) struct Run {
    pub(crate) experiment: String,
    pub(crate) method: Method,
    pub(crate) seed: u64,
    pub(crate) finished: Finished,
    pub(crate) seconds: f64,
}

/// The tiny budgets of `--quick`: a smoke run of the whole pipeline in well under a minute.
pub(crate) fn quick(mut s: Scenario) -> Scenario {
    s.training.episodes = 3;
    s.training.warmup_steps = 64;
    s.training.batch_size = 16;
    s.training.hidden = vec![32, 32];
    s.training.update_every = 8;
    s.episode.max_steps = s.episode.max_steps.min(60);
    s.evaluation.episodes = 3;
    s.training.eval_every = 1;
    s
}

fn value_of(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// Resamples of the percentile bootstrap.
const BOOTSTRAP_RESAMPLES: usize = 2000;

/// The 95 % percentile-bootstrap interval of the mean over seeds, from a generator with a fixed
/// seed (so `summary.json` is reproducible). One seed gives the point itself.
pub(crate) fn bootstrap_ci95(xs: &[f64]) -> [f64; 2] {
    use rand::{Rng, SeedableRng};
    let n = xs.len();
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x5eed_c195);
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| (0..n).map(|_| xs[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (BOOTSTRAP_RESAMPLES - 1) as f64).round()) as usize];
    [at(0.025), at(0.975)]
}

/// `{mean, std, ci95, per_seed}` of one metric over seeds (`null` entries where undefined, e.g.
/// the path length of a method that never reached the goal; the statistics are then over the
/// seeds where it is defined).
fn aggregate(values: &[Option<f64>]) -> Value {
    let defined: Vec<f64> = values.iter().flatten().copied().collect();
    let (mean, std, ci) = if defined.is_empty() {
        (None, None, None)
    } else {
        let (m, s) = mean_std(&defined);
        (Some(m), Some(s), Some(bootstrap_ci95(&defined)))
    };
    json!({ "mean": mean, "std": std, "ci95": ci, "per_seed": values })
}

pub(crate) fn run(opts: &Options) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let root = crate::project_root();
    let experiments: Vec<&str> = match &opts.only {
        None => EXPERIMENTS.to_vec(),
        Some(list) => {
            for e in list {
                if !EXPERIMENTS.contains(&e.as_str()) {
                    bail!(
                        "--only: unknown experiment '{e}' (known: {})",
                        EXPERIMENTS.join(", ")
                    );
                }
            }
            EXPERIMENTS
                .iter()
                .copied()
                .filter(|e| list.iter().any(|l| l == e))
                .collect()
        }
    };
    if opts.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let mut scenarios = BTreeMap::new();
    for e in &experiments {
        let path = root.join(format!("scenarios/{e}.toml"));
        let s = Scenario::load_with_overrides(&path, &opts.overrides)
            .map_err(|err| anyhow::anyhow!("{err}"))?;
        scenarios.insert(e.to_string(), if opts.quick { quick(s) } else { s });
    }
    let mut jobs_list = Vec::new();
    for e in &experiments {
        for method in Method::ALL {
            for seed in 0..opts.seeds {
                jobs_list.push((e.to_string(), method, seed));
            }
        }
    }
    let jobs = opts
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("building the job pool")?;
    let multi = MultiProgress::new();
    let overall = multi.add(ProgressBar::new(jobs_list.len() as u64));
    overall.set_style(
        ProgressStyle::with_template("overall [{bar:30}] {pos}/{len} runs, {elapsed}")
            .expect("static template")
            .progress_chars("=> "),
    );
    let style = ProgressStyle::with_template("  {prefix:32} [{bar:20}] {pos}/{len} {msg}")
        .expect("static template")
        .progress_chars("=> ");
    let results: Vec<anyhow::Result<Run>> = pool.install(|| {
        jobs_list
            .par_iter()
            .map(|(e, method, seed)| {
                let s = &scenarios[e];
                let bar = multi.insert_before(
                    &overall,
                    ProgressBar::new(if *method == Method::Nominal {
                        0
                    } else {
                        s.training.episodes as u64
                    }),
                );
                bar.set_style(style.clone());
                bar.set_prefix(format!("{e}/{}/seed-{seed}", method.name()));
                let t = Instant::now();
                let finished = train(
                    s,
                    *method,
                    *seed,
                    None,
                    &crate::train::Checkpointing::default(),
                    &mut |p| {
                        bar.set_position(p.done as u64);
                        bar.set_message(format!("return {:.0}", p.last.ret));
                    },
                )?;
                let dir = opts
                    .out
                    .join(format!("runs/{e}/{}/seed-{seed}", method.name()));
                write_run(&dir, s, *method, *seed, &finished)?;
                bar.finish_and_clear();
                overall.inc(1);
                Ok(Run {
                    experiment: e.clone(),
                    method: *method,
                    seed: *seed,
                    finished,
                    seconds: t.elapsed().as_secs_f64(),
                })
            })
            .collect()
    });
    overall.finish_and_clear();
    let runs: Vec<Run> = results.into_iter().collect::<anyhow::Result<_>>()?;
    let summary = summarize(&experiments, &scenarios, &runs, opts.seeds);
    write_atomic(
        &opts.out.join("summary.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    write_atomic(
        &opts.out.join("summary.csv"),
        &summary_csv(&summary, &experiments),
    )?;
    let figures = crate::figures::draw_all(
        &opts.out.join("figures"),
        &experiments,
        &scenarios,
        &runs,
        &summary,
    )?;
    let wall = t0.elapsed().as_secs_f64();
    let timings = json!({
        "wall_seconds": wall,
        "jobs": jobs,
        "quick": opts.quick,
        "runs": runs.iter().map(|r| json!({
            "experiment": r.experiment, "method": r.method.name(), "seed": r.seed,
            "seconds": r.seconds, "updates": r.finished.output.updates,
        })).collect::<Vec<_>>(),
    });
    write_atomic(
        &opts.out.join("timings.json"),
        &serde_json::to_string_pretty(&timings)?,
    )?;
    let report = crate::report::render(
        &experiments,
        &scenarios,
        &summary,
        &figures,
        opts,
        wall,
        jobs,
    );
    write_atomic(&opts.out.join("report.md"), &report)?;
    let claims: Vec<(String, bool)> = experiments
        .iter()
        .flat_map(|e| {
            summary["experiments"][e]["claims"]
                .as_array()
                .cloned()
                .unwrap_or_default()
        })
        .map(|c| {
            (
                c["id"].as_str().unwrap_or("").to_string(),
                c["holds"].as_bool().unwrap_or(false),
            )
        })
        .collect();
    let held = claims.iter().filter(|c| c.1).count();
    println!(
        "reproduce: {} runs ({} experiments x {} methods x {} seeds) in {wall:.1} s on {jobs} jobs; {held}/{} claims hold; report: {}",
        runs.len(),
        experiments.len(),
        Method::ALL.len(),
        opts.seeds,
        claims.len(),
        opts.out.join("report.md").display()
    );
    Ok(())
}

fn run_of<'a>(runs: &'a [Run], e: &str, m: Method, seed: u64) -> &'a Run {
    runs.iter()
        .find(|r| r.experiment == e && r.method == m && r.seed == seed)
        .expect("every run finished")
}

/// `summary.json`: no times or dates, so it is identical for repeated runs and any `--jobs`.
fn summarize(
    experiments: &[&str],
    scenarios: &BTreeMap<String, Scenario>,
    runs: &[Run],
    seeds: u64,
) -> Value {
    let z = crate::reproduce_grid();
    let mut exps = serde_json::Map::new();
    let mut amcbf_k = serde_json::Map::new();
    let mut linear_by = serde_json::Map::new();
    let mut all_fns = serde_json::Map::new();
    for e in experiments {
        let mut methods = serde_json::Map::new();
        for m in Method::ALL {
            let evals: Vec<Value> = (0..seeds)
                .map(|s| {
                    serde_json::to_value(&run_of(runs, e, m, s).finished.output.eval)
                        .expect("metrics serialise")
                })
                .collect();
            let mut eval = serde_json::Map::new();
            for metric in METRICS {
                let vals: Vec<Option<f64>> = evals.iter().map(|v| value_of(&v[metric])).collect();
                eval.insert(metric.to_string(), aggregate(&vals));
            }
            let curves: Vec<Vec<f64>> = (0..seeds)
                .map(|s| {
                    run_of(runs, e, m, s)
                        .finished
                        .output
                        .episodes
                        .iter()
                        .map(|l| l.ret)
                        .collect()
                })
                .collect();
            // The learning curve: evaluation success every `training.eval_every` episodes.
            let learning: Vec<Value> = (0..seeds)
                .map(|s| {
                    let c = &run_of(runs, e, m, s).finished.output.curve;
                    json!({
                        "episode": c.iter().map(|p| p.episode).collect::<Vec<_>>(),
                        "success_rate": c.iter().map(|p| p.eval.success_rate).collect::<Vec<_>>(),
                        "collision_rate": c.iter().map(|p| p.eval.collision_rate).collect::<Vec<_>>(),
                    })
                })
                .collect();
            methods.insert(
                m.name().to_string(),
                json!({ "eval": eval, "training_returns": curves, "learning_curve": learning }),
            );
        }
        let s = &scenarios[*e];
        let gains = &s.class_k.linear_gains;
        linear_by.insert(
            e.to_string(),
            json!(gains
                .iter()
                .map(|g| z.iter().map(|v| g * v).collect::<Vec<_>>())
                .collect::<Vec<_>>()),
        );
        let learned: Vec<Vec<Vec<f64>>> = (0..seeds)
            .map(|sd| {
                run_of(runs, e, Method::Amcbf, sd)
                    .finished
                    .class_k_samples
                    .clone()
            })
            .collect();
        amcbf_k.insert(
            e.to_string(),
            json!(learned.iter().map(|fns| fns[0].clone()).collect::<Vec<_>>()),
        );
        all_fns.insert(e.to_string(), json!(learned));
        let claims =
            crate::claims::evaluate(e, &Value::Object(methods.clone()), &learned, gains, &z);
        exps.insert(
            e.to_string(),
            json!({ "methods": methods, "claims": claims }),
        );
    }
    let first_gain = experiments
        .first()
        .map_or(1.0, |e| scenarios[*e].class_k.linear_gains[0]);
    json!({
        "seeds": seeds,
        "methods": Method::ALL.iter().map(|m| m.name()).collect::<Vec<_>>(),
        "experiments": exps,
        "class_k": {
            "z": z,
            "linear": z.iter().map(|v| first_gain * v).collect::<Vec<_>>(),
            "linear_by_experiment": linear_by,
            "amcbf": amcbf_k,
            "amcbf_all_functions": all_fns,
        },
    })
}

fn summary_csv(summary: &Value, experiments: &[&str]) -> String {
    let mut csv = String::from("experiment,method,metric,mean,std,per_seed\n");
    let fmt = |v: &Value| v.as_f64().map_or(String::new(), |x| x.to_string());
    for e in experiments {
        for m in Method::ALL {
            for metric in METRICS {
                let a = &summary["experiments"][e]["methods"][m.name()]["eval"][metric];
                let per: Vec<String> = a["per_seed"]
                    .as_array()
                    .map(|v| v.iter().map(fmt).collect())
                    .unwrap_or_default();
                csv.push_str(&format!(
                    "{e},{},{metric},{},{},{}\n",
                    m.name(),
                    fmt(&a["mean"]),
                    fmt(&a["std"]),
                    per.join(";")
                ));
            }
        }
    }
    csv
}

/// The evaluation episodes of one run (for the trajectory figures).
pub(crate) fn episodes_of<'a>(
    runs: &'a [Run],
    e: &str,
    m: Method,
    seed: u64,
) -> &'a [EpisodeRecord] {
    &run_of(runs, e, m, seed).finished.output.eval_episodes
}

/// Where a path sits relative to the output folder, for links in the report.
pub(crate) fn relative(path: &Path, base: &Path) -> String {
    path.strip_prefix(base)
        .unwrap_or(path)
        .display()
        .to_string()
}
