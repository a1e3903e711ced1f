//! A full disk during a run: the checkpoint that cannot be written stops the run with an error
//! naming the file, the checkpoint before it stays whole, and a rerun with space resumes from it
//! to the same result as an uninterrupted run. On a small tmpfs, which needs root; skipped with
//! a message otherwise.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

mod common;
use common::xtask;

/// `train` of a small amcbf run: long enough (episodes with checkpoints every 20) to fill the
/// disk between two checkpoints.
fn train(out: &Path) -> Command {
    let mut c = xtask();
    c.args(["train", "--method", "amcbf", "--scenario"])
        .arg(common::root().join("scenarios/optimality.toml"));
    for set in [
        "training.episodes=200",
        "training.checkpoint_every=20",
        "training.warmup_steps=64",
        "training.batch_size=16",
        "training.hidden=[32, 32]",
        "training.update_every=8",
        "episode.max_steps=60",
        "evaluation.episodes=3",
        "training.eval_every=50",
    ] {
        c.args(["--set", set]);
    }
    c.arg("--out").arg(out);
    c
}

/// Unmounts the tmpfs when the test ends, passed or not.
struct Mount(PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

#[test]
fn a_full_disk_stops_the_run_naming_the_file_and_a_rerun_with_space_resumes() {
    if !is_root() {
        eprintln!("skipped: mounting a tmpfs for the disk-full test needs root");
        return;
    }
    let disk = common::temp("faults", "tmpfs");
    std::fs::create_dir_all(&disk).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=24m", "tmpfs"])
        .arg(&disk)
        .status()
        .unwrap();
    if !mounted.success() {
        eprintln!("skipped: could not mount a tmpfs ({mounted})");
        return;
    }
    let _mount = Mount(disk.clone());
    let run = disk.join("run");
    let checkpoint = run.join("checkpoint.safetensors");

    // Once the first checkpoint is written, fill the disk to the last byte.
    let mut child = train(&run)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    common::wait_until(
        &mut child,
        "no first checkpoint",
        "the run ended before its first checkpoint",
        || checkpoint.is_file(),
    );
    let filler = disk.join("filler");
    let _ = Command::new("dd")
        .args(["if=/dev/zero", "bs=64k"])
        .arg(format!("of={}", filler.display()))
        .stderr(Stdio::null())
        .status();
    let first = std::fs::read(&checkpoint).unwrap();
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the run went on with a full disk");
    assert!(
        stderr.contains("checkpoint.safetensors") && stderr.contains("No space left on device"),
        "the error names neither the file nor the fault: {stderr}"
    );
    // The checkpoint before is whole and in place, and no temporary file is left.
    assert_eq!(std::fs::read(&checkpoint).unwrap(), first);
    let left: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");

    // With space again, the rerun resumes from it and ends as an uninterrupted run.
    std::fs::remove_file(&filler).unwrap();
    let o = train(&run).output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // From the checkpoint that stood when the disk filled (the first, unless the run was quicker
    // than the filling).
    let at: usize = stdout
        .split("resumed from episode ")
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("not resumed: {stdout}"));
    assert!(
        (20..200).contains(&at) && at.is_multiple_of(20),
        "resumed at {at}"
    );
    let whole = common::temp("faults", "whole");
    let o = train(&whole).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for file in ["params.json", "metrics.json", "returns.csv"] {
        assert_eq!(
            std::fs::read(run.join(file)).unwrap(),
            std::fs::read(whole.join(file)).unwrap(),
            "{file} differs from the uninterrupted run's"
        );
    }
    std::fs::remove_dir_all(whole).unwrap();
}
