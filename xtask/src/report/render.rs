//! `report.md`: set-up, per-experiment metric tables (mean +- std over seeds), the claims with
//! their verdicts and evidence, and the figures.

use std::path::{Path, PathBuf};

use amcbf_ddpg::Method;

use crate::output::relative;
use crate::study::metric::Metric;
use crate::study::summary::Summary;
use crate::study::{Provenance, Study};

/// The Markdown report.
pub(crate) fn render(
    study: &Study,
    summary: &Summary,
    figures: &[(String, PathBuf)],
    out: &Path,
    provenance: &Provenance,
) -> String {
    let mut r = String::new();
    header(&mut r, study, summary, provenance);
    setup(&mut r, study);
    for e in &study.experiments {
        experiment(&mut r, e.as_str(), study, summary, figures, out);
    }
    class_k(&mut r, study, summary, figures, out);
    push(&mut r, "Metrics: rates are fractions of evaluation episodes; `infeasible_steps` is per episode; `mean_return` is the discounted return; `path_length` and `time_to_goal` (s) are over successful episodes only (n/a when there were none); `min_barrier` is the smallest `h` seen. Values are the mean over seeds with its 95 % bootstrap interval over seeds in brackets; `summary.json` holds the standard deviation and the per-seed values.");
    r
}

/// Appends `s` and a newline.
fn push(r: &mut String, s: &str) {
    r.push_str(s);
    r.push('\n');
}

/// The title, the provenance, the claims' decision rule and the answers table.
fn header(r: &mut String, study: &Study, summary: &Summary, provenance: &Provenance) {
    push(r, "# AM-CBF reproduction report\n");
    let wall = provenance.wall.map_or(String::new(), |(w, jobs)| {
        format!(", {jobs} jobs, {w:.1} s wall")
    });
    push(
        r,
        &format!(
            "Produced by `{}` (amcbf {}): {} experiments x {} methods x {}{wall}.\n",
            provenance.command,
            env!("CARGO_PKG_VERSION"),
            study.experiments.len(),
            study.methods.len(),
            study.seeds_label(),
        ),
    );
    let t = &summary.claims_file;
    push(
        r,
        &format!(
            "Claims declared in `claims.toml` (FNV-1a {}) and decided at commit `{}` by exact one-sided sign-flip tests on their per-seed values; the primary family under Holm's correction at alpha {}: **holds** (decided in the claimed direction), **worse** (in the opposite one), **equivalent** (within the claim's margin, by two one-sided tests) or undecided. Exploratory claims get their p-value and no verdict. The 95 % intervals are percentile bootstraps that describe the effect; where an interval and a test seem to disagree, the test decides.\n",
            t.file_hash, t.commit, t.alpha
        ),
    );
    push(r, "## Answers\n");
    push(
        r,
        &super::answers::primary_table(summary, &study.experiments),
    );
    let overrides = &study.runs[0].manifest.overrides;
    if !overrides.is_empty() {
        push(
            r,
            &format!(
                "**Settings overridden** on every run (`--quick` budgets and `--set`; with `--quick` the numbers test the pipeline, not the paper): `{}`.\n",
                overrides.join("`, `")
            ),
        );
    }
}

/// The methods, the scenarios' settings and the departures from the paper.
fn setup(r: &mut String, study: &Study) {
    let scenarios = &study.scenarios;
    push(r, "## Set-up\n");
    push(r, "Methods: `amcbf` (learned class-K, multi-step training with the scenario's H), `amcbf-h0` (learned class-K, H = 0), `linear` (TD3 through the filter with the fixed linear class-K at the scenario's gains), `linear-max` (the same with the linear class-K at the slope bound, the most AM-CBF's networks can become), `linear-tuned` (the same at the gains `cargo xtask tune` picked on the tuning split, `linear-tuned.toml`), `shielded` (TD3 with the filter as part of the environment: the critic scores the proposed action and nothing is differentiated through the QP; linear gains), `nominal` (goal-seeking controller behind the linear CBF-QP, no learning). Evaluation: the deterministic policy on each scenario's fixed evaluation episodes (the same seeds for every method).\n");
    if study.methods.contains(&Method::AmcbfCtx) {
        push(r, "Beyond the paper, asked for with `--with amcbf-ctx`: `amcbf-ctx`, AM-CBF whose last class-K function (`kappa`, or `alpha_2` of the HOCBF) is `g(c) k(h)`, a learned gate `g` in (0, 1) of the obstacle's approach speed `c` along the barrier's normal (on the first-order car that of the proposed action, on the second-order car the car's own) times a class-K network; monotone in `h` with `kappa(0; c) = 0` for every `c` by construction.\n");
    }
    push(r, "| experiment | system | dt | limits | obstacles | episodes | H | batch | actor/critic/class-K lr | tau | gamma | reward scale | linear gains | tuned gains | eval episodes |");
    push(
        r,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    );
    for e in study.experiments.iter().map(|e| e.as_str()) {
        let s = &scenarios[e];
        let t = &s.training;
        let limits = match (&s.system.limits.bounds, s.system.limits.norm) {
            (Some(b), None) => format!("box {:?}..{:?}", b.lower, b.upper),
            (None, Some(n)) => format!("norm <= {n}"),
            (Some(b), Some(n)) => format!("box {:?}..{:?}, norm <= {n}", b.lower, b.upper),
            (None, None) => "none".into(),
        };
        push(r, &format!(
            "| {e} | {:?} | {} | {limits} | {} | {} | {} | {} | {}/{}/{} | {} | {} | {} | {:?} | {} | {} |",
            s.system.kind, s.system.dt, s.obstacles.len(), t.episodes, t.horizon, t.batch_size, t.actor_lr, t.critic_lr, t.class_k_lr,
            t.tau, t.gamma, t.reward_scale, s.class_k.linear_gains,
            s.class_k.tuned_gains.as_ref().map_or("-".to_string(), |g| format!("{g:?}")),
            s.evaluation.episodes
        ));
    }
    push(r, "\nDeviations from the paper (each is also commented in its scenario file): twin critics with clipped double-Q, target policy smoothing and a policy delay of 2 (TD3) instead of DDPG's single critic, because the single critic overestimated (Q > 0 on most replay states although every reward is negative); the critic learning rate (0.001 instead of 0.01) and the target rate (tau = 0.005 instead of 0.7), because with the paper's values DDPG diverged; Gaussian exploration noise of 0.1 of the action range instead of OU noise; observations in the car's frame, scaled; a `J_H` rollout that stops at the goal, a collision or an arena exit, with a differentiable safety term; class-K networks initialised at the linear gain and with a built-in slope bound; a filter margin on `h`; a constant crash cost; rewards scaled by the learner (`reward_scale`); episode rules, goal tolerance, obstacle geometry, linear gains and input limits chosen by us where the paper is silent.\n");
}

/// One experiment's metrics, curve ends, exploratory claims, probes and figures.
fn experiment(
    r: &mut String,
    e: &str,
    study: &Study,
    summary: &Summary,
    figures: &[(String, PathBuf)],
    out: &Path,
) {
    push(r, &format!("## {e}\n"));
    push(
        r,
        &format!(
            "| metric | {} |",
            study
                .methods
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(" | ")
        ),
    );
    push(
        r,
        &format!("| --- |{}", " --- |".repeat(study.methods.len())),
    );
    for metric in Metric::TABLE {
        let row: Vec<String> = study
            .methods
            .iter()
            .map(|&m| summary.method(e, m).eval[&metric].cell())
            .collect();
        push(r, &format!("| {metric} | {} |", row.join(" | ")));
    }
    let ends: Vec<String> = study
        .methods
        .iter()
        .filter(|&&m| m != Method::Nominal)
        .map(|&m| {
            let end = &summary.method(e, m).curve_end;
            let flat = end.plateaued.iter().filter(|p| **p == Some(true)).count();
            format!(
                "{} {} (levelled off in {flat} of {} seeds; for good from episode {})",
                m.name(),
                end.success_last_checkpoints.cell(),
                end.plateaued.len(),
                crate::study::summary::plateau_cell(&end.plateau_episode)
            )
        })
        .collect();
    push(
        r,
        &format!(
            "\nSuccess over the last {} evaluation checkpoints (the final snapshot above can swing with one checkpoint): {}. A curve has levelled off when the mean of its last {0} checkpoints moved by less than {} per 100 episodes.",
            crate::study::summary::LAST_CHECKPOINTS,
            ends.join("; "),
            crate::study::summary::PLATEAU_PER_100
        ),
    );
    push(r, "\nExploratory claims (a p-value, no verdict):\n");
    push(r, &super::answers::exploratory_table(summary, e));
    push(r, "| claim | evidence |\n| --- | --- |");
    for c in &summary.experiments[e].claims {
        push(r, &format!("| `{}` | {} |", c.id, c.evidence));
    }
    push(r, "");
    filter_alone(r, e, summary);
    generalisation(r, e, study, summary);
    for (title, path) in figures
        .iter()
        .filter(|(t, _)| t.starts_with(&format!("{e}:")))
    {
        push(r, &format!("![{title}]({})\n", relative(path, out)));
    }
}

/// What the class-K functions and the context gates learned.
fn class_k(
    r: &mut String,
    study: &Study,
    summary: &Summary,
    figures: &[(String, PathBuf)],
    out: &Path,
) {
    push(r, "## Class-K functions\n");
    push(r, "What AM-CBF's class-K functions learned, per seed and function: the slope at 0, the range of the slope on z in [-1, 3], and the non-linearity (largest distance from the tangent at 0, relative to the tangent's largest value there; 0 is a straight line).\n");
    for e in &study.experiments {
        let Some(shapes) = summary.class_k.shape.get(e) else {
            continue;
        };
        let cells: Vec<String> = shapes
            .iter()
            .enumerate()
            .flat_map(|(seed, fns)| {
                fns.iter().enumerate().map(move |(i, s)| {
                    format!(
                        "seed {seed} function {i}: slope {:.2} at 0, {:.2} to {:.2}, non-linearity {:.3}",
                        s.slope_at_zero, s.slope[0], s.slope[1], s.nonlinearity
                    )
                })
            })
            .collect();
        push(r, &format!("- {e}: {}", cells.join("; ")));
    }
    push(r, "");
    context_gates(r, summary);
    for (title, path) in figures.iter().filter(|(t, _)| t.starts_with("learned")) {
        push(r, &format!("![{title}]({})\n", relative(path, out)));
    }
}

/// What `amcbf-ctx`'s context gates learned, when the study has it: per experiment and seed,
/// `g` at approach speeds -1, 0 and 1, and its range on the grid.
fn context_gates(r: &mut String, summary: &Summary) {
    let ck = &summary.class_k;
    if ck.context_gate.is_empty() {
        return;
    }
    let at = |g: &[f64], c: f64| {
        ck.context
            .iter()
            .position(|x| (x - c).abs() < 1e-12)
            .map_or(f64::NAN, |i| g[i])
    };
    r.push_str(&format!(
        "`amcbf-ctx`'s gate `g(c)` (its last class-K function is `g(c) k(h)`; `c` is the approach speed along the barrier's normal, positive towards the obstacle; the gate starts at {} for every `c`), per seed: `g` at c = -1, 0, 1, and its range on c in [{}, {}]. A gate that falls with `c` makes the filter careful when the car closes in fast and permissive when it moves away.\n\n",
        amcbf_envs::GATE_START,
        ck.context.first().copied().unwrap_or(f64::NAN),
        ck.context.last().copied().unwrap_or(f64::NAN),
    ));
    for (e, gates) in &ck.context_gate {
        let cells: Vec<String> = gates
            .iter()
            .enumerate()
            .map(|(seed, g)| {
                let (lo, hi) = g
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                        (a.min(*v), b.max(*v))
                    });
                format!(
                    "seed {seed}: {:.3}, {:.3}, {:.3} ({lo:.3} to {hi:.3})",
                    at(g, -1.0),
                    at(g, 0.0),
                    at(g, 1.0)
                )
            })
            .collect();
        r.push_str(&format!("- {e}: {}\n", cells.join("; ")));
    }
    r.push('\n');
}

/// The filter without the learned policy: each run's class-K functions behind the nominal
/// controller, beside the run itself.
fn filter_alone(r: &mut String, e: &str, summary: &Summary) {
    let x = &summary.experiments[e];
    if x.filter_alone.is_empty() {
        return;
    }
    const COLUMNS: [Metric; 4] = [
        Metric::SuccessRate,
        Metric::CollisionRate,
        Metric::InfeasibleRate,
        Metric::TrappedRate,
    ];
    r.push_str(&format!(
        "The filter without the learned policy: the nominal controller behind each run's class-K functions (learned, or the method's linear gains), on the same evaluation episodes, beside the run with its policy.\n\n| method | {} | success with the policy |\n| --- |{} --- |\n",
        COLUMNS.map(Metric::name).join(" | "),
        " --- |".repeat(COLUMNS.len())
    ));
    for (m, a) in &x.filter_alone {
        let cells: Vec<String> = COLUMNS.iter().map(|k| a[k].cell()).collect();
        let with = x.methods[m].eval[&Metric::SuccessRate].cell();
        r.push_str(&format!(
            "| {} | {} | {with} |\n",
            m.name(),
            cells.join(" | ")
        ));
    }
    r.push('\n');
}

/// The generalisation table of experiment `e`: each trained run evaluated on each variant.
fn generalisation(r: &mut String, e: &str, study: &Study, summary: &Summary) {
    let names = &study.variants[e];
    if names.is_empty() {
        return;
    }
    // The table's columns (`summary.json` has more: stalled, out of arena, infeasible).
    const COLUMNS: [Metric; 4] = [
        Metric::SuccessRate,
        Metric::CollisionRate,
        Metric::TrappedRate,
        Metric::MeanReturn,
    ];
    r.push_str(&format!(
        "Generalisation: every run trained on `{e}` evaluated, unchanged, on the variant scenarios (`scenarios/variants/`, each with its own filter and evaluation episodes).\n\n| variant | method | {} |\n| --- | --- |{}\n",
        COLUMNS.map(Metric::name).join(" | "),
        " --- |".repeat(COLUMNS.len())
    ));
    for v in names {
        for &m in &study.methods {
            let a = &summary.experiments[e].generalisation[v][&m];
            let cells: Vec<String> = COLUMNS.iter().map(|k| a[k].cell()).collect();
            r.push_str(&format!("| {v} | {} | {} |\n", m.name(), cells.join(" | ")));
        }
    }
    r.push('\n');
}
