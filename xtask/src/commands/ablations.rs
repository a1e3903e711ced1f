//! `cargo xtask reproduce --study ablations`: every change of the learning work switched off one
//! at a time (plain `--set` overrides of the scenarios), the paper-exact configuration, a sweep
//! of the linear baseline's gain, the slope-bound and horizon sweeps, on optimality and
//! stability; with `--only feasibility` the sweeps' rows on the second-order car too. Writes
//! `ablations.json` and `ablations.md` (success, collision, trapped and return, each as the mean
//! over seeds with its 95 % bootstrap interval).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use amcbf_ddpg::Method;
use amcbf_envs::{EvalMetrics, Scenario};
use anyhow::Context;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde_json::json;

use crate::output::write_atomic;
use crate::study::experiment::{self, Experiment};
use crate::study::metric::Metric;
use crate::study::summary::{bootstrap_ci95, Shape};
use crate::study::train::{train, Checkpointing};

/// One row of the study: a name, what it changes, and the methods it trains; on the
/// second-order car (feasibility, HOCBF with two class-K functions) its own plan or none.
struct Row {
    name: &'static str,
    what: &'static str,
    overrides: &'static [&'static str],
    methods: &'static [Method],
    hocbf: OnHocbf,
}

/// What a row runs on the second-order car.
#[derive(Clone, Copy)]
enum OnHocbf {
    /// The first-order car's overrides and methods.
    Same,
    /// Its own.
    Own(Plan),
    /// Nothing: the row is not defined there.
    Skip,
}

/// A row's overrides and methods on one experiment.
#[derive(Clone, Copy)]
struct Plan {
    overrides: &'static [&'static str],
    methods: &'static [Method],
}

impl Row {
    /// What the row runs on `e`: its overrides and methods on optimality and stability, on
    /// feasibility as its `hocbf` says.
    fn plan(&self, e: Experiment) -> Option<Plan> {
        let first = Plan {
            overrides: self.overrides,
            methods: self.methods,
        };
        match (e, self.hocbf) {
            (Experiment::Feasibility, OnHocbf::Own(plan)) => Some(plan),
            (Experiment::Feasibility, OnHocbf::Skip) => None,
            _ => Some(first),
        }
    }
}

const BOTH: &[Method] = &[Method::Linear, Method::Amcbf];

/// The slope-bound sweep: does AM-CBF's learned function only track its bound?
const SLOPE: &[Method] = &[Method::Amcbf, Method::LinearMax];

const ROWS: &[Row] = &[
    Row {
        name: "default",
        what: "every change on (the scenario files as committed)",
        overrides: &[],
        methods: BOTH,
        hocbf: OnHocbf::Same,
    },
    Row {
        name: "crash-time-to-go",
        what: "the earlier crash cost: 50 plus the crash point's step cost until the time limit",
        overrides: &["reward.crash_cost=time_to_go", "reward.crash_penalty=50.0"],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "no-walls",
        what: "no arena-wall CBF rows",
        overrides: &["filter.arena_walls=false"],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "single-critic",
        what: "one critic, no target smoothing, no policy delay (DDPG)",
        overrides: &[
            "training.critic=single",
            "training.target_noise=0.0",
            "training.policy_delay=1",
        ],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "unmasked-rollout",
        what: "the paper's J_H rollout: no termination masks, no safety term",
        overrides: &["training.rollout_masks=false", "training.safety_weight=0.0"],
        methods: &[Method::Amcbf],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "no-slope-bound",
        what: "class-K networks without the slope bound",
        overrides: &["class_k.max_slope=none"],
        methods: &[Method::Amcbf],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "random-class-k-init",
        what: "class-K networks as drawn (not matched to the linear gain)",
        overrides: &["class_k.init=random"],
        methods: &[Method::Amcbf],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "no-filter-margin",
        what: "the filter enforces h >= 0 (no margin)",
        overrides: &["filter.margin=0.0"],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "world-frame",
        what: "world-frame, unscaled observations",
        overrides: &["observation.frame=world"],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "ou-noise",
        what: "OU exploration noise (sigma 0.3, theta 0.15)",
        overrides: &["training.noise={kind=\"ou\",sigma=0.3,theta=0.15}"],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "update-every-2",
        what: "one update every 2 environment steps",
        overrides: &["training.update_every=2"],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "paper-exact",
        what: "the paper's learner: critic lr 0.01, tau 0.7, single critic, OU noise",
        overrides: &[
            "training.critic_lr=0.01",
            "training.tau=0.7",
            "training.critic=single",
            "training.target_noise=0.0",
            "training.policy_delay=1",
            "training.noise={kind=\"ou\",sigma=0.3,theta=0.15}",
        ],
        methods: BOTH,
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "linear-gain-0.3",
        what: "the linear baseline with kappa = 0.3 h",
        overrides: &["class_k.linear_gains=[0.3]"],
        methods: &[Method::Linear],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "linear-gain-2",
        what: "the linear baseline with kappa = 2 h",
        overrides: &["class_k.linear_gains=[2.0]"],
        methods: &[Method::Linear],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "linear-gain-3",
        what: "the linear baseline with kappa = 3 h",
        overrides: &["class_k.linear_gains=[3.0]"],
        methods: &[Method::Linear],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "linear-gain-5",
        what: "the linear baseline with kappa = 5 h (the class-K slope bound: linear-max)",
        // A scenario's gains must lie below the networks' slope bound, which `linear` has no
        // networks to apply to.
        overrides: &["class_k.linear_gains=[5.0]", "class_k.max_slope=none"],
        methods: &[Method::Linear],
        hocbf: OnHocbf::Skip,
    },
    Row {
        name: "slope-bound-2",
        what: "the class-K slope bound at 2 (AM-CBF, and linear-max at that bound; on feasibility the networks start at gains (1, 1), below the bound)",
        overrides: &["class_k.max_slope=2.0"],
        methods: SLOPE,
        hocbf: OnHocbf::Own(Plan {
            overrides: &["class_k.max_slope=2.0", "class_k.linear_gains=[1.0, 1.0]"],
            methods: SLOPE,
        }),
    },
    Row {
        name: "slope-bound-5",
        what: "linear-max at the bound 5 (AM-CBF at it: the default row of the first-order car; on feasibility, whose bound is 10, AM-CBF too, its networks starting at gains (1, 1))",
        overrides: &[],
        methods: &[Method::LinearMax],
        hocbf: OnHocbf::Own(Plan {
            overrides: &["class_k.max_slope=5.0", "class_k.linear_gains=[1.0, 1.0]"],
            methods: SLOPE,
        }),
    },
    Row {
        name: "slope-bound-10",
        what: "the class-K slope bound at 10 (AM-CBF, and linear-max at that bound; on feasibility the scenario's bound: linear-max only, AM-CBF at it is the default row)",
        overrides: &["class_k.max_slope=10.0"],
        methods: SLOPE,
        hocbf: OnHocbf::Own(Plan {
            overrides: &[],
            methods: &[Method::LinearMax],
        }),
    },
    Row {
        name: "slope-bound-20",
        what: "the class-K slope bound at 20 (AM-CBF, and linear-max at that bound)",
        overrides: &["class_k.max_slope=20.0"],
        methods: SLOPE,
        hocbf: OnHocbf::Same,
    },
    Row {
        name: "h0",
        what: "AM-CBF with H = 0 (amcbf-h0)",
        overrides: &[],
        methods: &[Method::AmcbfH0],
        hocbf: OnHocbf::Same,
    },
    Row {
        name: "horizon-1",
        what: "AM-CBF with H = 1 (the horizon sweep: H = 0 is `h0`, 3 the default row)",
        overrides: &["training.horizon=1"],
        methods: &[Method::Amcbf],
        hocbf: OnHocbf::Same,
    },
    Row {
        name: "horizon-10",
        what: "AM-CBF with H = 10",
        overrides: &["training.horizon=10"],
        methods: &[Method::Amcbf],
        hocbf: OnHocbf::Same,
    },
    Row {
        name: "discrete",
        what: "AM-CBF with the discrete-time CBF condition (kappa(h) = gamma(h) h / dt, gamma in (0, 1): the limit 1/dt is the definition, not a tuned bound; compare slope-bound-10's linear-max at dt = 0.1)",
        overrides: &["class_k.form=\"discrete\""],
        methods: &[Method::Amcbf],
        hocbf: OnHocbf::Skip,
    },
];

/// `kappa'(0) mean [min, max]; non-linearity mean [min, max]` of learned functions, `-` for none.
fn shape_cell(shapes: &[&Shape]) -> String {
    if shapes.is_empty() {
        return "-".to_string();
    }
    let stat = |f: fn(&Shape) -> f64| {
        let xs: Vec<f64> = shapes.iter().map(|s| f(s)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let (lo, hi) = xs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
                (l.min(*x), h.max(*x))
            });
        format!("{mean:.2} [{lo:.2}, {hi:.2}]")
    };
    format!(
        "{}; {}",
        stat(|s| s.slope_at_zero),
        stat(|s| s.nonlinearity)
    )
}

/// The experiments of the study unless `--only` names others: the first-order car's (the
/// linear-gain sweep has one gain). On feasibility only the rows with a `hocbf` plan run.
const DEFAULT_EXPERIMENTS: [Experiment; 2] = [Experiment::Optimality, Experiment::Stability];

const METRICS: [Metric; 5] = [
    Metric::SuccessRate,
    Metric::CollisionRate,
    Metric::TrappedRate,
    Metric::OutOfArenaRate,
    Metric::MeanReturn,
];

/// Runs the study with `seeds` seeds per cell into `out`, on `only` experiments (default: both).
pub(crate) fn run(
    seeds: u64,
    jobs: usize,
    out: &std::path::Path,
    base_overrides: &[String],
    only: Option<&[Experiment]>,
    rows: Option<&[String]>,
    quick: bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let experiments = experiments_of(only, rows)?;
    let (scenarios, cells) = plan_cells(&experiments, seeds, base_overrides, rows, quick)?;
    let (evals, shapes) = train_cells(&cells, &scenarios, jobs)?;
    let wall = t0.elapsed().as_secs_f64();
    let (md, rows_json) = table(
        &experiments,
        &cells,
        &evals,
        &shapes,
        seeds,
        rows,
        jobs,
        wall,
    );
    write_atomic(
        &out.join("ablations.json"),
        &serde_json::to_string_pretty(&json!({ "seeds": seeds, "rows": rows_json }))?,
    )?;
    write_atomic(&out.join("ablations.md"), &md)?;
    println!(
        "ablations: {} runs in {:.1} s on {jobs} jobs; table: {}",
        cells.len(),
        t0.elapsed().as_secs_f64(),
        PathBuf::from(out).join("ablations.md").display()
    );
    Ok(())
}

/// One run of the study: row, experiment, method, seed.
type Cell = (usize, Experiment, Method, u64);

/// The experiments of the study, after `--rows` is checked: every named row exists and has a
/// plan on each chosen experiment.
fn experiments_of(
    only: Option<&[Experiment]>,
    rows: Option<&[String]>,
) -> anyhow::Result<Vec<Experiment>> {
    let chosen = |name: &str| rows.is_none_or(|list| list.iter().any(|r| r == name));
    if let Some(list) = rows {
        for r in list {
            anyhow::ensure!(
                ROWS.iter().any(|row| row.name == r),
                "--rows: unknown ablation row '{r}' (known: {})",
                ROWS.iter()
                    .map(|row| row.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    let experiments: Vec<Experiment> = match only {
        Some(list) => experiment::chosen(Some(list)),
        None => DEFAULT_EXPERIMENTS.to_vec(),
    };
    // A row named on an experiment it has no plan for is refused, with the rows that run there.
    for &e in &experiments {
        let named = ROWS
            .iter()
            .filter(|row| rows.is_some() && chosen(row.name) && row.plan(e).is_none())
            .map(|row| row.name)
            .collect::<Vec<_>>();
        anyhow::ensure!(
            named.is_empty(),
            "--rows: {} not defined on {e} (rows there: {})",
            named.join(", "),
            ROWS.iter()
                .filter(|row| row.plan(e).is_some())
                .map(|row| row.name)
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(experiments)
}

/// Each chosen row's scenario per experiment (its overrides after the base's, the quick
/// budgets last) and the (row, experiment, method, seed) cells to train.
#[allow(clippy::type_complexity)]
fn plan_cells(
    experiments: &[Experiment],
    seeds: u64,
    base_overrides: &[String],
    rows: Option<&[String]>,
    quick: bool,
) -> anyhow::Result<(BTreeMap<(usize, Experiment), Scenario>, Vec<Cell>)> {
    let chosen = |name: &str| rows.is_none_or(|list| list.iter().any(|r| r == name));
    let root = crate::workspace::project_root();
    let mut cells = Vec::new();
    let mut scenarios: BTreeMap<(usize, Experiment), Scenario> = BTreeMap::new();
    for (r, row) in ROWS.iter().enumerate().filter(|(_, row)| chosen(row.name)) {
        for &e in experiments {
            let Some(plan) = row.plan(e) else { continue };
            let path = root.join(e.scenario_file());
            let mut overrides: Vec<String> = base_overrides.to_vec();
            overrides.extend(plan.overrides.iter().map(|s| s.to_string()));
            if quick {
                // Last, so that the budgets of a smoke run win over a row's.
                overrides.extend(crate::study::runs::quick_overrides(&path)?);
            }
            let s = Scenario::load_with_overrides(&path, &overrides)
                .map_err(|err| anyhow::anyhow!("ablation {}: {err}", row.name))?;
            scenarios.insert((r, e), s);
            for &m in plan.methods {
                for seed in 0..seeds {
                    cells.push((r, e, m, seed));
                }
            }
        }
    }
    Ok((scenarios, cells))
}

/// Trains every cell on `jobs` threads: its evaluation and its learned functions' shapes.
fn train_cells(
    cells: &[Cell],
    scenarios: &BTreeMap<(usize, Experiment), Scenario>,
    jobs: usize,
) -> anyhow::Result<(Vec<EvalMetrics>, Vec<Vec<Shape>>)> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("building the job pool")?;
    let bar = ProgressBar::new(cells.len() as u64);
    bar.set_style(crate::output::bar_style(
        "ablations [{bar:30}] {pos}/{len} runs, {elapsed} {msg}",
    ));
    let results: Vec<anyhow::Result<(EvalMetrics, Vec<Shape>)>> = pool.install(|| {
        cells
            .par_iter()
            .map(|&(r, e, m, seed)| {
                let s = &scenarios[&(r, e)];
                let f = train(s, m, seed, &Checkpointing::default(), &mut |_| {})?;
                bar.inc(1);
                bar.set_message(format!("{} {e} {} {seed}", ROWS[r].name, m.name()));
                // The learned functions' shapes (none for a fixed class-K function).
                let z = crate::workspace::class_k_grid();
                let shapes = if m.learns_class_k() {
                    f.class_k_samples
                        .iter()
                        .filter_map(|k| Shape::of(&z, k))
                        .collect()
                } else {
                    Vec::new()
                };
                Ok((f.output.eval, shapes))
            })
            .collect()
    });
    bar.finish_and_clear();
    Ok(results
        .into_iter()
        .collect::<anyhow::Result<Vec<_>>>()?
        .into_iter()
        .unzip())
}

/// The table (`ablations.md`) and its JSON rows: per row, experiment and method, each metric's
/// mean and interval over seeds and the learned functions' shapes.
#[allow(clippy::too_many_arguments)]
fn table(
    experiments: &[Experiment],
    cells: &[Cell],
    evals: &[EvalMetrics],
    shapes: &[Vec<Shape>],
    seeds: u64,
    rows: Option<&[String]>,
    jobs: usize,
    wall: f64,
) -> (String, Vec<serde_json::Value>) {
    let chosen = |name: &str| rows.is_none_or(|list| list.iter().any(|r| r == name));
    let mut rows_json = Vec::new();
    let mut md = format!(
        "# Ablations (as generated)\n\nProduced by `cargo xtask reproduce --study ablations`: each row switches one change off (plain `--set` overrides of the committed scenarios), on {}, seeds 0 to ",
        experiments.iter().map(|e| e.name()).collect::<Vec<_>>().join(" and ")
    );
    md.push_str(&format!(
        "{}. Cells: mean over seeds [95 % bootstrap interval]. Wall time {:.0} s on {jobs} jobs.\n\n",
        seeds - 1,
        wall
    ));
    md.push_str("The last column gives, for a learned class-K function, its slope at 0 and its non-linearity (the largest `|kappa(z) - kappa'(0) z|` relative to the largest `|kappa'(0) z|` on the class-K grid), mean over seeds and functions [smallest, largest].\n\n");
    md.push_str("| row | what | experiment | method | success | collision | trapped | out of arena | return | learned kappa'(0); non-linearity |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for (r, row) in ROWS.iter().enumerate().filter(|(_, row)| chosen(row.name)) {
        for &e in experiments {
            let Some(plan) = row.plan(e) else { continue };
            for &m in plan.methods {
                let mine = |(cr, ce, cm, _): &&(usize, Experiment, Method, u64)| {
                    *cr == r && *ce == e && *cm == m
                };
                let per: Vec<&EvalMetrics> = cells
                    .iter()
                    .zip(evals)
                    .filter(|(c, _)| mine(c))
                    .map(|(_, v)| v)
                    .collect();
                let learned: Vec<&Shape> = cells
                    .iter()
                    .zip(shapes)
                    .filter(|(c, _)| mine(c))
                    .flat_map(|(_, v)| v)
                    .collect();
                let mut stats = serde_json::Map::new();
                let mut line = format!("| {} | {} | {e} | {} |", row.name, row.what, m.name());
                for metric in METRICS {
                    let xs: Vec<f64> = per.iter().filter_map(|v| metric.of(v)).collect();
                    let mean = xs.iter().sum::<f64>() / xs.len().max(1) as f64;
                    let ci = bootstrap_ci95(&xs);
                    line.push_str(&format!(" {mean:.2} [{:.2}, {:.2}] |", ci[0], ci[1]));
                    stats.insert(
                        metric.to_string(),
                        json!({ "mean": mean, "ci95": ci, "per_seed": xs }),
                    );
                }
                line.push_str(&format!(" {} |", shape_cell(&learned)));
                md.push_str(&line);
                md.push('\n');
                rows_json.push(json!({
                    "row": row.name, "what": row.what, "overrides": plan.overrides,
                    "experiment": e.name(), "method": m.name(), "eval": stats,
                    "class_k": learned,
                }));
            }
        }
    }
    (md, rows_json)
}
