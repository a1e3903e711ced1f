//! `cargo xtask fuzz`: the AFL++ harnesses of `fuzz/` (see `amcbf_fuzz`), each for a set time
//! from its committed corpus (`fuzz/corpus/<harness>/`), then the record: executions, coverage,
//! crashes and hangs. Every crash or hang found is copied to `fuzz/regressions/<harness>/`, where
//! the normal test suite runs it (`fuzz/tests/corpus.rs`), and makes the command fail.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};

use crate::output::write_atomic;
use crate::workspace::project_root;

/// What `fuzz` runs.
pub(crate) struct Options {
    /// Minutes per harness.
    pub(crate) minutes: f64,
    /// Only the harness of this name.
    pub(crate) only: Option<String>,
    /// Harnesses run at once.
    pub(crate) jobs: usize,
    /// Write the seed corpora instead of fuzzing.
    pub(crate) write_corpus: bool,
    /// Folder of the record.
    pub(crate) out: PathBuf,
}

/// One harness's run, from AFL++'s `fuzzer_stats`.
struct Record {
    name: String,
    seconds: f64,
    execs: u64,
    corpus: u64,
    coverage: String,
    crashes: Vec<PathBuf>,
    hangs: Vec<PathBuf>,
}

/// Runs the command (see the module's documentation).
pub(crate) fn run(o: &Options) -> anyhow::Result<()> {
    let root = project_root();
    let corpus = root.join("fuzz/corpus");
    if o.write_corpus {
        amcbf_fuzz::write_seed_corpus(&corpus)
            .with_context(|| format!("writing the seed corpora under {}", corpus.display()))?;
        println!("seed corpora written under {}", corpus.display());
        return Ok(());
    }
    let names: Vec<&str> = amcbf_fuzz::HARNESSES.iter().map(|(n, _)| *n).collect();
    let chosen: Vec<&str> = match &o.only {
        Some(only) if !names.contains(&only.as_str()) => {
            bail!(
                "--only {only}: no such harness (there are: {})",
                names.join(", ")
            )
        }
        Some(only) => vec![only.as_str()],
        None => names,
    };
    if !(o.minutes > 0.0 && o.minutes.is_finite()) {
        bail!("--minutes {}: a positive number of minutes", o.minutes);
    }
    let target = root.join("target/fuzz");
    build_harnesses(&root, &target)?;
    let records: Vec<anyhow::Result<Record>> = std::thread::scope(|s| {
        let mut records = Vec::new();
        for wave in chosen.chunks(o.jobs.max(1)) {
            let handles: Vec<_> = wave
                .iter()
                .map(|name| s.spawn(|| fuzz_one(name, &corpus, &target, o.minutes)))
                .collect();
            records.extend(
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a fuzz thread")),
            );
        }
        records
    });
    let records = records.into_iter().collect::<anyhow::Result<Vec<_>>>()?;
    let mut found = 0;
    for r in &records {
        let kept = root.join("fuzz/regressions").join(&r.name);
        for input in r.crashes.iter().chain(&r.hangs) {
            let bytes = std::fs::read(input)?;
            let file = kept.join(amcbf_nets::Fnv1a::of(&bytes));
            amcbf_nets::write_atomic(&file, &bytes)
                .with_context(|| format!("writing {}", file.display()))?;
            found += 1;
        }
    }
    let record = render(&records, o.minutes);
    print!("{record}");
    write_atomic(&o.out.join("record.md"), &record)?;
    if found > 0 {
        bail!("{found} crash(es) or hang(s), kept under fuzz/regressions/: fix them, then `cargo test -p amcbf-fuzz` runs them");
    }
    Ok(())
}

/// Builds the AFL++ binaries of the harnesses into `target` (cargo-afl must be installed).
fn build_harnesses(root: &Path, target: &Path) -> anyhow::Result<()> {
    let afl = Command::new("cargo").args(["afl", "--version"]).output();
    if !afl.is_ok_and(|out| out.status.success()) {
        bail!("cargo-afl is not installed: cargo install cargo-afl --version 0.18.2 --locked");
    }
    let status = Command::new("cargo")
        .current_dir(root)
        .env("CARGO_TARGET_DIR", target)
        .args([
            "afl",
            "build",
            "--release",
            "-p",
            "amcbf-fuzz",
            "--features",
            "afl",
            "--bins",
        ])
        .status()
        .context("running cargo afl build")?;
    if !status.success() {
        bail!("cargo afl build failed ({status})");
    }
    Ok(())
}

/// Runs one harness for `minutes` from its corpus and reads its record.
fn fuzz_one(name: &str, corpus: &Path, target: &Path, minutes: f64) -> anyhow::Result<Record> {
    let out = target.join("out").join(name);
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("clearing {}", out.display()))?;
    }
    std::fs::create_dir_all(target.join("out"))
        .with_context(|| format!("creating {}", target.join("out").display()))?;
    let seconds = (minutes * 60.0).round().max(1.0) as u64;
    let t0 = Instant::now();
    let o = Command::new("cargo")
        .env("AFL_NO_UI", "1")
        .env("AFL_SKIP_CPUFREQ", "1")
        .env("AFL_I_DONT_CARE_ABOUT_MISSING_CRASHES", "1")
        .env("AFL_NO_AFFINITY", "1")
        .args([
            "afl",
            "fuzz",
            "-V",
            &seconds.to_string(),
            "-t",
            "2000",
            "-i",
        ])
        .arg(corpus.join(name))
        .arg("-o")
        .arg(&out)
        .arg("--")
        .arg(target.join("release").join(format!("fuzz_{name}")))
        .output()
        .with_context(|| format!("running cargo afl fuzz for {name}"))?;
    let stats = out.join("default/fuzzer_stats");
    let text = std::fs::read_to_string(&stats).with_context(|| {
        format!(
            "{name}: AFL++ left no {} ({}): {}",
            stats.display(),
            o.status,
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .rev()
                .take(15)
                .collect::<Vec<_>>()
                .join("\n")
        )
    })?;
    let field = |key: &str| {
        text.lines()
            .find_map(|l| {
                let (k, v) = l.split_once(':')?;
                (k.trim() == key).then(|| v.trim().to_string())
            })
            .unwrap_or_default()
    };
    let inputs = |dir: &str| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(out.join("default").join(dir))
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("id:"))
            })
            .collect();
        v.sort();
        v
    };
    Ok(Record {
        name: name.to_string(),
        seconds: t0.elapsed().as_secs_f64(),
        execs: field("execs_done").parse().unwrap_or(0),
        corpus: field("corpus_count").parse().unwrap_or(0),
        coverage: field("bitmap_cvg"),
        crashes: inputs("crashes"),
        hangs: inputs("hangs"),
    })
}

/// The record as a Markdown table.
fn render(records: &[Record], minutes: f64) -> String {
    let mut s = format!(
        "# Fuzzing record\n\n`cargo xtask fuzz --minutes {minutes}`: AFL++ ({}) on each harness of `fuzz/` from its committed corpus.\n\n| harness | minutes | executions | per second | corpus | coverage | crashes | hangs |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        afl_version()
    );
    for r in records {
        s += &format!(
            "| {} | {:.1} | {} | {:.0} | {} | {} | {} | {} |\n",
            r.name,
            r.seconds / 60.0,
            r.execs,
            r.execs as f64 / r.seconds.max(1e-9),
            r.corpus,
            r.coverage,
            r.crashes.len(),
            r.hangs.len()
        );
    }
    s
}

/// `cargo afl --version`'s line.
fn afl_version() -> String {
    Command::new("cargo")
        .args(["afl", "--version"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default()
}

/// The arguments of `fuzz`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Minutes per harness.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) minutes: f64,
    /// Only this harness (scenario, checkpoint, params, qp).
    #[arg(long)]
    pub(crate) only: Option<String>,
    /// Harnesses fuzzed at once (default: the machine's cores).
    #[arg(long)]
    pub(crate) jobs: Option<usize>,
    /// Write the seed corpora into fuzz/corpus/ instead (after a format changes).
    #[arg(long)]
    pub(crate) write_corpus: bool,
    /// Folder of the record (record.md).
    #[arg(long, default_value = "results/fuzz")]
    pub(crate) out: PathBuf,
}

/// The `fuzz` command.
pub(crate) fn command(args: Args) -> anyhow::Result<bool> {
    run(&Options {
        minutes: args.minutes,
        only: args.only,
        jobs: crate::jobs_or_cores(args.jobs),
        write_corpus: args.write_corpus,
        out: args.out,
    })?;
    Ok(true)
}
