//! The real entry points with tiny budgets: `reproduce --quick`, `train`, `check-scenario`.

use std::path::{Path, PathBuf};

mod common;
use common::{json, root, xtask};

fn temp(name: &str) -> PathBuf {
    common::temp("xtask", name)
}

fn reproduce(out: &Path, jobs: &str) -> String {
    let o = xtask()
        .args(["reproduce", "--quick", "--jobs", jobs, "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "reproduce failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

#[test]
fn reproduce_quick_writes_every_file_and_is_repeatable() {
    let (a, b) = (temp("repro-a"), temp("repro-b"));
    let line = reproduce(&a, "2");
    assert!(
        line.contains("primary claims:") && line.contains("hold,") && line.contains("undecided"),
        "summary line: {line}"
    );
    for f in ["report.md", "summary.json", "summary.csv", "timings.json"] {
        assert!(a.join(f).is_file(), "{f} missing");
    }
    let summary = json(&a.join("summary.json"));
    // Without `--with`, the study's seven methods and no context gate.
    assert_eq!(summary["methods"].as_array().unwrap().len(), 7);
    assert!(summary["class_k"].get("context_gate").is_none());
    let metrics = [
        "success_rate",
        "collision_rate",
        "stuck_rate",
        "trapped_rate",
        "stalled_rate",
        "final_distance",
        "infeasible_rate",
        "mean_return",
        "path_length",
        "time_to_goal",
        "min_barrier",
    ];
    for e in ["optimality", "stability", "feasibility"] {
        for m in ["amcbf", "amcbf-h0", "linear", "nominal"] {
            for metric in metrics {
                let v = &summary["experiments"][e]["methods"][m]["eval"][metric];
                assert!(
                    v.get("mean").is_some() && v.get("std").is_some(),
                    "{e}/{m}/{metric}: {v}"
                );
                assert_eq!(
                    v["per_seed"].as_array().map(Vec::len),
                    Some(5),
                    "{e}/{m}/{metric}"
                );
                // The bootstrap interval brackets the mean wherever the metric is defined.
                if let (Some(mean), Some(lo), Some(hi)) = (
                    v["mean"].as_f64(),
                    v["ci95"][0].as_f64(),
                    v["ci95"][1].as_f64(),
                ) {
                    assert!(
                        lo <= mean + 1e-12 && mean <= hi + 1e-12,
                        "{e}/{m}/{metric}: {v}"
                    );
                }
            }
            if m != "nominal" {
                let curve = &summary["experiments"][e]["methods"][m]["learning_curve"];
                assert_eq!(curve.as_array().map(Vec::len), Some(5), "{e}/{m}: {curve}");
                assert!(!curve[0]["success_rate"].as_array().unwrap().is_empty());
            }
            let run = a.join(format!("runs/{e}/{m}/seed-0"));
            for f in ["metrics.json", "returns.csv", "params.json"] {
                assert!(run.join(f).is_file(), "{}", run.join(f).display());
            }
        }
        let claims = summary["experiments"][e]["claims"].as_array().unwrap();
        assert!(!claims.is_empty());
        for c in claims {
            // The keys an outside tool checks a claim by.
            let family = c["family"].as_str().unwrap();
            assert!(["primary", "exploratory"].contains(&family), "{c}");
            let per_seed = c["per_seed"].as_array().unwrap();
            if c["kind"] != "shape" {
                assert!(
                    ["greater", "less"].contains(&c["direction"].as_str().unwrap()),
                    "{c}"
                );
                if !per_seed.is_empty() {
                    let p = c["p_value"].as_f64().unwrap();
                    assert!(p > 0.0 && p <= 1.0, "{c}");
                    let (lo, hi) = (
                        c["interval"][0].as_f64().unwrap(),
                        c["interval"][1].as_f64().unwrap(),
                    );
                    assert!(lo <= hi, "{c}");
                }
            }
            if family == "primary" {
                assert!(
                    ["holds", "worse", "equivalent", "undecided"]
                        .contains(&c["verdict"].as_str().unwrap_or("")),
                    "{c}"
                );
                assert!(c["p_adjusted"].as_f64().unwrap() >= c["p_value"].as_f64().unwrap());
            } else {
                assert!(c["verdict"].is_null(), "{c}");
            }
            assert!(c["id"].is_string() && c["statement"].is_string());
            assert!(c["evidence"].as_str().is_some_and(|s| !s.is_empty()), "{c}");
        }
    }
    let z = summary["class_k"]["z"].as_array().unwrap().len();
    assert_eq!(summary["class_k"]["linear"].as_array().unwrap().len(), z);
    for e in ["optimality", "stability", "feasibility"] {
        let per_seed = summary["class_k"]["amcbf"][e].as_array().unwrap();
        assert_eq!(per_seed.len(), 5);
        assert!(per_seed.iter().all(|k| k.as_array().unwrap().len() == z));
    }
    let figures: Vec<PathBuf> = std::fs::read_dir(a.join("figures"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(figures.len() >= 10, "{figures:?}");
    for f in &figures {
        let svg = std::fs::read_to_string(f).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{}",
            f.display()
        );
        assert!(
            svg.matches("<polyline").count()
                + svg.matches("<polygon").count()
                + svg.matches("<path").count()
                >= 3,
            "{} has no content",
            f.display()
        );
    }
    // The figures that carry the answers: every primary claim a row with its verdict; a copied
    // method drawn once, under both names.
    for e in ["optimality", "stability", "feasibility"] {
        let svg = std::fs::read_to_string(a.join(format!("figures/{e}_answers.svg"))).unwrap();
        for c in summary["experiments"][e]["claims"].as_array().unwrap() {
            if c["family"] == "primary" {
                let id = c["id"].as_str().unwrap();
                assert!(svg.contains(id), "{e}_answers.svg has no row {id}");
            }
        }
        assert!(svg.contains("adjusted p"));
    }
    let learning = std::fs::read_to_string(a.join("figures/optimality_learning.svg")).unwrap();
    assert!(
        learning.contains("linear-max = linear-tuned"),
        "the copy is not merged"
    );
    assert!(learning.contains("IQM"));
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(report.contains("| experiment | claim | effect | 95 % interval | p | adjusted p | seeds that differ | verdict |") && report.contains("figures/"));
    // The same command again, and with one job, gives the same summary.json bytes.
    reproduce(&b, "1");
    assert_eq!(
        std::fs::read(a.join("summary.json")).unwrap(),
        std::fs::read(b.join("summary.json")).unwrap()
    );
    let again = temp("repro-c");
    reproduce(&again, "2");
    assert_eq!(
        std::fs::read(a.join("summary.json")).unwrap(),
        std::fs::read(again.join("summary.json")).unwrap()
    );
    for d in [a, b, again] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn train_is_byte_identical_for_the_same_command() {
    let (a, b) = (temp("train-a"), temp("train-b"));
    for out in [&a, &b] {
        let o = xtask()
            .args(["train", "--scenario"])
            .arg(root().join("scenarios/stability.toml"))
            .args([
                "--method",
                "amcbf-h0",
                "--seed",
                "4",
                "--episodes",
                "2",
                "--out",
            ])
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    for f in ["metrics.json", "params.json", "returns.csv"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
    let m = json(&a.join("metrics.json"));
    for k in ["scenario", "method", "seed", "episodes", "eval"] {
        assert!(m.get(k).is_some(), "metrics.json lacks {k}");
    }
    assert_eq!(m["episodes"], 2);
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn check_scenario_accepts_the_real_files_and_refuses_bad_ones_without_panicking() {
    let o = xtask()
        .arg("check-scenario")
        .args(
            ["optimality", "stability", "feasibility"]
                .map(|n| root().join(format!("scenarios/{n}.toml"))),
        )
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bad = root().join("crates/envs/tests/data/bad");
    let files: Vec<PathBuf> = std::fs::read_dir(&bad)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    for f in files {
        let o = xtask().arg("check-scenario").arg(&f).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{}: {err}", f.display());
        assert!(
            !err.contains("panicked") && !err.contains("backtrace"),
            "{}: {err}",
            f.display()
        );
        assert!(
            err.lines().all(|l| l.starts_with(&f.display().to_string())),
            "{}: {err}",
            f.display()
        );
    }
}

/// `budgets` trains every learner that decides a budget on the tuning seeds of each chosen
/// experiment, and writes one row per method with each seed's plateau episode, and the
/// experiment's suggested budget; a zero `--episodes` is refused by name.
#[test]
fn budgets_measures_every_learner_on_every_chosen_experiment() {
    let out = temp("budgets");
    let o = xtask()
        .args([
            "budgets",
            "--quick",
            "--only",
            "optimality,stability",
            "--seeds",
            "2",
            "--episodes",
            "4",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc = json(&out.join("budgets.json"));
    let rows = doc["rows"].as_array().unwrap();
    for e in ["optimality", "stability"] {
        for m in ["amcbf", "linear-tuned", "shielded"] {
            let row = rows
                .iter()
                .find(|r| r["experiment"] == e && r["method"] == m)
                .unwrap_or_else(|| panic!("no row for {e}/{m}: {rows:?}"));
            assert_eq!(row["episodes"], serde_json::json!([4, 4]), "{row}");
            assert_eq!(row["plateau_episode"].as_array().unwrap().len(), 2, "{row}");
        }
        let pick = rows
            .iter()
            .find(|r| r["experiment"] == e && r.get("suggested").is_some())
            .unwrap();
        // Four checkpoints (`--quick` evaluates after every episode) are fewer than the level
        // rule's four windows of five: no run has a level.
        assert_eq!(pick["too_short"], 6, "{pick}");
        assert!(pick["suggested"].is_null(), "{pick}");
    }
    assert!(!rows.iter().any(|r| r["experiment"] == "feasibility"));
    let table = std::fs::read_to_string(out.join("budgets.md")).unwrap();
    assert!(table.contains("| stability | 4 | shielded |"), "{table}");
    // `--curves` derives the same rows again from the curves the JSON keeps.
    let o = xtask()
        .args(["budgets", "--curves"])
        .arg(out.join("budgets.json"))
        .arg("--out")
        .arg(out.join("curves"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let again = json(&out.join("curves/budgets.json"));
    assert_eq!(again["rows"], doc["rows"]);
    let o = xtask()
        .args(["budgets", "--quick", "--episodes", "0", "--out"])
        .arg(out.join("zero"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--episodes"));
    // `--from` reads tuning runs that `train --tuning` wrote, the same table as from its own
    // runs, and refuses a run on the reported split by its folder.
    let train = |dir: &Path, tuning: bool| {
        let mut c = xtask();
        c.args(["train", "--scenario"])
            .arg(root().join("scenarios/optimality.toml"))
            .args(["--method", "shielded", "--episodes", "3"])
            .args([
                "--set",
                "training.warmup_steps=20",
                "--set",
                "training.eval_every=1",
            ])
            .args(["--set", "evaluation.episodes=2", "--out"])
            .arg(dir);
        if tuning {
            c.arg("--tuning");
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let runs = out.join("runs");
    train(&runs.join("shielded-0"), true);
    let o = xtask()
        .args(["budgets", "--from"])
        .arg(&runs)
        .arg("--out")
        .arg(out.join("from"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = std::fs::read_to_string(out.join("from/budgets.md")).unwrap();
    assert!(
        table.contains("| optimality | 3 | shielded | 0 | mean_return (3) | - | - | - | - |"),
        "{table}"
    );
    train(&runs.join("reported"), false);
    let o = xtask()
        .args(["budgets", "--from"])
        .arg(&runs)
        .arg("--out")
        .arg(out.join("from2"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("reported") && err.contains("not a tuning run"),
        "{err}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn the_ablation_study_writes_every_row() {
    let out = temp("ablations");
    let o = xtask()
        .args([
            "reproduce",
            "--study",
            "ablations",
            "--quick",
            "--seeds",
            "2",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = std::fs::read_to_string(out.join("ablations.md")).unwrap();
    let doc = json(&out.join("ablations.json"));
    let rows = doc["rows"].as_array().unwrap();
    for name in [
        "default",
        "crash-time-to-go",
        "no-walls",
        "single-critic",
        "unmasked-rollout",
        "no-slope-bound",
        "random-class-k-init",
        "no-filter-margin",
        "world-frame",
        "ou-noise",
        "update-every-2",
        "paper-exact",
        "linear-gain-0.3",
        "linear-gain-3",
        "slope-bound-2",
        "slope-bound-5",
        "slope-bound-10",
        "slope-bound-20",
        "h0",
        "horizon-1",
        "horizon-10",
        "discrete",
    ] {
        assert!(table.contains(&format!("| {name} |")), "{name} missing");
        let r = rows.iter().find(|r| r["row"] == name).unwrap();
        assert_eq!(
            r["eval"]["success_rate"]["per_seed"]
                .as_array()
                .unwrap()
                .len(),
            2
        );
    }
    // On feasibility the sweeps run; a row without a plan for the second-order car is refused,
    // naming it and the rows that run there.
    let o = xtask()
        .args([
            "reproduce",
            "--study",
            "ablations",
            "--quick",
            "--seeds",
            "1",
            "--only",
            "feasibility",
            "--rows",
            "slope-bound-2,slope-bound-10,horizon-1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc = json(&out.join("ablations.json"));
    let cells: Vec<(String, String)> = doc["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            assert_eq!(r["experiment"], "feasibility");
            (
                r["row"].as_str().unwrap().to_string(),
                r["method"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let want = [
        ("slope-bound-2", "amcbf"),
        ("slope-bound-2", "linear-max"),
        ("slope-bound-10", "linear-max"),
        ("horizon-1", "amcbf"),
    ];
    assert_eq!(
        cells,
        want.map(|(r, m)| (r.to_string(), m.to_string())).to_vec()
    );
    let o = xtask()
        .args([
            "reproduce",
            "--study",
            "ablations",
            "--quick",
            "--only",
            "feasibility",
            "--rows",
            "h0,no-walls",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no-walls not defined on feasibility") && err.contains("slope-bound-20"),
        "{err}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// A run's score and plateau check read its last 10 checkpoints: a scenario whose curve
/// evaluates only a few episodes at fewer of its last checkpoints is refused, naming the file
/// and the key; 10 is accepted.
#[test]
fn a_curve_whose_scored_checkpoints_are_short_is_refused() {
    let plan = |full: usize| {
        xtask()
            .args(["reproduce", "--plan", "--only", "stability", "--set"])
            .arg(format!("evaluation.curve_full={full}"))
            .output()
            .unwrap()
    };
    let o = plan(5);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("stability.toml") && err.contains("evaluation.curve_full = 5"),
        "{err}"
    );
    let o = plan(10);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `--only` takes the experiments' names; another is refused, naming it and the known ones.
#[test]
fn an_unknown_experiment_is_refused_with_the_known_ones() {
    let o = xtask()
        .args(["reproduce", "--plan", "--only", "optimality,optimalty"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("optimalty"), "{err}");
    assert!(
        err.contains("stability") && err.contains("feasibility"),
        "{err}"
    );
    // The known names are accepted, in any order, and planned in report order.
    let o = xtask()
        .args([
            "reproduce",
            "--plan",
            "--seeds",
            "1",
            "--only",
            "stability,optimality",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plan = String::from_utf8_lossy(&o.stdout);
    let first_stability = plan.find("stability").unwrap();
    assert!(plan.find("optimality").unwrap() < first_stability, "{plan}");
    assert!(!plan.contains("feasibility"), "{plan}");
}

/// `reproduce --with amcbf-ctx` runs the contextual method beside the study's seven: its runs,
/// its column in the report's tables and its entry in `summary.json`; a study's own method
/// or an unknown name is refused by name.
#[test]
fn reproduce_with_the_contextual_method_adds_its_runs_and_rows() {
    let out = temp("with-ctx");
    let o = xtask()
        .args([
            "reproduce",
            "--quick",
            "--only",
            "optimality",
            "--seeds",
            "2",
        ])
        .args(["--with", "amcbf-ctx", "--jobs", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8_lossy(&o.stdout);
    assert!(line.contains("x 8 methods x 2 seeds"), "{line}");
    for seed in 0..2 {
        let run = out.join(format!("runs/optimality/amcbf-ctx/seed-{seed}"));
        assert!(run.join("params.json").is_file(), "{}", run.display());
    }
    let summary = json(&out.join("summary.json"));
    let methods: Vec<&str> = summary["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap())
        .collect();
    assert_eq!(methods.last(), Some(&"amcbf-ctx"), "{methods:?}");
    let optimality = &summary["experiments"]["optimality"];
    assert!(optimality["methods"]["amcbf-ctx"].is_object());
    let claims = optimality["claims"].as_array().unwrap();
    assert!(
        claims.iter().any(|c| c["id"] == "optimality.context"),
        "no context claim"
    );
    // What the gate learned: one row of g(c) in (0, 1) a seed, on the context grid.
    let gates = summary["class_k"]["context_gate"]["optimality"]
        .as_array()
        .unwrap();
    let grid = summary["class_k"]["context"].as_array().unwrap().len();
    assert_eq!(gates.len(), 2);
    for g in gates {
        let g = g.as_array().unwrap();
        assert_eq!(g.len(), grid);
        assert!(
            g.iter().all(|v| (0.0..1.0).contains(&v.as_f64().unwrap())),
            "{g:?}"
        );
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("| nominal | amcbf-ctx |"),
        "the method table has no amcbf-ctx column"
    );
    assert!(report.contains("`amcbf-ctx`'s gate"), "no gate paragraph");
    // The plan holds its train commands, which make the same folders.
    let o = xtask()
        .args([
            "reproduce",
            "--quick",
            "--only",
            "optimality",
            "--seeds",
            "2",
        ])
        .args(["--with", "amcbf-ctx", "--plan", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let plan = String::from_utf8_lossy(&o.stdout);
    assert_eq!(plan.lines().count(), 16, "{plan}");
    assert_eq!(plan.matches("--method amcbf-ctx").count(), 2, "{plan}");
    for (bad, says) in [("amcbf", "already"), ("amcbf-x", "unknown method")] {
        let o = xtask()
            .args(["reproduce", "--quick", "--with", bad, "--plan"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says) && err.contains("amcbf-ctx"),
            "{bad}: {err}"
        );
    }
    std::fs::remove_dir_all(&out).unwrap();
}

/// `tune --set` reaches every tuning run's scenario and is recorded with the picks: a smaller
/// slope bound makes it a candidate of its own (the sweep adds the bound); a bad value is refused
/// naming it, and nothing is written.
#[test]
fn tune_set_reaches_the_runs_and_is_recorded_with_the_picks() {
    let dir = temp("tune-set");
    let tune = |set: &str, picks: &Path, out: &Path| {
        xtask()
            .args([
                "tune",
                "--quick",
                "--seeds",
                "1",
                "--only",
                "optimality",
                "--set",
                set,
            ])
            .arg("--picks")
            .arg(picks)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let picks = dir.join("picks.toml");
    let o = tune("class_k.max_slope=4", &picks, &dir);
    assert!(
        o.status.success(),
        "tune failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(&picks).unwrap();
    let value: toml::Value = toml::from_str(&text).unwrap();
    let pick = &value["optimality"];
    assert_eq!(
        pick["overrides"].as_array().unwrap(),
        &vec![toml::Value::String("class_k.max_slope=4".into())]
    );
    let tried: Vec<f64> = pick["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["gains"][0].as_float().unwrap())
        .collect();
    assert_eq!(tried, vec![0.3, 1.0, 2.0, 3.0, 4.0, 5.0]);
    let table = std::fs::read_to_string(dir.join("tune.md")).unwrap();
    assert!(table.contains("`class_k.max_slope=4`"), "{table}");

    let bad = dir.join("bad.toml");
    let o = tune("training.products=f16", &bad, &dir.join("bad"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("optimality.toml") && err.contains("f16"),
        "{err}"
    );
    assert!(!bad.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn seeds_picks_counts_from_a_tuning_pilot_and_refuses_a_reported_study() {
    let (pilot, out) = (temp("seeds-pilot"), temp("seeds-out"));
    let o = xtask()
        .args([
            "reproduce",
            "--quick",
            "--tuning",
            "--only",
            "optimality",
            "--jobs",
            "2",
            "--out",
        ])
        .arg(&pilot)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = xtask()
        .args(["seeds", "--draws", "50", "--from"])
        .arg(&pilot)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let picks = json(&out.join("seeds.json"));
    assert_eq!(picks["family_tests"], 39);
    let p = &picks["picks"][0];
    assert_eq!(p["experiment"], "optimality");
    let seeds = p["seeds"].as_u64().unwrap();
    assert!((10..=30).contains(&seeds), "{p}");
    let claims = p["claims"].as_array().unwrap();
    assert_eq!(claims.len(), 4);
    for c in claims {
        assert_eq!(c["pilot"].as_array().unwrap().len(), 5, "{c}");
        // The curve starts at the fewest seeds that can decide and stops at the count.
        assert_eq!(c["curve"][0][0], 10);
        if let Some(n) = c["needed"].as_u64() {
            let last = c["curve"].as_array().unwrap().last().unwrap();
            assert_eq!(last[0].as_u64(), Some(n));
            assert!(last[1].as_f64().unwrap() >= 0.8);
        }
    }
    // A study on the reported episodes is no pilot.
    let reported = temp("seeds-reported");
    reproduce(&reported, "2");
    let o = xtask()
        .args(["seeds", "--from"])
        .arg(&reported)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("reported episodes"));
}

#[test]
fn the_default_plan_runs_each_experiment_at_its_scenarios_seed_count() {
    let count = |e: &str| -> usize {
        let text = std::fs::read_to_string(root().join(format!("scenarios/{e}.toml"))).unwrap();
        let doc: toml::Value = toml::from_str(&text).unwrap();
        doc["evaluation"]["seeds"]
            .as_integer()
            .map_or(10, |n| n as usize)
    };
    let o = xtask()
        .args(["reproduce", "--plan", "--out"])
        .arg(temp("default-plan"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let plan = String::from_utf8_lossy(&o.stdout);
    let methods = amcbf_ddpg::Method::ALL.len();
    for e in ["optimality", "stability", "feasibility"] {
        let runs = plan
            .lines()
            .filter(|l| l.contains(&format!("runs/{e}/")))
            .count();
        assert_eq!(runs, methods * count(e), "{e}");
        // Seeds 0 to count - 1, each once per method.
        let key = format!("runs/{e}/amcbf/seed-");
        let mut seeds: Vec<usize> = plan
            .lines()
            .filter_map(|l| {
                let at = l.find(&key)? + key.len();
                let digits: String = l[at..].chars().take_while(char::is_ascii_digit).collect();
                digits.parse().ok()
            })
            .collect();
        seeds.sort_unstable();
        assert_eq!(seeds, (0..count(e)).collect::<Vec<_>>(), "{e}");
    }
}
