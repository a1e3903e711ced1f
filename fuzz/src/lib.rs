//! The bodies of amcbf's fuzzing harnesses, one per input a user or a file gives the crates:
//!
//! - [`scenario`]: a scenario file (TOML), parsed and validated as `Scenario::parse` does,
//!   `extends` included (the input stands in `scenarios/variants/`, so the real files are its
//!   bases);
//! - [`checkpoint`]: a run's `checkpoint.safetensors`, resumed by `Trainer::resume`;
//! - [`params`]: a run's `params.json`, loaded by `Trainer::load_params`;
//! - [`qp`]: a QP problem of arbitrary matrices, built by `QpProblem::from_parts` and
//!   `set_parts`, then solved and differentiated.
//!
//! Each must return for every input: an error is an answer, a panic or a hang is a bug. The
//! AFL++ binaries (`src/bin/`) call them; `tests/corpus.rs` runs every committed corpus file and
//! every crash found (`regressions/<harness>/`) through them in the normal test suite.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use amcbf_ddpg::{Method, RunConfig, Trainer};
use amcbf_envs::Scenario;
use amcbf_qp::{QpLayer, QpProblem};
use faer::Mat;

/// A harness body: returns for every input.
pub type Harness = fn(&[u8]);

/// The harnesses by name, as `cargo xtask fuzz --only <name>` takes them.
pub const HARNESSES: [(&str, Harness); 4] = [
    ("scenario", scenario),
    ("checkpoint", checkpoint),
    ("params", params),
    ("qp", qp),
];

/// The workspace's `scenarios/` folder.
pub fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

/// The run whose checkpoints and parameters the harnesses read: optimality with tiny networks
/// and budgets, so that a file that passes every check is restored in microseconds.
pub fn harness_config() -> RunConfig {
    static SCENARIO: OnceLock<Scenario> = OnceLock::new();
    let scenario = SCENARIO.get_or_init(|| {
        let mut s = Scenario::load(&scenarios_dir().join("optimality.toml"))
            .expect("scenarios/optimality.toml loads");
        s.training.hidden = vec![4, 4];
        s.training.batch_size = 8;
        s.training.warmup_steps = 20;
        s.training.buffer_capacity = 64;
        s.training.eval_every = 0;
        s.evaluation.episodes = 1;
        s.episode.max_steps = 30;
        s
    });
    RunConfig {
        scenario: scenario.clone(),
        method: Method::Amcbf,
        seed: 0,
    }
}

/// A file of this process for the harnesses that read from a path.
fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("amcbf-fuzz-{}-{name}", std::process::id()))
}

/// A scenario file's text, parsed and validated (with its `extends` chain).
pub fn scenario(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let _ = Scenario::parse(&text, &scenarios_dir().join("variants/fuzz.toml"));
}

/// A checkpoint file, resumed into the harness run.
pub fn checkpoint(data: &[u8]) {
    let path = scratch("checkpoint.safetensors");
    if std::fs::write(&path, data).is_ok() {
        let _ = Trainer::resume(harness_config(), &path);
    }
}

/// A `params.json`, loaded into the harness run's networks.
pub fn params(data: &[u8]) {
    thread_local! {
        static TRAINER: RefCell<Trainer> =
            RefCell::new(Trainer::new(harness_config()).expect("the harness run builds"));
    }
    let path = scratch("params.json");
    if std::fs::write(&path, data).is_ok() {
        TRAINER.with(|t| {
            let _ = t.borrow_mut().load_params(&path);
        });
    }
}

/// Reads the bytes of a QP: sizes and options from the first bytes, then the values.
struct Reader<'a> {
    data: &'a [u8],
    /// Values as raw `f64` bits (NaN, infinities, huge and tiny numbers), or small fractions.
    raw: bool,
}

impl Reader<'_> {
    fn byte(&mut self) -> u8 {
        let (first, rest) = self.data.split_first().unwrap_or((&0, &[]));
        self.data = rest;
        *first
    }

    fn value(&mut self) -> f64 {
        if self.raw {
            let mut b = [0u8; 8];
            for x in &mut b {
                *x = self.byte();
            }
            f64::from_le_bytes(b)
        } else {
            f64::from(i16::from_le_bytes([self.byte(), self.byte()])) / 256.0
        }
    }

    fn values(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| self.value()).collect()
    }

    fn mat(&mut self, rows: usize, cols: usize) -> Mat<f64> {
        let v = self.values(rows * cols);
        Mat::from_fn(rows, cols, |i, j| v[i * cols + j])
    }
}

/// A QP `min 1/2 u'Qu + q'u, Gu <= h` (optionally with a box and a norm bound) from bytes,
/// built, refilled in place with a second problem's parts, solved and differentiated.
pub fn qp(data: &[u8]) {
    let mut r = Reader { data, raw: false };
    let (n, m, flags) = (
        1 + usize::from(r.byte() % 4),
        usize::from(r.byte() % 6),
        r.byte(),
    );
    r.raw = flags & 1 == 1;
    let mut parts = || {
        let q_mat = r.mat(n, n);
        let q = r.values(n);
        let g = r.mat(m, n);
        let h = r.values(m);
        let bounds = (flags & 2 == 2).then(|| (r.values(n), r.values(n)));
        let norm = (flags & 4 == 4).then(|| r.value());
        (q_mat, q, g, h, bounds, norm)
    };
    let (q_mat, q, g, h, bounds, norm) = parts();
    let (lower, upper) = bounds.unzip();
    let Ok(mut p) = QpProblem::from_parts(q_mat, q, g, h, lower, upper, norm) else {
        return;
    };
    let mut layer = QpLayer::default();
    let solve = |layer: &mut QpLayer, p: &QpProblem| {
        let sol = layer.solve(p);
        if sol.status.has_solution() {
            let _ = layer.backward(p, &sol, &vec![1.0; p.n()]);
        }
    };
    solve(&mut layer, &p);
    if flags & 8 == 8 {
        let (q_mat, q, g, h, bounds, norm) = parts();
        let (lower, upper) = bounds.unzip();
        if p.set_parts(
            q_mat.as_ref(),
            &q,
            g.as_ref(),
            &h,
            lower.as_deref(),
            upper.as_deref(),
            norm,
        )
        .is_ok()
        {
            solve(&mut layer, &p);
        }
    }
}

/// Writes the seed corpora under `dir/<harness>/`: every scenario file of the workspace, a
/// checkpoint and a `params.json` of the harness run (trained two episodes), and a few QPs
/// (the filter's shapes, with and without a box, norm bound and refill).
pub fn write_seed_corpus(dir: &Path) -> std::io::Result<()> {
    let sub = |h: &str| -> std::io::Result<PathBuf> {
        let d = dir.join(h);
        std::fs::create_dir_all(&d)?;
        Ok(d)
    };
    let scenarios = sub("scenario")?;
    for folder in [scenarios_dir(), scenarios_dir().join("variants")] {
        for entry in std::fs::read_dir(&folder)? {
            let path = entry?.path();
            if path.extension().is_some_and(|e| e == "toml") {
                let name = path.file_name().expect("a file").to_string_lossy();
                let prefix = if folder.ends_with("variants") {
                    "variant-"
                } else {
                    ""
                };
                std::fs::copy(&path, scenarios.join(format!("{prefix}{name}")))?;
            }
        }
    }
    let mut t = Trainer::new(harness_config()).map_err(std::io::Error::other)?;
    t.train(2, &mut |_| {}).map_err(std::io::Error::other)?;
    t.save_checkpoint(&sub("checkpoint")?.join("run.safetensors"))
        .map_err(std::io::Error::other)?;
    std::fs::write(
        sub("params")?.join("params.json"),
        t.params_json().to_string(),
    )?;
    let qp = sub("qp")?;
    // n = 3, m = 2: the unicycle filter's shape, values in 1/256ths.
    let parts: [f64; 26] = [
        2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 2.0, // Q
        -0.5, 0.25, 0.0, // q
        1.0, 0.0, 0.0, 0.0, 1.0, 1.0, // G
        0.5, 1.0, // h
        -1.0, -1.0, -1.0, 1.0, 1.0, 1.0, // lower, upper
    ];
    for flags in [0u8, 2, 4, 6, 8, 14] {
        let mut values: Vec<f64> = parts[..20].to_vec();
        if flags & 2 == 2 {
            values.extend(&parts[20..]);
        }
        if flags & 4 == 4 {
            values.push(2.0);
        }
        if flags & 8 == 8 {
            values.extend(values.clone());
        }
        let mut bytes = vec![2, 2, flags];
        bytes.extend(
            values
                .iter()
                .flat_map(|v| ((v * 256.0) as i16).to_le_bytes()),
        );
        std::fs::write(qp.join(format!("filter-{flags}.bin")), bytes)?;
    }
    Ok(())
}
