//! Every committed corpus file and every crash the fuzzers found (`regressions/<harness>/`) goes
//! through its harness without a panic; the seeds are what they stand for (the checkpoint
//! resumes, the parameters load, the scenarios and QPs are valid), so that fuzzing starts deep.

use std::path::{Path, PathBuf};

use amcbf_ddpg::Trainer;
use amcbf_envs::Scenario;

fn files(folder: &str, harness: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(folder)
        .join(harness);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

#[test]
fn every_corpus_file_and_every_crash_found_passes_its_harness() {
    for (name, harness) in amcbf_fuzz::HARNESSES {
        let seeds = files("corpus", name);
        assert!(!seeds.is_empty(), "no seed corpus for {name}");
        for file in seeds.iter().chain(&files("regressions", name)) {
            harness(&std::fs::read(file).unwrap());
        }
    }
}

#[test]
fn the_seeds_are_valid_inputs() {
    let scenarios = amcbf_fuzz::scenarios_dir().join("variants/fuzz.toml");
    for file in files("corpus", "scenario") {
        let text = std::fs::read_to_string(&file).unwrap();
        Scenario::parse(&text, &scenarios).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    }
    let cfg = amcbf_fuzz::harness_config();
    let checkpoint = &files("corpus", "checkpoint")[0];
    let resumed = Trainer::resume(cfg.clone(), checkpoint).unwrap_or_else(|e| {
        panic!("{e}: after a change of format or of the harness run, `cargo xtask fuzz --write-corpus`")
    });
    assert_eq!(resumed.episodes_done(), 2);
    let mut t = Trainer::new(cfg).unwrap();
    t.load_params(&files("corpus", "params")[0]).unwrap();
}
