//! An interrupted `reproduce` picks up where it stopped, and a changed setting makes
//! its runs train again.

use std::path::{Path, PathBuf};
use std::process::Stdio;

use serde_json::Value;

mod common;
use common::xtask;

fn temp(name: &str) -> PathBuf {
    common::temp("resume", name)
}

/// Long enough per run (a few hundred episodes) to be stopped midway, with frequent checkpoints.
const ARGS: [&str; 16] = [
    "reproduce",
    "--quick",
    "--only",
    "optimality",
    "--seeds",
    "2",
    "--jobs",
    "1",
    "--set",
    "training.episodes=300",
    "--set",
    "training.checkpoint_every=20",
    "--set",
    "training.eval_every=50",
    "--out",
    "",
];

fn reproduce(out: &Path, extra: &[&str]) -> String {
    let o = xtask()
        .args(&ARGS[..ARGS.len() - 1])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "reproduce failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    // The closing line (stdout) after the per-run notes (stderr).
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    )
}

fn status(run: &Path) -> Option<String> {
    let text = std::fs::read_to_string(run.join("run.json")).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    v["status"].as_str().map(str::to_string)
}

#[test]
fn an_interrupted_reproduce_resumes_and_gives_the_same_summary() {
    let (whole, cut) = (temp("whole"), temp("cut"));
    let line = reproduce(&whole, &[]);
    assert!(
        line.contains("0 reused, 0 resumed, 12 trained, 2 copied"),
        "{line}"
    );

    // Stop the same command once the first run is complete and the second is midway (it has a
    // checkpoint but is not finished).
    let mut child = xtask()
        .args(&ARGS[..ARGS.len() - 1])
        .arg(&cut)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let first = cut.join("runs/optimality/amcbf/seed-0");
    let second = cut.join("runs/optimality/amcbf/seed-1");
    common::wait_until(
        &mut child,
        "the run never reached the point to stop at",
        "reproduce finished before it could be stopped",
        || {
            let midway = status(&second).as_deref() == Some("started")
                && second.join("checkpoint.safetensors").is_file();
            status(&first).as_deref() == Some("complete") && midway
        },
    );
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(status(&second).as_deref(), Some("started"));
    let before = std::fs::read(first.join("run.json")).unwrap();
    let stamp = std::fs::metadata(first.join("run.json"))
        .unwrap()
        .modified()
        .unwrap();

    let line = reproduce(&cut, &[]);
    assert!(
        line.contains("1 reused, 1 resumed, 10 trained, 2 copied"),
        "closing line: {line}"
    );
    // It resumed midway through its training episodes (checkpoints every 20 of 300), not
    // after its last one.
    let marker = "optimality/amcbf/seed-1: resumed from its checkpoint at episode ";
    let at: usize = line
        .split(marker)
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no resume episode in: {line}"));
    assert!(
        at > 0 && at < 300 && at.is_multiple_of(20),
        "resumed at episode {at}"
    );
    assert_eq!(
        std::fs::read(whole.join("summary.json")).unwrap(),
        std::fs::read(cut.join("summary.json")).unwrap(),
        "summary.json differs from the uninterrupted run's"
    );
    assert_eq!(std::fs::read(first.join("run.json")).unwrap(), before);
    assert_eq!(
        std::fs::metadata(first.join("run.json"))
            .unwrap()
            .modified()
            .unwrap(),
        stamp,
        "the finished run was written again"
    );

    // Nothing left to do: everything is reused; --fresh trains everything again.
    let line = reproduce(&cut, &[]);
    assert!(
        line.contains("14 reused, 0 resumed, 0 trained, 0 copied"),
        "{line}"
    );
    let line = reproduce(&cut, &["--fresh"]);
    assert!(
        line.contains("0 reused, 0 resumed, 12 trained, 2 copied"),
        "{line}"
    );
    assert_eq!(
        std::fs::read(whole.join("summary.json")).unwrap(),
        std::fs::read(cut.join("summary.json")).unwrap()
    );
    for d in [whole, cut] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn a_changed_setting_trains_again_and_a_damaged_folder_is_redone() {
    let dir = temp("changed");
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("optimality.toml");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = std::fs::read_to_string(root.join("scenarios/optimality.toml")).unwrap();
    std::fs::write(&scenario, &text).unwrap();
    let out = dir.join("run");
    let train = || {
        let o = xtask()
            .args([
                "train",
                "--method",
                "linear",
                "--episodes",
                "2",
                "--scenario",
            ])
            .arg(&scenario)
            .args(["--set", "evaluation.episodes=2", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    assert!(train().contains("\ntrained;"));
    assert!(train().contains("reused the complete run folder"));
    // A comment does not change the settings; a value does.
    std::fs::write(&scenario, format!("# a comment\n{text}")).unwrap();
    assert!(train().contains("reused the complete run folder"));
    std::fs::write(
        &scenario,
        text.replace("crash_penalty = 500.0", "crash_penalty = 400.0"),
    )
    .unwrap();
    let line = train();
    assert!(
        line.contains("trained again, because its settings changed"),
        "{line}"
    );
    // A damaged file is noticed and the run redone.
    std::fs::write(out.join("eval_episodes.json"), "[{").unwrap();
    let line = train();
    assert!(line.contains("trained again, because damaged"), "{line}");
    assert!(line.contains("eval_episodes.json"), "{line}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn two_reproduce_processes_into_one_folder_both_finish_with_one_summary() {
    let (shared, alone) = (temp("shared"), temp("alone"));
    let args = |out: &Path| {
        let mut c = xtask();
        c.args(["reproduce", "--quick", "--jobs", "1", "--out"])
            .arg(out);
        c
    };
    // Two at once into the same folder, as a Slurm array launched twice would.
    let (a, b) = (
        args(&shared)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
        args(&shared)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    for child in [a, b] {
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = args(&alone).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The same bytes as one process alone: no run was written by both at once.
    assert_eq!(
        std::fs::read(shared.join("summary.json")).unwrap(),
        std::fs::read(alone.join("summary.json")).unwrap()
    );
}

/// Copies the folder `from` to `to` (files and sub-folders).
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// Every kind of bad checkpoint in a run that stopped midway: `reproduce` names the file and
/// the fault, trains that run again from its start, and gives the summary of an uninterrupted
/// study; a good checkpoint is resumed.
#[test]
fn a_bad_checkpoint_is_named_and_its_run_trained_again_to_the_same_summary() {
    let args = ["--only", "optimality", "--seeds", "1", "--jobs", "1"];
    let root = temp("bad-checkpoint");
    let whole = root.join("whole");
    let quick = |out: &Path| {
        let o = xtask()
            .args(["reproduce", "--quick"])
            .args(args)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stderr),
            String::from_utf8_lossy(&o.stdout)
        );
        assert!(o.status.success(), "reproduce failed: {text}");
        text
    };
    quick(&whole);
    let run = Path::new("runs/optimality/amcbf/seed-0");
    let checkpoint = run.join("checkpoint.safetensors");
    let good = std::fs::read(whole.join(&checkpoint)).unwrap();
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x04;
    let other = std::fs::read(whole.join("runs/optimality/amcbf-h0/seed-0/checkpoint.safetensors"))
        .unwrap();
    let cases: [(&str, Option<Vec<u8>>, &str); 6] = [
        (
            "good",
            Some(good.clone()),
            "resumed from its checkpoint at episode",
        ),
        (
            "truncated",
            Some(good[..good.len() / 3].to_vec()),
            "not a whole safetensors file",
        ),
        ("flipped", Some(flipped), "does not match the recorded"),
        ("version", None, "format_version 7 (this build reads"),
        (
            "other-method",
            Some(other),
            "a checkpoint of run optimality/amcbf-h0/seed-0",
        ),
        (
            "old-json",
            None,
            "is a JSON checkpoint of an earlier version",
        ),
    ];
    for (name, bytes, expected) in cases {
        let out = root.join(name);
        copy_tree(&whole, &out);
        // The run as it stands midway: its manifest says started.
        let manifest = out.join(run).join("run.json");
        let mut m: Value = serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
        m["status"] = "started".into();
        m["result"] = Value::Null;
        std::fs::write(&manifest, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
        let file = out.join(&checkpoint);
        match (name, bytes) {
            (_, Some(b)) => std::fs::write(&file, b).unwrap(),
            ("version", None) => {
                let pattern = format!(r#"\"format_version\":{}"#, amcbf_ddpg::RUN_STATE_VERSION);
                let at = good
                    .windows(pattern.len())
                    .position(|w| w == pattern.as_bytes())
                    .unwrap();
                let mut b = good.clone();
                b[at + pattern.len() - 1] = b'7';
                std::fs::write(&file, b).unwrap();
            }
            _ => {
                std::fs::remove_file(&file).unwrap();
                std::fs::write(file.with_extension("json"), br#"{"format_version":2}"#).unwrap();
            }
        }
        let line = quick(&out);
        assert!(line.contains(expected), "{name}: {line}");
        if name != "good" {
            assert!(
                line.contains("optimality/amcbf/seed-0: redone, because"),
                "{name}: {line}"
            );
        }
        assert_eq!(
            line.contains(" 1 resumed"),
            name == "good",
            "{name}: {line}"
        );
        assert_eq!(
            std::fs::read(whole.join("summary.json")).unwrap(),
            std::fs::read(out.join("summary.json")).unwrap(),
            "{name}: summary.json differs from the uninterrupted study's"
        );
    }
    std::fs::remove_dir_all(root).unwrap();
}
