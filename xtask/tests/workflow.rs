//! The research workflow through the real binary: `evaluate` on another scenario,
//! `reproduce --plan`, and the Slurm script of `docs/cluster.md` run with its array variables
//! set by hand, merged with `report --from`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_xtask")
}

mod common;
use common::{json, root};

fn temp(name: &str) -> PathBuf {
    common::temp("workflow", name)
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// `xtask report --from FROM --out OUT`.
fn report(from: &Path, out: &Path) -> Output {
    Command::new(bin())
        .args(["report", "--from"])
        .arg(from)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// `xtask evaluate --run RUN --scenario SCENARIO` with `extra` arguments.
fn evaluate(run: &Path, scenario: &str, extra: &[&str]) -> Output {
    Command::new(bin())
        .args(["evaluate", "--run"])
        .arg(run)
        .arg("--scenario")
        .arg(root().join(scenario))
        .args(extra)
        .output()
        .unwrap()
}

fn train(out: &Path, scenario: &str, method: &str) {
    ok(Command::new(bin())
        .args(["train", "--scenario"])
        .arg(root().join(scenario))
        .args(["--method", method, "--episodes", "2", "--out"])
        .arg(out)
        .output()
        .unwrap());
}

#[test]
fn evaluate_writes_its_files_on_a_variant_and_refuses_a_mismatch_with_status_2() {
    let dir = temp("evaluate");
    let run = dir.join("run");
    train(&run, "scenarios/optimality.toml", "amcbf");
    let out = dir.join("eval");
    ok(evaluate(
        &run,
        "scenarios/variants/optimality-rotated.toml",
        &["--episodes", "3", "--out", out.to_str().unwrap()],
    ));
    for f in ["metrics.json", "eval_episodes.json", "trajectories.svg"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let (evaluated, trained) = (
        json(&out.join("metrics.json")),
        json(&run.join("metrics.json")),
    );
    let keys = |v: &Value| {
        let mut k: Vec<String> = v["eval"].as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(keys(&evaluated), keys(&trained));
    assert_eq!(evaluated["scenario"], "optimality-rotated");
    let episodes = json(&out.join("eval_episodes.json"));
    assert_eq!(episodes.as_array().unwrap().len(), 3);
    // The same command gives the same numbers.
    let again = dir.join("again");
    ok(evaluate(
        &run,
        "scenarios/variants/optimality-rotated.toml",
        &["--episodes", "3", "--out", again.to_str().unwrap()],
    ));
    assert_eq!(
        std::fs::read(out.join("eval_episodes.json")).unwrap(),
        std::fs::read(again.join("eval_episodes.json")).unwrap()
    );

    for (scenario, says) in [
        ("scenarios/feasibility.toml", "system.kind is second_order"),
        (
            "scenarios/stability.toml",
            "2 obstacle(s) give an observation",
        ),
    ] {
        let o = evaluate(&run, scenario, &[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{scenario}: {err}");
        assert!(err.contains(says), "{scenario}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_plan_and_the_slurm_script_give_the_summary_of_one_reproduce() {
    let dir = temp("cluster");
    let whole = dir.join("whole");
    ok(Command::new(bin())
        .args(["reproduce", "--quick", "--seeds", "2", "--out"])
        .arg(&whole)
        .output()
        .unwrap());

    // The Slurm array, task by task, with the variables Slurm would set (0-based array).
    let shared = dir.join("cluster");
    for task in 0..3 {
        let line = ok(Command::new("bash")
            .arg(root().join("docs/slurm-reproduce.sh"))
            .arg("--quick")
            .args(["--seeds", "2"])
            .current_dir(root())
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env("SLURM_ARRAY_TASK_MIN", "0")
            .env("SLURM_ARRAY_TASK_COUNT", "3")
            .env("SLURM_CPUS_PER_TASK", "1")
            .env("AMCBF_OUT", &shared)
            .env("XTASK", bin())
            .output()
            .unwrap());
        assert!(
            line.contains(&format!("slice {}/3", task + 1)),
            "task {task}: {line}"
        );
    }
    let merged = dir.join("merged");
    ok(report(&shared, &merged));
    assert_eq!(
        std::fs::read(whole.join("summary.json")).unwrap(),
        std::fs::read(merged.join("summary.json")).unwrap(),
        "the merged slices differ from one reproduce"
    );
    for f in ["summary.csv", "report.md", "figures/class_k.svg"] {
        assert!(merged.join(f).is_file(), "{f} missing");
    }

    // Without the array variables the script refuses to start.
    let o = Command::new("bash")
        .arg(root().join("docs/slurm-reproduce.sh"))
        .env_remove("SLURM_ARRAY_TASK_ID")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("Slurm array job"));

    // The plan: one `cargo xtask train` line per run; each, run by hand, makes the same folder.
    let planned = dir.join("planned");
    let plan = ok(Command::new(bin())
        .args(["reproduce", "--quick", "--seeds", "2", "--plan", "--out"])
        .arg(&planned)
        .output()
        .unwrap());
    let lines: Vec<&str> = plan.lines().collect();
    assert_eq!(lines.len(), 3 * amcbf_ddpg::Method::ALL.len() * 2, "{plan}");
    for line in &lines {
        assert!(
            line.starts_with("cargo xtask train --scenario scenarios/"),
            "{line}"
        );
        let command = line.replacen("cargo xtask", bin(), 1);
        ok(Command::new("sh")
            .args(["-c", &command])
            .current_dir(root())
            .output()
            .unwrap());
    }
    let from_plan = dir.join("from-plan");
    ok(report(&planned, &from_plan));
    assert_eq!(
        std::fs::read(whole.join("summary.json")).unwrap(),
        std::fs::read(from_plan.join("summary.json")).unwrap(),
        "the plan's train commands differ from one reproduce"
    );

    // A missing run and a half-written one are named, and nothing is written.
    let seed = planned.join("runs/stability/linear/seed-1");
    std::fs::remove_dir_all(&seed).unwrap();
    let broken = dir.join("broken");
    let o = report(&planned, &broken);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("missing run stability/linear/seed-1"), "{err}");
    assert!(!broken.join("summary.json").exists());
    let half = planned.join("runs/stability/nominal/seed-0");
    std::fs::remove_file(half.join("run.json")).unwrap();
    let o = report(&planned, &broken);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("stability/nominal/seed-0") && err.contains("no run.json"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_run_that_trains_as_another_is_copied_and_is_the_run_its_train_command_makes() {
    // `linear-tuned` at `linear`'s gains (as at the committed pick on feasibility): `reproduce`
    // trains `linear` and copies it under `linear-tuned`'s name.
    let same = [
        "--set",
        "class_k.linear_gains=[2, 2]",
        "--set",
        "class_k.tuned_gains=[2, 2]",
    ];
    // `reproduce --quick` of feasibility, one seed, into `out`, with `extra` arguments.
    let reproduce = |out: &Path, extra: &[&str]| {
        ok(Command::new(bin())
            .args([
                "reproduce",
                "--quick",
                "--only",
                "feasibility",
                "--seeds",
                "1",
            ])
            .args(extra)
            .arg("--out")
            .arg(out)
            .args(same)
            .output()
            .unwrap())
    };
    let dir = temp("twins");
    let whole = dir.join("whole");
    let line = reproduce(&whole, &[]);
    assert!(line.contains("1 copied"), "{line}");
    let timings = json(&whole.join("timings.json"));
    let outcome = |m: &str| {
        timings["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["method"] == m)
            .map(|r| r["outcome"].as_str().unwrap().to_string())
    };
    assert_eq!(outcome("linear").as_deref(), Some("trained"));
    assert_eq!(outcome("linear-tuned").as_deref(), Some("copied"));
    // `linear-max` has other gains; `shielded` has the same but trains otherwise.
    assert_eq!(outcome("linear-max").as_deref(), Some("trained"));
    assert_eq!(outcome("shielded").as_deref(), Some("trained"));

    // The copy is byte for byte what its own train command (from the plan) makes.
    let planned = dir.join("planned");
    let plan = reproduce(&planned, &["--plan"]);
    let command = plan
        .lines()
        .find(|l| l.contains("--method linear-tuned"))
        .expect("the plan has the linear-tuned run")
        .replacen("cargo xtask", bin(), 1);
    ok(Command::new("sh")
        .args(["-c", &command])
        .current_dir(root())
        .output()
        .unwrap());
    let (copied, trained) = (
        whole.join("runs/feasibility/linear-tuned/seed-0"),
        planned.join("runs/feasibility/linear-tuned/seed-0"),
    );
    for f in [
        "metrics.json",
        "params.json",
        "returns.csv",
        "eval_episodes.json",
        "variants.json",
    ] {
        assert_eq!(
            std::fs::read(copied.join(f)).unwrap(),
            std::fs::read(trained.join(f)).unwrap(),
            "{f} differs"
        );
    }
    let (a, b) = (
        json(&copied.join("run.json")),
        json(&trained.join("run.json")),
    );
    assert_eq!(a["fingerprint"], b["fingerprint"]);
    assert_eq!(a["result"]["eval"], b["result"]["eval"]);
    assert_eq!(a["result"]["episodes"], b["result"]["episodes"]);
    assert_eq!(a["result"]["curve"], b["result"]["curve"]);
    std::fs::remove_dir_all(dir).unwrap();
}
