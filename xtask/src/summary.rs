//! From run folders to `summary.json`, `summary.csv`, the figures and `report.md`: the one path
//! shared by `reproduce` (its own folders) and `report --from` (folders made anywhere), so both
//! give the same `summary.json` for the same runs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use amcbf_ddpg::Method;
use amcbf_envs::EvalMetrics;
use amcbf_envs::{EpisodeRecord, Scenario};
use anyhow::bail;
use serde::{Deserialize, Serialize};

use crate::experiment::Experiment;
use crate::output::write_atomic;
use crate::runs::{Record, RunResult};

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

/// The metrics of the generalisation table.
pub(crate) const GENERALISATION_METRICS: [&str; 7] = [
    "success_rate",
    "collision_rate",
    "trapped_rate",
    "stalled_rate",
    "out_of_arena_rate",
    "infeasible_rate",
    "mean_return",
];

/// One metric over seeds: `{ci95, mean, per_seed, std}` (`None` where undefined, e.g. the path
/// length of a method that never reached the goal; the statistics are then over the seeds where
/// it is defined). Fields are in the order `summary.json` has always had (alphabetical).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Aggregate {
    pub(crate) ci95: Option<[f64; 2]>,
    pub(crate) mean: Option<f64>,
    pub(crate) per_seed: Vec<Option<f64>>,
    pub(crate) std: Option<f64>,
}

/// Metric name to its aggregate.
pub(crate) type Metrics = BTreeMap<String, Aggregate>;

/// One seed's learning curve: evaluation success every `training.eval_every` episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct LearningCurve {
    pub(crate) collision_rate: Vec<f64>,
    pub(crate) episode: Vec<usize>,
    pub(crate) success_rate: Vec<f64>,
}

/// One method on one experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct MethodSummary {
    pub(crate) eval: Metrics,
    pub(crate) learning_curve: Vec<LearningCurve>,
    /// `[seed][episode]`.
    pub(crate) training_returns: Vec<Vec<f64>>,
}

/// A claim of the paper and its verdict from the numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Claim {
    pub(crate) evidence: String,
    pub(crate) holds: bool,
    pub(crate) id: String,
    pub(crate) statement: String,
}

/// Method name to its summary.
pub(crate) type Methods = BTreeMap<String, MethodSummary>;

/// Variant name to method name to metrics.
pub(crate) type Generalisation = BTreeMap<String, BTreeMap<String, Metrics>>;

/// One experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ExperimentSummary {
    pub(crate) claims: Vec<Claim>,
    pub(crate) generalisation: Generalisation,
    pub(crate) methods: Methods,
}

/// The class-K functions on the grid `z`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ClassKSummary {
    /// Experiment to `[seed][z]` (the first function of each seed).
    pub(crate) amcbf: BTreeMap<String, Vec<Vec<f64>>>,
    /// Experiment to `[seed][function][z]`.
    pub(crate) amcbf_all_functions: BTreeMap<String, Vec<Vec<Vec<f64>>>>,
    /// The first experiment's first linear function.
    pub(crate) linear: Vec<f64>,
    /// Experiment to `[function][z]`.
    pub(crate) linear_by_experiment: BTreeMap<String, Vec<Vec<f64>>>,
    pub(crate) z: Vec<f64>,
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Summary {
    pub(crate) class_k: ClassKSummary,
    pub(crate) experiments: BTreeMap<String, ExperimentSummary>,
    pub(crate) methods: Vec<String>,
    pub(crate) seeds: u64,
}

impl Summary {
    /// Method `m` on experiment `e` (present for every experiment and method of the study).
    pub(crate) fn method(&self, e: &str, m: Method) -> &MethodSummary {
        &self.experiments[e].methods[m.name()]
    }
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

/// One metric over seeds.
fn aggregate(values: &[Option<f64>]) -> Aggregate {
    let defined: Vec<f64> = values.iter().flatten().copied().collect();
    let (mean, std, ci95) = if defined.is_empty() {
        (None, None, None)
    } else {
        let (m, s) = mean_std(&defined);
        (Some(m), Some(s), Some(bootstrap_ci95(&defined)))
    };
    Aggregate {
        ci95,
        mean,
        per_seed: values.to_vec(),
        std,
    }
}

/// The aggregates of `metrics` (names of `EvalMetrics` fields) over several seeds' evaluations.
fn aggregate_evals(evals: &[&EvalMetrics], metrics: &[&str]) -> Metrics {
    // Field by name through the metrics' serialised form (the one place that does).
    let as_values: Vec<serde_json::Value> = evals
        .iter()
        .map(|e| serde_json::to_value(e).expect("metrics serialise"))
        .collect();
    metrics
        .iter()
        .map(|metric| {
            let vals: Vec<Option<f64>> = as_values.iter().map(|v| v[*metric].as_f64()).collect();
            (metric.to_string(), aggregate(&vals))
        })
        .collect()
}

/// Every run of a study: experiments in order, each with every method and seeds `0..seeds`.
pub(crate) struct Study {
    pub(crate) experiments: Vec<String>,
    pub(crate) seeds: u64,
    /// The scenario of each experiment (after overrides; the same for all its runs).
    pub(crate) scenarios: BTreeMap<String, Scenario>,
    /// The variant names of each experiment (the same for all its runs).
    pub(crate) variants: BTreeMap<String, Vec<String>>,
    pub(crate) runs: Vec<Record>,
}

impl Study {
    /// Checks that `runs` form a complete study and orders them; an error names the missing,
    /// conflicting or inconsistent run.
    pub(crate) fn new(mut runs: Vec<Record>) -> anyhow::Result<Self> {
        if runs.is_empty() {
            bail!("no run folders found");
        }
        // The paper's experiments in report order, then scenarios of one's own by name.
        let order = |e: &str| Experiment::of_name(e).map_or(usize::MAX, |x| x as usize);
        let method_order = |m: Method| Method::ALL.iter().position(|x| *x == m);
        runs.sort_by(|a, b| {
            let (a, b) = (&a.manifest, &b.manifest);
            (
                order(&a.experiment),
                &a.experiment,
                method_order(a.method),
                a.seed,
            )
                .cmp(&(
                    order(&b.experiment),
                    &b.experiment,
                    method_order(b.method),
                    b.seed,
                ))
        });
        let mut unique: Vec<Record> = Vec::new();
        for r in runs {
            if let Some(prev) = unique.last() {
                let (p, m) = (&prev.manifest, &r.manifest);
                if (&p.experiment, p.method, p.seed) == (&m.experiment, m.method, m.seed) {
                    if p.fingerprint != m.fingerprint {
                        bail!(
                            "two different runs of {}/{}/seed-{}: {} and {}",
                            m.experiment,
                            m.method.name(),
                            m.seed,
                            prev.dir.display(),
                            r.dir.display()
                        );
                    }
                    continue;
                }
            }
            unique.push(r);
        }
        let runs = unique;
        let mut experiments: Vec<String> =
            runs.iter().map(|r| r.manifest.experiment.clone()).collect();
        experiments.dedup();
        let seeds = runs.iter().map(|r| r.manifest.seed).max().unwrap_or(0) + 1;
        let mut scenarios = BTreeMap::new();
        let mut variants = BTreeMap::new();
        for e in &experiments {
            let first = runs
                .iter()
                .find(|r| &r.manifest.experiment == e)
                .expect("an experiment has runs");
            let names: Vec<String> = first.variants.iter().map(|v| v.name.clone()).collect();
            for m in Method::ALL {
                for seed in 0..seeds {
                    let Some(r) = runs.iter().find(|r| {
                        &r.manifest.experiment == e
                            && r.manifest.method == m
                            && r.manifest.seed == seed
                    }) else {
                        bail!(
                            "missing run {e}/{}/seed-{seed}: the other runs have seeds 0 to {} and every method",
                            m.name(),
                            seeds - 1
                        );
                    };
                    if r.manifest.scenario != first.manifest.scenario {
                        bail!(
                            "{} and {} were made with different {e} settings",
                            first.dir.display(),
                            r.dir.display()
                        );
                    }
                    let these: Vec<&String> = r.variants.iter().map(|v| &v.name).collect();
                    if these != names.iter().collect::<Vec<_>>() {
                        bail!(
                            "{} and {} were evaluated on different variants",
                            first.dir.display(),
                            r.dir.display()
                        );
                    }
                }
            }
            scenarios.insert(e.clone(), first.manifest.scenario.clone());
            variants.insert(e.clone(), names);
        }
        Ok(Self {
            experiments,
            seeds,
            scenarios,
            variants,
            runs,
        })
    }

    /// The run of `e`, `m`, `seed` (present: the study is complete).
    pub(crate) fn run(&self, e: &str, m: Method, seed: u64) -> &Record {
        self.runs
            .iter()
            .find(|r| {
                r.manifest.experiment == e && r.manifest.method == m && r.manifest.seed == seed
            })
            .expect("a study is complete")
    }

    /// The evaluation episodes of one run (for the trajectory figures).
    pub(crate) fn episodes(&self, e: &str, m: Method, seed: u64) -> &[EpisodeRecord] {
        &self.run(e, m, seed).eval_episodes
    }

    /// `summary.json`: no times or dates, so it is identical for repeated runs, any `--jobs`,
    /// any sharding, and folders reused or resumed.
    pub(crate) fn summary(&self) -> Summary {
        let z = crate::workspace::class_k_grid();
        let mut experiments = BTreeMap::new();
        let mut class_k = ClassKSummary {
            amcbf: BTreeMap::new(),
            amcbf_all_functions: BTreeMap::new(),
            linear: Vec::new(),
            linear_by_experiment: BTreeMap::new(),
            z: z.clone(),
        };
        let seeds = 0..self.seeds;
        for e in &self.experiments {
            let mut methods = Methods::new();
            for m in Method::ALL {
                let runs: Vec<&RunResult> =
                    seeds.clone().map(|s| self.run(e, m, s).result()).collect();
                let evals: Vec<&EvalMetrics> = runs.iter().map(|r| &r.eval).collect();
                methods.insert(
                    m.name().to_string(),
                    MethodSummary {
                        eval: aggregate_evals(&evals, &METRICS),
                        learning_curve: runs
                            .iter()
                            .map(|r| LearningCurve {
                                collision_rate: r
                                    .curve
                                    .iter()
                                    .map(|p| p.eval.collision_rate)
                                    .collect(),
                                episode: r.curve.iter().map(|p| p.episode).collect(),
                                success_rate: r.curve.iter().map(|p| p.eval.success_rate).collect(),
                            })
                            .collect(),
                        training_returns: runs
                            .iter()
                            .map(|r| r.episodes.iter().map(|l| l.ret).collect())
                            .collect(),
                    },
                );
            }
            let mut generalisation = Generalisation::new();
            for (k, v) in self.variants[e].iter().enumerate() {
                let per_method = Method::ALL
                    .iter()
                    .map(|&m| {
                        let evals: Vec<&EvalMetrics> = seeds
                            .clone()
                            .map(|s| &self.run(e, m, s).variants[k].eval)
                            .collect();
                        (
                            m.name().to_string(),
                            aggregate_evals(&evals, &GENERALISATION_METRICS),
                        )
                    })
                    .collect();
                generalisation.insert(v.clone(), per_method);
            }
            let gains = &self.scenarios[e].class_k.linear_gains;
            class_k.linear_by_experiment.insert(
                e.clone(),
                gains
                    .iter()
                    .map(|g| z.iter().map(|v| g * v).collect())
                    .collect(),
            );
            let learned: Vec<Vec<Vec<f64>>> = seeds
                .clone()
                .map(|sd| {
                    self.run(e, Method::Amcbf, sd)
                        .result()
                        .class_k_samples
                        .clone()
                })
                .collect();
            class_k.amcbf.insert(
                e.clone(),
                learned.iter().map(|fns| fns[0].clone()).collect(),
            );
            let mut claims = Vec::new();
            if let Some(experiment) = Experiment::of_name(e) {
                claims = crate::claims::evaluate(experiment, &methods, &learned, gains, &z);
                claims.extend(crate::claims::adaptation(
                    experiment,
                    &methods,
                    &generalisation,
                ));
            }
            class_k.amcbf_all_functions.insert(e.clone(), learned);
            experiments.insert(
                e.clone(),
                ExperimentSummary {
                    claims,
                    generalisation,
                    methods,
                },
            );
        }
        let first_gain = self
            .experiments
            .first()
            .map_or(1.0, |e| self.scenarios[e].class_k.linear_gains[0]);
        class_k.linear = z.iter().map(|v| first_gain * v).collect();
        Summary {
            class_k,
            experiments,
            methods: Method::ALL.iter().map(|m| m.name().to_string()).collect(),
            seeds: self.seeds,
        }
    }
}

fn summary_csv(summary: &Summary, experiments: &[String]) -> String {
    let mut csv = String::from("experiment,method,metric,mean,std,per_seed\n");
    let fmt = |v: &Option<f64>| v.map_or(String::new(), |x| x.to_string());
    for e in experiments {
        for m in Method::ALL {
            for metric in METRICS {
                let a = &summary.method(e, m).eval[metric];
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

/// How the report describes where its runs came from.
pub(crate) struct Provenance {
    /// The command, e.g. `cargo xtask reproduce --quick`.
    pub(crate) command: String,
    /// Wall time and jobs of the command, when it made the runs itself.
    pub(crate) wall: Option<(f64, usize)>,
}

/// Writes `summary.json`, `summary.csv`, the figures and `report.md` into `out`; returns the
/// claims as `(id, holds)`.
pub(crate) fn write_all(
    study: &Study,
    out: &Path,
    provenance: &Provenance,
) -> anyhow::Result<Vec<(String, bool)>> {
    let summary = study.summary();
    write_atomic(
        &out.join("summary.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    write_atomic(
        &out.join("summary.csv"),
        &summary_csv(&summary, &study.experiments),
    )?;
    let figures: Vec<(String, PathBuf)> =
        crate::figures::draw_all(&out.join("figures"), study, &summary)?;
    let report = crate::report::render(study, &summary, &figures, out, provenance);
    write_atomic(&out.join("report.md"), &report)?;
    Ok(study
        .experiments
        .iter()
        .flat_map(|e| &summary.experiments[e].claims)
        .map(|c| (c.id.clone(), c.holds))
        .collect())
}

/// Every run folder under `roots` (each folder holding a `run.json`, found recursively), read
/// back; a folder with run files but no complete manifest is an error that names it.
pub(crate) fn collect(roots: &[PathBuf]) -> anyhow::Result<Vec<Record>> {
    let mut records = Vec::new();
    for root in roots {
        if !root.is_dir() {
            bail!("--from {}: not a folder", root.display());
        }
        let mut stack = vec![root.clone()];
        while let Some(dir) = stack.pop() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
                .map_err(|e| anyhow::anyhow!("reading {}: {e}", dir.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            entries.sort();
            let run_like = entries.iter().any(|p| {
                p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    ["run.json", "returns.csv", "params.json", "checkpoint.json"].contains(&n)
                })
            });
            if run_like {
                records.push(crate::runs::load(&dir)?);
            } else {
                stack.extend(entries.into_iter().filter(|p| p.is_dir()));
            }
        }
    }
    Ok(records)
}
