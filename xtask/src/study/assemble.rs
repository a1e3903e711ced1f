//! A study: every run of every experiment, method and seed, read back from run folders and
//! checked complete, and its `summary.json`. The one path shared by `reproduce` (its own
//! folders) and `report --from` (folders made anywhere), so both give the same `summary.json`
//! for the same runs.

use std::collections::BTreeMap;
use std::path::PathBuf;

use amcbf_ddpg::Method;
use amcbf_envs::{EpisodeRecord, EvalMetrics, Scenario};
use anyhow::{bail, Context};

use crate::study::declared::Declaration;
use crate::study::experiment::Experiment;
use crate::study::metric::Metric;
use crate::study::runs::{Record, RunResult};
use crate::study::summary::{
    aggregate, aggregate_evals, last_checkpoints_mean, plateau_from, ClassKSummary, CurveEnd,
    ExperimentSummary, Generalisation, LearningCurve, MethodSummary, Methods, Metrics, Shape,
    Summary, LAST_CHECKPOINTS, PLATEAU_PER_100,
};

/// Every run of a study: experiments in order, each with every method and its seeds
/// `0..seeds[experiment]`.
pub(crate) struct Study {
    pub(crate) experiments: Vec<String>,
    /// [`Method::ALL`], and the methods of [`Method::EXTRA`] the runs hold (every experiment
    /// must then have them).
    pub(crate) methods: Vec<Method>,
    /// Experiment to its seed count (experiments may differ: `evaluation.seeds`).
    pub(crate) seeds: BTreeMap<String, u64>,
    /// With `amcbf-ctx`: experiment to `[seed][c]`, its trained context gate on
    /// [`crate::workspace::context_grid`] (read from each run's `params.json`).
    pub(crate) context_gates: BTreeMap<String, Vec<Vec<f64>>>,
    /// The scenario of each experiment (after overrides; the same for all its runs).
    pub(crate) scenarios: BTreeMap<String, Scenario>,
    /// The variant names of each experiment (the same for all its runs).
    pub(crate) variants: BTreeMap<String, Vec<String>>,
    pub(crate) runs: Vec<Record>,
}

impl Study {
    /// Checks that `runs` form a complete study and orders them; an error names the missing,
    /// conflicting or inconsistent run.
    pub(crate) fn new(runs: Vec<Record>) -> anyhow::Result<Self> {
        if runs.is_empty() {
            bail!("no run folders found");
        }
        let runs = sorted_unique(runs)?;
        let mut experiments: Vec<String> =
            runs.iter().map(|r| r.manifest.experiment.clone()).collect();
        experiments.dedup();
        let seeds: BTreeMap<String, u64> = experiments
            .iter()
            .map(|e| {
                let last = runs
                    .iter()
                    .filter(|r| &r.manifest.experiment == e)
                    .map(|r| r.manifest.seed)
                    .max()
                    .unwrap_or(0);
                (e.clone(), last + 1)
            })
            .collect();
        let methods: Vec<Method> = Method::every()
            .filter(|m| Method::ALL.contains(m) || runs.iter().any(|r| r.manifest.method == *m))
            .collect();
        let mut scenarios = BTreeMap::new();
        let mut variants = BTreeMap::new();
        for e in &experiments {
            let first = runs
                .iter()
                .find(|r| &r.manifest.experiment == e)
                .expect("an experiment has runs");
            let names: Vec<String> = first.variants.iter().map(|v| v.name.clone()).collect();
            same_settings(&runs, e, first, &names, &methods, seeds[e])?;
            // The experiment's settings, with the gains its `linear-tuned` runs had.
            let mut settings = first.manifest.scenario.clone();
            settings.class_k.tuned_gains = runs
                .iter()
                .find(|r| &r.manifest.experiment == e && r.manifest.method == Method::LinearTuned)
                .and_then(|r| r.manifest.scenario.class_k.tuned_gains.clone());
            scenarios.insert(e.clone(), settings);
            variants.insert(e.clone(), names);
        }
        let context_gates = context_gates(&runs)?;
        Ok(Self {
            experiments,
            methods,
            seeds,
            context_gates,
            scenarios,
            variants,
            runs,
        })
    }

    /// `10 seeds`, or with counts that differ by experiment `12, 30, 20 seeds (optimality,
    /// stability, feasibility)`.
    pub(crate) fn seeds_label(&self) -> String {
        let counts: Vec<u64> = self.experiments.iter().map(|e| self.seeds[e]).collect();
        if counts.windows(2).all(|w| w[0] == w[1]) {
            return format!("{} seeds", counts.first().copied().unwrap_or(0));
        }
        let counts: Vec<String> = counts.iter().map(u64::to_string).collect();
        format!(
            "{} seeds ({})",
            counts.join(", "),
            self.experiments.join(", ")
        )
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
    pub(crate) fn summary(&self, declaration: &Declaration) -> anyhow::Result<Summary> {
        let z = crate::workspace::class_k_grid();
        let mut experiments = BTreeMap::new();
        let mut class_k = ClassKSummary {
            amcbf: BTreeMap::new(),
            amcbf_all_functions: BTreeMap::new(),
            linear: Vec::new(),
            linear_by_experiment: BTreeMap::new(),
            shape: BTreeMap::new(),
            z: z.clone(),
            context_gate: self.context_gates.clone(),
            context: if self.context_gates.is_empty() {
                Vec::new()
            } else {
                crate::workspace::context_grid()
            },
        };
        for e in &self.experiments {
            let methods = self.method_summaries(e);
            let generalisation = self.generalisation(e);
            let filter_alone = self.filter_alone(e);
            self.add_class_k(e, &z, &mut class_k);
            experiments.insert(
                e.clone(),
                ExperimentSummary {
                    claims: Vec::new(),
                    filter_alone,
                    generalisation,
                    methods,
                    seeds: self.seeds[e],
                },
            );
        }
        let first_gain = self
            .experiments
            .first()
            .map_or(1.0, |e| self.scenarios[e].class_k.linear_gains[0]);
        class_k.linear = z.iter().map(|v| first_gain * v).collect();
        let mut summary = Summary {
            class_k,
            claims_file: declaration.source.clone(),
            experiments,
            methods: self.methods.clone(),
            seeds: self.seeds.values().copied().max().unwrap_or(0),
        };
        crate::study::claims::decide(
            &mut summary,
            declaration,
            crate::study::claims::BOOTSTRAP_SEED,
        )?;
        Ok(summary)
    }

    /// Each method's aggregated evaluation, curve ends, learning curves and training returns on
    /// experiment `e`.
    fn method_summaries(&self, e: &str) -> Methods {
        let seeds = 0..self.seeds[e];
        let mut methods = Methods::new();
        for &m in &self.methods {
            let runs: Vec<&RunResult> = seeds.clone().map(|s| self.run(e, m, s).result()).collect();
            let evals: Vec<&EvalMetrics> = runs.iter().map(|r| &r.eval).collect();
            methods.insert(
                m,
                MethodSummary {
                    eval: aggregate_evals(&evals, &Metric::TABLE),
                    curve_end: curve_end(&runs, self.scenarios[e].training.eval_every),
                    learning_curve: runs
                        .iter()
                        .map(|r| LearningCurve {
                            collision_rate: r.curve.iter().map(|p| p.eval.collision_rate).collect(),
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
        methods
    }

    /// Each variant's evaluation of every method on experiment `e`.
    fn generalisation(&self, e: &str) -> Generalisation {
        let seeds = 0..self.seeds[e];
        let mut generalisation = Generalisation::new();
        for (k, v) in self.variants[e].iter().enumerate() {
            let per_method = self
                .methods
                .iter()
                .map(|&m| {
                    let evals: Vec<&EvalMetrics> = seeds
                        .clone()
                        .map(|s| &self.run(e, m, s).variants[k].eval)
                        .collect();
                    (m, aggregate_evals(&evals, &Metric::GENERALISATION))
                })
                .collect();
            generalisation.insert(v.clone(), per_method);
        }
        generalisation
    }

    /// The nominal controller behind each method's class-K functions on experiment `e` (the
    /// methods whose runs all have it).
    fn filter_alone(&self, e: &str) -> BTreeMap<Method, Metrics> {
        let seeds = 0..self.seeds[e];
        self.methods
            .iter()
            .filter_map(|&m| {
                let evals: Option<Vec<&EvalMetrics>> = seeds
                    .clone()
                    .map(|s| self.run(e, m, s).filter_alone.as_ref())
                    .collect();
                Some((m, aggregate_evals(&evals?, &Metric::GENERALISATION)))
            })
            .collect()
    }

    /// Experiment `e`'s class-K functions on the grid `z`: the linear ones, and the learned ones
    /// of `amcbf` with their shapes.
    fn add_class_k(&self, e: &str, z: &[f64], class_k: &mut ClassKSummary) {
        let seeds = 0..self.seeds[e];
        let gains = &self.scenarios[e].class_k.linear_gains;
        class_k.linear_by_experiment.insert(
            e.to_string(),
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
            e.to_string(),
            learned.iter().map(|fns| fns[0].clone()).collect(),
        );
        class_k.shape.insert(
            e.to_string(),
            learned
                .iter()
                .map(|fns| fns.iter().filter_map(|k| Shape::of(z, k)).collect())
                .collect(),
        );
        class_k.amcbf_all_functions.insert(e.to_string(), learned);
    }
}

/// The runs in report order (the paper's experiments, then others by name; methods in
/// [`Method::every`]'s order; seeds), one per experiment, method and seed: a second folder of
/// the same run is dropped, one with another fingerprint refused.
fn sorted_unique(mut runs: Vec<Record>) -> anyhow::Result<Vec<Record>> {
    // The paper's experiments in report order, then scenarios of one's own by name.
    let order = |e: &str| Experiment::of_name(e).map_or(usize::MAX, |x| x as usize);
    let method_order = |m: Method| Method::every().position(|x| x == m);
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
    Ok(unique)
}

/// Every method and seed of experiment `e` has its run, made with the experiment's settings
/// (the tuned gains aside, which only `linear-tuned` reads) and evaluated on its variants.
fn same_settings(
    runs: &[Record],
    e: &str,
    first: &Record,
    names: &[String],
    methods: &[Method],
    seeds: u64,
) -> anyhow::Result<()> {
    for &m in methods {
        for seed in 0..seeds {
            let Some(r) = runs.iter().find(|r| {
                r.manifest.experiment == e && r.manifest.method == m && r.manifest.seed == seed
            }) else {
                bail!(
                    "missing run {e}/{}/seed-{seed}: the other runs of {e} have seeds 0 to {} and every method",
                    m.name(),
                    seeds - 1
                );
            };
            // Every run of an experiment has the same settings but the tuned gains,
            // which only `linear-tuned` reads; its runs share theirs. A task family
            // that draws nothing (off, or moving nothing) is the scenario's one task,
            // the same as no family.
            let one_task = |s: &Scenario| Scenario {
                tasks: s.tasks.clone().filter(|t| t.draws()),
                ..s.clone()
            };
            let shared = |s: &Scenario| Scenario {
                class_k: amcbf_envs::ClassKSettings {
                    tuned_gains: None,
                    ..s.class_k.clone()
                },
                ..one_task(s)
            };
            let first_of_method = runs
                .iter()
                .find(|x| x.manifest.experiment == e && x.manifest.method == m)
                .expect("r is one");
            let other = if shared(&r.manifest.scenario) != shared(&first.manifest.scenario) {
                Some(first)
            } else {
                (one_task(&r.manifest.scenario) != one_task(&first_of_method.manifest.scenario))
                    .then_some(first_of_method)
            };
            if let Some(other) = other {
                bail!(
                    "{} and {} were made with different {e} settings",
                    other.dir.display(),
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
    Ok(())
}

/// `amcbf-ctx`'s context gates sampled on the context grid, per experiment and run.
fn context_gates(runs: &[Record]) -> anyhow::Result<BTreeMap<String, Vec<Vec<f64>>>> {
    let mut context_gates: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
    let grid = crate::workspace::context_grid();
    for r in runs.iter().filter(|r| r.manifest.method.contextual()) {
        let m = &r.manifest;
        let params = r.dir.join("params.json");
        let g = crate::study::evaluate::gate_samples(&m.scenario, m.method, m.seed, &params, &grid)
            .with_context(|| format!("the context gate of {}", r.dir.display()))?;
        context_gates
            .entry(m.experiment.clone())
            .or_default()
            .extend(g);
    }
    Ok(context_gates)
}

/// The end of every seed's learning curve (see [`crate::study::summary::MethodSummary::curve_end`]).
fn curve_end(runs: &[&RunResult], eval_every: usize) -> CurveEnd {
    let success: Vec<Vec<f64>> = runs
        .iter()
        .map(|r| r.curve.iter().map(|p| p.eval.success_rate).collect())
        .collect();
    let last: Vec<Option<f64>> = success.iter().map(|c| last_checkpoints_mean(c)).collect();
    CurveEnd {
        plateaued: success
            .iter()
            .map(|c| {
                crate::study::stats::plateaued(c, eval_every, LAST_CHECKPOINTS, PLATEAU_PER_100)
            })
            .collect(),
        plateau_episode: success
            .iter()
            .map(|c| plateau_from(c, eval_every))
            .collect(),
        success_last_checkpoints: aggregate(&last),
    }
}

/// How the report describes where its runs came from.
pub(crate) struct Provenance {
    /// The command, e.g. `cargo xtask reproduce --quick`.
    pub(crate) command: String,
    /// Wall time and jobs of the command, when it made the runs itself.
    pub(crate) wall: Option<(f64, usize)>,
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
                    [
                        "run.json",
                        "returns.csv",
                        "params.json",
                        "checkpoint.safetensors",
                    ]
                    .contains(&n)
                })
            });
            if run_like {
                records.push(crate::study::runs::load(&dir)?);
            } else {
                stack.extend(entries.into_iter().filter(|p| p.is_dir()));
            }
        }
    }
    Ok(records)
}
