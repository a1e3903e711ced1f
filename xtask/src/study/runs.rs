//! Run folders: what one run is made from ([`RunSpec`]), how it is done or reused
//! ([`execute`]), and how a finished folder is read back ([`load`]).
//!
//! A run folder holds `run.json` (the manifest: what the run was made from, its fingerprint, its
//! status and, once complete, its results), `metrics.json`, `returns.csv`, `params.json`,
//! `eval_episodes.json`, `variants.json` (its evaluation on the experiment's variant scenarios)
//! and, for learners, `checkpoint.safetensors` (not for a run copied from its twin, see
//! [`RunSpec::twin_key`]: that one is complete). `run.json` is written first with status `started` and
//! last with status `complete`, so a folder whose manifest says `complete` has every file.
//! Everything `reproduce` and `report` summarise is read back from these folders, so a summary
//! does not depend on where or in how many pieces its runs were made.

use std::path::{Path, PathBuf};
use std::time::Instant;

use amcbf_ddpg::{CurvePoint, EpisodeLog, Method, Progress, RunConfig};
use amcbf_envs::{EpisodeRecord, EvalMetrics, Scenario};
use amcbf_nets::Fnv1a;
use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use crate::output::write_atomic;
use crate::study::train::{train, write_run, Checkpointing};

/// Version of the run-folder layout; a folder of another version is redone.
const RUN_FORMAT: u32 = 1;

/// The budgets of `--quick` as scenario overrides (so that they are recorded, fingerprinted and
/// printable as `--set` arguments): a smoke run of the whole pipeline in about a second.
pub(crate) fn quick_overrides(file: &Path) -> anyhow::Result<Vec<String>> {
    let s = Scenario::load(file).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok([
        "training.episodes=3".to_string(),
        "training.warmup_steps=64".into(),
        "training.batch_size=16".into(),
        "training.hidden=[32, 32]".into(),
        "training.update_every=8".into(),
        format!("episode.max_steps={}", s.episode.max_steps.min(60)),
        "evaluation.episodes=3".into(),
        "training.eval_every=1".into(),
    ]
    .into())
}

/// The variant scenarios of an experiment: `<dir of the file>/variants/<stem>-*.toml`, sorted.
pub(crate) fn variant_files(file: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let stem = file
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    let dir = file
        .parent()
        .unwrap_or_else(|| Path::new("."))
        .join("variants");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(Vec::new());
    };
    let mut files = Vec::new();
    for entry in entries {
        let p = entry
            .with_context(|| format!("reading {}", dir.display()))?
            .path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name.starts_with(&format!("{stem}-")) && name.ends_with(".toml") {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

/// A variant scenario, resolved with the run's overrides.
#[derive(Clone, Debug)]
pub(crate) struct Variant {
    /// The file's stem, e.g. `optimality-mirrored`.
    pub(crate) name: String,
    pub(crate) file: PathBuf,
    pub(crate) scenario: Scenario,
}

/// What one run is made from.
#[derive(Clone, Debug)]
pub(crate) struct RunSpec {
    /// The experiment (the scenario file's stem).
    pub(crate) experiment: String,
    pub(crate) file: PathBuf,
    /// Every override after the file, in order: `--quick`'s budgets, then `--set`.
    pub(crate) overrides: Vec<String>,
    /// The scenario after the overrides.
    pub(crate) scenario: Scenario,
    pub(crate) variants: Vec<Variant>,
    pub(crate) method: Method,
    pub(crate) seed: u64,
    /// The run folder.
    pub(crate) dir: PathBuf,
    /// FNV-1a of the scenario file's bytes when it was loaded (provenance in `run.json`).
    file_hash: String,
}

/// The fingerprint of what a run trains: the scenario after overrides (every setting, not the
/// file's comments), the method, the seed and the folder format.
fn fingerprint(scenario: &Scenario, method: Method, seed: u64) -> String {
    let v = serde_json::json!({
        "format": RUN_FORMAT,
        "scenario": scenario,
        "method": method.name(),
        "seed": seed,
    });
    Fnv1a::of(v.to_string().as_bytes())
}

impl RunSpec {
    /// Loads and validates the scenario (and its variants) with the overrides.
    pub(crate) fn new(
        file: &Path,
        overrides: &[String],
        method: Method,
        seed: u64,
        dir: PathBuf,
    ) -> anyhow::Result<Self> {
        let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
        let scenario =
            Scenario::load_with_overrides(file, overrides).map_err(|e| anyhow::anyhow!("{e}"))?;
        // A run's score and its plateau check read the last 2 x LAST_CHECKPOINTS checkpoints:
        // those must evaluate every episode (validation allows `curve_full` only with
        // `curve_episodes`).
        let need = 2 * crate::study::summary::LAST_CHECKPOINTS;
        if let Some(full) = scenario.evaluation.curve_full.filter(|&f| f < need) {
            anyhow::bail!(
                "{}: evaluation.curve_full = {full}: a run's score and plateau check read its last {need} checkpoints, so at least {need} must evaluate every episode",
                file.display()
            );
        }
        // A variant is one task: it inherits its base's family (`extends`), never draws from it.
        let mut single = overrides.to_vec();
        single.push("tasks.enabled=false".to_string());
        let mut variants = variant_files(file)?
            .into_iter()
            .map(|f| {
                let scenario = Scenario::load_with_overrides(&f, &single)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                Ok(Variant {
                    name: stem(&f),
                    file: f,
                    scenario,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        if scenario.tasks.as_ref().is_some_and(|t| t.draws()) {
            // Trained on a family of tasks: also evaluated on the scenario's own task (the
            // paper's), beside the held-out tasks of its own evaluation.
            let mut own = overrides.to_vec();
            own.push("tasks.enabled=false".to_string());
            variants.insert(
                0,
                Variant {
                    name: format!("{}-own-task", stem(file)),
                    file: file.to_path_buf(),
                    scenario: Scenario::load_with_overrides(file, &own)
                        .map_err(|e| anyhow::anyhow!("{e}"))?,
                },
            );
        }
        for v in &variants {
            crate::study::evaluate::compatible(&scenario, &v.scenario, &v.file)?;
        }
        Ok(Self {
            experiment: stem(file),
            file: file.to_path_buf(),
            overrides: overrides.to_vec(),
            scenario,
            variants,
            method,
            seed,
            dir,
            file_hash: Fnv1a::of(&bytes),
        })
    }

    /// The same scenario and variants (loaded once) for another method, seed and folder.
    pub(crate) fn for_run(&self, method: Method, seed: u64, dir: PathBuf) -> Self {
        Self {
            method,
            seed,
            dir,
            ..self.clone()
        }
    }

    /// The fingerprint of what the run trains (see [`fingerprint`]).
    pub(crate) fn fingerprint(&self) -> String {
        fingerprint(&self.scenario, self.method, self.seed)
    }

    /// The trainer's view of the run.
    fn config(&self) -> RunConfig {
        RunConfig {
            scenario: self.scenario.clone(),
            method: self.method,
            seed: self.seed,
        }
    }

    /// What the run trains, when another method's run of the same scenario and seed can train
    /// exactly the same: the methods that pass their actions through the filter with fixed
    /// linear class-K functions (`linear`, `linear-max`, `linear-tuned`) differ only in their
    /// gains, so two of them at the same gains make the same run, bit for bit, under two names
    /// (`linear-tuned` = `linear-max` on optimality and = `linear` on feasibility, at the
    /// committed picks). `None` for every other method. The scenario's `class_k.tuned_gains`
    /// is left out: only `linear-tuned` reads it, through its gains.
    pub(crate) fn twin_key(&self) -> anyhow::Result<Option<String>> {
        if self.method == Method::Nominal || !self.method.filter_in_learner() {
            return Ok(None);
        }
        let Some(gains) = self.config().fixed_gains()? else {
            return Ok(None);
        };
        let mut scenario = self.scenario.clone();
        scenario.class_k.tuned_gains = None;
        let v = serde_json::json!({
            "format": RUN_FORMAT,
            "scenario": scenario,
            "gains": gains,
            "seed": self.seed,
        });
        Ok(Some(Fnv1a::of(v.to_string().as_bytes())))
    }

    /// The fingerprint of the variant evaluations (their scenarios after overrides).
    fn variants_fingerprint(&self) -> String {
        let v: Vec<_> = self
            .variants
            .iter()
            .map(|v| serde_json::json!({ "name": v.name, "scenario": v.scenario }))
            .collect();
        let v = serde_json::json!({ "variants": v, "filter_alone": true });
        Fnv1a::of(v.to_string().as_bytes())
    }

    /// The run as one `xtask train` command line (paths relative to `root` where they are
    /// inside it).
    pub(crate) fn train_command(&self, root: &Path) -> String {
        let rel = |p: &Path| crate::output::relative(p, root);
        let mut args = vec![
            "cargo xtask train".to_string(),
            format!("--scenario {}", shell_word(&rel(&self.file))),
            format!("--method {}", self.method.name()),
            format!("--seed {}", self.seed),
        ];
        for o in &self.overrides {
            args.push(format!("--set {}", shell_word(o)));
        }
        args.push(format!("--out {}", shell_word(&rel(&self.dir))));
        args.join(" ")
    }
}

fn stem(file: &Path) -> String {
    file.file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario")
        .to_string()
}

/// `word`, quoted for a POSIX shell when it needs it.
fn shell_word(word: &str) -> String {
    let plain = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c));
    if plain {
        word.to_string()
    } else {
        format!("'{}'", word.replace('\'', r"'\''"))
    }
}

/// A run folder's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Status {
    /// Training began; results may be missing (a checkpoint may exist).
    Started,
    /// Every file is written.
    Complete,
}

/// What a run produced, as `reproduce` and `report` need it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct RunResult {
    pub(crate) eval: EvalMetrics,
    pub(crate) episodes: Vec<EpisodeLog>,
    pub(crate) curve: Vec<CurvePoint>,
    pub(crate) updates: usize,
    pub(crate) skipped_updates: usize,
    /// The class-K functions on [`crate::workspace::class_k_grid`], one row per function.
    pub(crate) class_k_samples: Vec<Vec<f64>>,
    /// Wall time of the session that finished the run.
    pub(crate) seconds: f64,
}

/// `run.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Manifest {
    pub(crate) format: u32,
    pub(crate) status: Status,
    pub(crate) experiment: String,
    pub(crate) method: Method,
    pub(crate) seed: u64,
    pub(crate) fingerprint: String,
    /// The scenario file and the FNV-1a hash of its bytes (provenance).
    pub(crate) scenario_file: String,
    pub(crate) scenario_file_hash: String,
    pub(crate) overrides: Vec<String>,
    /// The scenario after overrides.
    pub(crate) scenario: Scenario,
    pub(crate) result: Option<RunResult>,
}

/// One variant evaluation of a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct VariantEval {
    pub(crate) name: String,
    pub(crate) eval: EvalMetrics,
}

/// `variants.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Variants {
    fingerprint: String,
    evals: Vec<VariantEval>,
    /// The nominal controller behind the run's class-K functions on the run's own evaluation
    /// episodes (the filter without the learned policy); none for `nominal` itself.
    #[serde(default)]
    filter_alone: Option<EvalMetrics>,
}

/// A complete run folder, read back.
#[derive(Clone, Debug)]
pub(crate) struct Record {
    pub(crate) dir: PathBuf,
    pub(crate) manifest: Manifest,
    pub(crate) eval_episodes: Vec<EpisodeRecord>,
    pub(crate) variants: Vec<VariantEval>,
    /// See `Variants::filter_alone`.
    pub(crate) filter_alone: Option<EvalMetrics>,
}

impl Record {
    /// The results (present: a record is complete).
    pub(crate) fn result(&self) -> &RunResult {
        self.manifest
            .result
            .as_ref()
            .expect("a record's manifest is complete")
    }
}

/// How a run was obtained.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// A complete folder with the same fingerprint was kept.
    Reused,
    /// Continued from the checkpoint of an interrupted run.
    Resumed { from_episode: usize },
    /// Trained from the start; `why` says what was wrong with an earlier folder, if any.
    Trained { why: Option<String> },
    /// Made from the run of `from` that trains the same ([`RunSpec::twin_key`]): its files
    /// under this run's name, its variants evaluated again.
    Copied { from: Method },
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a valid file", path.display()))
}

/// Reads `dir/run.json`: `None` when there is none.
pub(crate) fn manifest(dir: &Path) -> anyhow::Result<Option<Manifest>> {
    let path = dir.join("run.json");
    if !path.exists() {
        return Ok(None);
    }
    let m: Manifest = read_json(&path)?;
    if m.format != RUN_FORMAT {
        bail!(
            "{}: run-folder format {} (this build writes {RUN_FORMAT})",
            path.display(),
            m.format
        );
    }
    Ok(Some(m))
}

/// Reads a complete run folder; an error names the folder and what is missing or damaged.
pub(crate) fn load(dir: &Path) -> anyhow::Result<Record> {
    let Some(manifest) = manifest(dir)? else {
        bail!(
            "{}: no run.json (not a run folder, or a run that stopped before it began)",
            dir.display()
        );
    };
    if manifest.status != Status::Complete || manifest.result.is_none() {
        bail!(
            "{}: the run did not finish (status {:?})",
            dir.display(),
            manifest.status
        );
    }
    if fingerprint(&manifest.scenario, manifest.method, manifest.seed) != manifest.fingerprint {
        bail!(
            "{}: run.json is damaged (its settings do not match its fingerprint)",
            dir.display()
        );
    }
    let eval_episodes = read_json(&dir.join("eval_episodes.json"))?;
    let variants: Variants = read_json(&dir.join("variants.json"))?;
    for f in ["metrics.json", "returns.csv", "params.json"] {
        if !dir.join(f).is_file() {
            bail!("{}: {f} is missing", dir.display());
        }
    }
    Ok(Record {
        dir: dir.to_path_buf(),
        manifest,
        eval_episodes,
        variants: variants.evals,
        filter_alone: variants.filter_alone,
    })
}

/// The files a run writes (removed before a run is redone).
const RUN_FILES: [&str; 8] = [
    "run.json",
    "metrics.json",
    "returns.csv",
    "params.json",
    "eval_episodes.json",
    "variants.json",
    "checkpoint.safetensors",
    LEGACY_CHECKPOINT,
];

/// The JSON checkpoint of builds before safetensors: never resumed, the run is trained again.
const LEGACY_CHECKPOINT: &str = "checkpoint.json";

/// Does the run of `spec` in its folder, or reuses what is there: a complete folder with the
/// same fingerprint is kept, an interrupted one resumes from its checkpoint, anything else is
/// trained again (`fresh` ignores what is there), or, with `twin` (a finished run that trains
/// the same, [`RunSpec::twin_key`]), copied from it. Returns the folder read back.
///
/// The run folder is locked for the call (and a twin's folder while it is copied), so two
/// processes given the same `--out` never write one run at once: the second waits, then finds
/// the run complete and reuses it.
pub(crate) fn execute(
    spec: &RunSpec,
    twin: Option<&RunSpec>,
    fresh: bool,
    progress: &mut dyn FnMut(&Progress),
) -> anyhow::Result<(Record, Outcome)> {
    // Always the run's own lock first, then its source's: no two processes wait on each other.
    let _own = RunLock::acquire(&spec.dir)?;
    let _source = twin.map(|t| RunLock::acquire(&t.dir)).transpose()?;
    execute_locked(spec, twin, fresh, progress)
}

/// An exclusive lock on a run folder: the file `.<folder>.lock` beside it, locked for as long as
/// this value lives (the system releases it if the process dies).
pub(crate) struct RunLock {
    _file: std::fs::File,
}

impl RunLock {
    /// Locks the run folder `dir`, waiting (and saying so on stderr) while another process holds
    /// it.
    pub(crate) fn acquire(dir: &Path) -> anyhow::Result<Self> {
        let name = dir
            .file_name()
            .with_context(|| format!("{}: not a run folder", dir.display()))?;
        let parent = dir.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
        let path = parent.join(format!(".{}.lock", name.to_string_lossy()));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("opening the lock {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                eprintln!(
                    "{}: another process is writing this run; waiting for it",
                    dir.display()
                );
                file.lock()
                    .with_context(|| format!("locking {}", path.display()))?;
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("locking {}", path.display()));
            }
        }
        Ok(Self { _file: file })
    }
}

/// [`execute`] with the run folder locked.
fn execute_locked(
    spec: &RunSpec,
    twin: Option<&RunSpec>,
    fresh: bool,
    progress: &mut dyn FnMut(&Progress),
) -> anyhow::Result<(Record, Outcome)> {
    let dir = &spec.dir;
    let fp = spec.fingerprint();
    let checkpoint = dir.join("checkpoint.safetensors");
    let (resume, why) = match folder_state(spec, &fp, &checkpoint, fresh)? {
        Folder::Complete(rec) => return Ok((refresh_variants(spec, *rec)?, Outcome::Reused)),
        Folder::Resume => (Some(checkpoint.clone()), None),
        Folder::Train(why) => (None, why),
    };
    if let Some(source) = twin {
        return copy_twin(spec, &fp, source);
    }
    let t0 = Instant::now();
    let ck = |resume| Checkpointing {
        path: (spec.method != Method::Nominal).then(|| checkpoint.clone()),
        resume,
    };
    let (finished, outcome) = match resume {
        Some(from) => match train(
            &spec.scenario,
            spec.method,
            spec.seed,
            &ck(Some(from)),
            progress,
        ) {
            Ok(f) => {
                let from_episode = f.resumed_from.unwrap_or(0);
                (f, Outcome::Resumed { from_episode })
            }
            Err(e) => {
                clear(dir)?;
                begin(spec, &fp)?;
                let why = Some(format!("its checkpoint could not be resumed ({e:#})"));
                let f = train(&spec.scenario, spec.method, spec.seed, &ck(None), progress)?;
                (f, Outcome::Trained { why })
            }
        },
        None => {
            clear(dir)?;
            begin(spec, &fp)?;
            let f = train(&spec.scenario, spec.method, spec.seed, &ck(None), progress)?;
            (f, Outcome::Trained { why })
        }
    };
    write_run(dir, &spec.scenario, spec.method, spec.seed, &finished)?;
    write_variants(spec)?;
    let result = RunResult {
        eval: finished.output.eval.clone(),
        episodes: finished.output.episodes.clone(),
        curve: finished.output.curve.clone(),
        updates: finished.output.updates,
        skipped_updates: finished.output.skipped_updates,
        class_k_samples: finished.class_k_samples.clone(),
        seconds: t0.elapsed().as_secs_f64(),
    };
    write_manifest(spec, &fp, Status::Complete, Some(result))?;
    Ok((load(dir)?, outcome))
}

/// What a run folder holds for its spec.
enum Folder {
    /// A complete run of the same settings: kept.
    Complete(Box<Record>),
    /// An interrupted run with a checkpoint: resumed.
    Resume,
    /// Nothing usable: trained from the start, with the reason when there was something.
    Train(Option<String>),
}

/// The state of `spec`'s folder (fingerprint `fp`, checkpoint at `checkpoint`); with `fresh`,
/// always [`Folder::Train`].
fn folder_state(
    spec: &RunSpec,
    fp: &str,
    checkpoint: &Path,
    fresh: bool,
) -> anyhow::Result<Folder> {
    let dir = &spec.dir;
    Ok(Folder::Train(if fresh {
        None
    } else {
        match manifest(dir) {
            Ok(Some(m)) if m.fingerprint != fp => Some("its settings changed".to_string()),
            Ok(Some(m)) if m.status == Status::Complete => match load(dir) {
                Ok(rec) => return Ok(Folder::Complete(Box::new(rec))),
                Err(e) => Some(format!("damaged ({e:#})")),
            },
            Ok(Some(_)) if spec.method != Method::Nominal && checkpoint.is_file() => {
                return Ok(Folder::Resume)
            }
            Ok(Some(_)) if dir.join(LEGACY_CHECKPOINT).is_file() => Some(format!(
                "its {} is a JSON checkpoint of an earlier version, which this build does not resume",
                dir.join(LEGACY_CHECKPOINT).display()
            )),
            Ok(Some(_)) => Some("it stopped before its first checkpoint".to_string()),
            Ok(None) if dir.join("metrics.json").exists() => Some("it has no run.json".to_string()),
            Ok(None) => None,
            Err(e) => Some(format!("damaged ({e:#})")),
        }
    }))
}

/// The run of `spec` made from `source`'s finished folder (the same training under another
/// method's name): `metrics.json` and `params.json` renamed, `returns.csv` and
/// `eval_episodes.json` as they are, the variants evaluated again for `spec`, and the manifest
/// with `source`'s results and this copy's wall time. There is no checkpoint: the run is
/// complete.
fn copy_twin(spec: &RunSpec, fp: &str, source: &RunSpec) -> anyhow::Result<(Record, Outcome)> {
    let t0 = Instant::now();
    let from = load(&source.dir).with_context(|| format!("copying {}", source.dir.display()))?;
    if from.manifest.fingerprint != source.fingerprint() {
        bail!(
            "{}: not the run {} trains (its settings changed)",
            source.dir.display(),
            source.method.name()
        );
    }
    clear(&spec.dir)?;
    begin(spec, fp)?;
    let mut metrics: serde_json::Value = read_json(&source.dir.join("metrics.json"))?;
    metrics["method"] = serde_json::json!(spec.method.name());
    write_atomic(
        &spec.dir.join("metrics.json"),
        &serde_json::to_string_pretty(&metrics)?,
    )?;
    let mut params: serde_json::Value = read_json(&source.dir.join("params.json"))?;
    params["run"] = serde_json::json!(spec.config().name());
    write_atomic(
        &spec.dir.join("params.json"),
        &serde_json::to_string(&params)?,
    )?;
    for f in ["returns.csv", "eval_episodes.json"] {
        let (a, b) = (source.dir.join(f), spec.dir.join(f));
        let text =
            std::fs::read_to_string(&a).with_context(|| format!("reading {}", a.display()))?;
        write_atomic(&b, &text)?;
    }
    write_variants(spec)?;
    let mut result = from.result().clone();
    result.seconds = t0.elapsed().as_secs_f64();
    write_manifest(spec, fp, Status::Complete, Some(result))?;
    Ok((
        load(&spec.dir)?,
        Outcome::Copied {
            from: source.method,
        },
    ))
}

/// Removes the files of an earlier run from `dir`, and the temporary files an interrupted
/// write left (`.<name>.<pid>.<n>.tmp`), nothing else.
fn clear(dir: &Path) -> anyhow::Result<()> {
    let leftovers = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                n.ends_with(".tmp") && RUN_FILES.iter().any(|f| n.starts_with(&format!(".{f}.")))
            })
        });
    for p in RUN_FILES.iter().map(|f| dir.join(f)).chain(leftovers) {
        if p.exists() {
            std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    Ok(())
}

fn begin(spec: &RunSpec, fp: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(&spec.dir)
        .with_context(|| format!("creating {}", spec.dir.display()))?;
    write_manifest(spec, fp, Status::Started, None)
}

fn write_manifest(
    spec: &RunSpec,
    fp: &str,
    status: Status,
    result: Option<RunResult>,
) -> anyhow::Result<()> {
    let m = Manifest {
        format: RUN_FORMAT,
        status,
        experiment: spec.experiment.clone(),
        method: spec.method,
        seed: spec.seed,
        fingerprint: fp.to_string(),
        scenario_file: spec.file.display().to_string(),
        scenario_file_hash: spec.file_hash.clone(),
        overrides: spec.overrides.clone(),
        scenario: spec.scenario.clone(),
        result,
    };
    write_atomic(
        &spec.dir.join("run.json"),
        &serde_json::to_string_pretty(&m)?,
    )
}

/// Evaluates the run's trained policy (from its `params.json`) on every variant, and the
/// nominal controller behind its class-K functions on its own scenario.
fn write_variants(spec: &RunSpec) -> anyhow::Result<(Vec<VariantEval>, Option<EvalMetrics>)> {
    let evals = spec
        .variants
        .iter()
        .map(|v| {
            let (eval, _) = crate::study::evaluate::evaluate_params(
                &spec.scenario,
                spec.method,
                spec.seed,
                &spec.dir.join("params.json"),
                &v.scenario,
            )
            .with_context(|| format!("evaluating on {}", v.file.display()))?;
            Ok(VariantEval {
                name: v.name.clone(),
                eval,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let filter_alone = (spec.method != Method::Nominal)
        .then(|| {
            crate::study::evaluate::evaluate_filter_alone(
                &spec.scenario,
                spec.method,
                spec.seed,
                &spec.dir.join("params.json"),
                &spec.scenario,
            )
            .context("evaluating the filter alone")
        })
        .transpose()?;
    let file = Variants {
        fingerprint: spec.variants_fingerprint(),
        evals: evals.clone(),
        filter_alone: filter_alone.clone(),
    };
    write_atomic(
        &spec.dir.join("variants.json"),
        &serde_json::to_string_pretty(&file)?,
    )?;
    Ok((evals, filter_alone))
}

/// A reused run keeps its training; its variant evaluations are redone when the variant
/// scenarios changed (they only need the trained parameters).
fn refresh_variants(spec: &RunSpec, mut rec: Record) -> anyhow::Result<Record> {
    let current: Variants = read_json(&spec.dir.join("variants.json"))?;
    if current.fingerprint != spec.variants_fingerprint() {
        (rec.variants, rec.filter_alone) = write_variants(spec)?;
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_on_a_family_is_also_evaluated_on_the_scenarios_own_task() {
        let file = crate::workspace::project_root().join("scenarios/optimality.toml");
        let spec = |o: &[&str]| {
            let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
            RunSpec::new(&file, &o, Method::Amcbf, 0, PathBuf::from("unused")).unwrap()
        };
        let names = |s: &RunSpec| {
            s.variants
                .iter()
                .map(|v| v.name.clone())
                .collect::<Vec<_>>()
        };
        let single = spec(&[]);
        assert_eq!(names(&single), ["optimality-moved", "optimality-rotated"]);
        let family = spec(&["tasks.enabled=true"]);
        assert_eq!(
            names(&family),
            [
                "optimality-own-task",
                "optimality-moved",
                "optimality-rotated"
            ]
        );
        let own = &family.variants[0].scenario;
        assert!(!own.tasks.as_ref().unwrap().draws());
        // The own task is the scenario itself with the family off.
        let mut off = family.scenario.clone();
        off.tasks.as_mut().unwrap().enabled = false;
        assert_eq!(own, &off);
        // The variants' files have no family: under the override they are single tasks still.
        assert!(family.variants[1..].iter().all(|v| v
            .scenario
            .tasks
            .as_ref()
            .is_none_or(|t| !t.draws())));
    }
}
