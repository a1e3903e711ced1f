//! The command line from end to end, in process through `xtask::main_with` (the parser and the
//! commands of `cargo xtask`): train, then evaluate on another scenario, then report; and the
//! shard-and-merge identity of `reproduce`.

use std::path::{Path, PathBuf};

use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("amcbf-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs `cargo xtask <args>` in process; returns its exit status.
fn xtask(args: &[&str]) -> u8 {
    xtask::main_with(std::iter::once("xtask").chain(args.iter().copied()))
}

fn path(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

fn json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Every method of the study (`reproduce` and `report` need them all).
const METHODS: [&str; 7] = [
    "amcbf",
    "amcbf-h0",
    "linear",
    "linear-max",
    "linear-tuned",
    "shielded",
    "nominal",
];

#[test]
fn train_then_evaluate_then_report() {
    let dir = temp("chain");
    let scenario = root().join("scenarios/stability.toml");
    let runs = dir.join("runs");
    for method in METHODS {
        let out = runs.join(method);
        let status = xtask(&[
            "train",
            "--scenario",
            path(&scenario),
            "--method",
            method,
            "--seed",
            "0",
            "--episodes",
            "2",
            "--set",
            "evaluation.episodes=2",
            "--out",
            path(&out),
        ]);
        assert_eq!(status, 0, "train {method}");
        let m = json(&out.join("metrics.json"));
        assert_eq!(m["method"], method);
        assert_eq!(m["episodes"], if method == "nominal" { 0 } else { 2 });
    }
    // `linear-tuned` trained with the pick of `linear-tuned.toml`, and `linear` without.
    let picks: toml::Value =
        toml::from_str(&std::fs::read_to_string(root().join("linear-tuned.toml")).unwrap())
            .unwrap();
    let picked = picks["stability"]["gains"].clone();
    let config = |m: &str| json(&runs.join(m).join("run.json"));
    let tuned = config("linear-tuned");
    assert_eq!(
        tuned["scenario"]["class_k"]["tuned_gains"],
        serde_json::to_value(&picked).unwrap(),
        "{tuned}"
    );
    assert!(config("linear")["scenario"]["class_k"]
        .get("tuned_gains")
        .is_none());

    // The trained AM-CBF run on the unseen variant, and on a scenario it cannot run on.
    let variant = root().join("scenarios/variants/stability-moved.toml");
    let eval = dir.join("eval");
    let status = xtask(&[
        "evaluate",
        "--run",
        path(&runs.join("amcbf")),
        "--scenario",
        path(&variant),
        "--episodes",
        "2",
        "--out",
        path(&eval),
    ]);
    assert_eq!(status, 0);
    let m = json(&eval.join("metrics.json"));
    assert_eq!(m["scenario"], "stability-moved");
    assert_eq!(m["trained_on"], "stability");
    assert!(m["eval"]["success_rate"].as_f64().is_some());
    assert!(eval.join("trajectories.svg").is_file());
    let other = root().join("scenarios/optimality.toml");
    let status = xtask(&[
        "evaluate",
        "--run",
        path(&runs.join("amcbf")),
        "--scenario",
        path(&other),
    ]);
    assert_eq!(status, 2, "one obstacle for a two-obstacle policy");

    // The seven runs form one seed of one experiment: a report of them.
    let report = dir.join("report");
    let status = xtask(&["report", "--from", path(&runs), "--out", path(&report)]);
    assert_eq!(status, 0);
    let summary = json(&report.join("summary.json"));
    assert_eq!(summary["seeds"], 1);
    let e = &summary["experiments"]["stability"];
    for method in METHODS {
        let trained = json(&runs.join(method).join("metrics.json"));
        assert_eq!(
            e["methods"][method]["eval"]["success_rate"]["per_seed"][0],
            trained["eval"]["success_rate"],
            "{method}: the report reads the run's own numbers"
        );
    }
    // The filter without the learned policy: every method but nominal, whose runs it is.
    let alone = e["filter_alone"].as_object().unwrap();
    for method in METHODS {
        assert_eq!(alone.contains_key(method), method != "nominal", "{method}");
    }
    let nominal = &e["methods"]["nominal"]["eval"]["success_rate"]["per_seed"][0];
    assert_eq!(
        &alone["linear"]["success_rate"]["per_seed"][0], nominal,
        "behind linear's gains (the scenario's) the filter alone is the nominal run"
    );
    let variants = e["generalisation"].as_object().unwrap();
    assert!(variants.contains_key("stability-moved") && variants.contains_key("stability-rotated"));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("Generalisation"));
    // The adaptation sub-tests, one exploratory claim per variant.
    assert!(
        md.contains("stability.moved.beats_linear"),
        "no adaptation claim"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn shards_merged_by_report_give_the_summary_of_one_reproduce() {
    let dir = temp("shards");
    let (whole, a, b, merged) = (
        dir.join("whole"),
        dir.join("a"),
        dir.join("b"),
        dir.join("merged"),
    );
    assert_eq!(xtask(&["reproduce", "--quick", "--out", path(&whole)]), 0);
    assert_eq!(
        xtask(&["reproduce", "--quick", "--shard", "1/2", "--out", path(&a)]),
        0
    );
    assert!(
        !a.join("summary.json").exists(),
        "a shard writes no summary"
    );
    assert_eq!(
        xtask(&["reproduce", "--quick", "--shard", "2/2", "--out", path(&b)]),
        0
    );
    assert_eq!(
        xtask(&[
            "report",
            "--from",
            path(&a),
            path(&b),
            "--out",
            path(&merged)
        ]),
        0
    );
    assert_eq!(
        std::fs::read(whole.join("summary.json")).unwrap(),
        std::fs::read(merged.join("summary.json")).unwrap(),
        "shards 1/2 and 2/2 merged differ from one reproduce --quick"
    );
    // One shard alone is not a study: refused, nothing written.
    let lone = dir.join("lone");
    assert_eq!(
        xtask(&["report", "--from", path(&a), "--out", path(&lone)]),
        1
    );
    assert!(!lone.join("summary.json").exists());
    std::fs::remove_dir_all(dir).unwrap();
}
