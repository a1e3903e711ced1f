//! A run's complete state for an exact resume, as one safetensors file
//! (`checkpoint.safetensors`): the networks, their targets, the optimisers' moments and the
//! replay buffer as named tensors (row-major `F64`, the terminal flags `U8`), and the rest
//! (format, the run's fingerprint, counters, the generator's state, the logs, a checksum) as
//! JSON in the header's `__metadata__` under the key `amcbf`.
//!
//! From Python, `safetensors.numpy.load_file(path)` gives the tensors and
//! `safetensors.safe_open(path, "np").metadata()["amcbf"]` the header. Tensor names: `actor.<k>`,
//! `class_k.<k>`, `actor_target.<k>`, `class_k_target.<k>`, `critic<i>.<k>`,
//! `critic<i>_target.<k>` (`i` from 1), `adam.<net>.m.<k>` and `adam.<net>.v.<k>` for `<net>` in
//! `actor`, `class_k`, `critic<i>`, and `replay.<field>` for `x`, `task`, `u_rl`, `u_r`, `r`,
//! `x_next`, `done` (one row per stored transition).
//!
//! Nothing is trusted before it is checked: the file's structure (safetensors' own checks), the
//! format and its version, the checksum (FNV-1a over the header without its checksum, then every
//! tensor's name, type, shape and bytes in name order), the fingerprint of the run's settings,
//! and every tensor's shape and finiteness against the networks built from those settings.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use amcbf_nets::{Adam, Checkpoint, Fnv1a, Params, Tensor};
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors, View};
use serde::{Deserialize, Serialize};

use crate::replay::{Columns, ReplayBuffer, Widths};
use crate::run::{CurvePoint, EpisodeLog, RunConfig, TrainError};
use crate::trainer::Trainer;

/// What the header's `format` says.
const FORMAT: &str = "amcbf-run-state";
/// The version this build writes and reads (1 and 2 were JSON files).
pub const RUN_STATE_VERSION: u32 = 3;
/// The `__metadata__` key of the header.
const KEY: &str = "amcbf";

/// The header: everything that is not a tensor.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    format: String,
    format_version: u32,
    run: String,
    fingerprint: String,
    episode: usize,
    total_steps: usize,
    updates: usize,
    skipped_updates: usize,
    rng: ChaCha8Rng,
    /// Steps taken by each optimiser (actor, class-K, then the critics).
    optimiser_steps: Vec<u64>,
    replay_next: usize,
    /// State, task and action widths of the stored transitions.
    replay_widths: [usize; 3],
    episodes: Vec<EpisodeLog>,
    curve: Vec<CurvePoint>,
    /// FNV-1a (see the module's documentation); empty while it is computed.
    checksum: String,
}

/// One named tensor as written: its type, shape and little-endian bytes.
struct Blob {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for &Blob {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

impl Blob {
    /// `values` as an `F64` tensor of `shape` (row-major).
    fn f64s(values: &[f64], shape: Vec<usize>) -> Self {
        Self {
            dtype: Dtype::F64,
            shape,
            bytes: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// `rows x cols` values stored row by row.
    fn rows(values: &[f64], rows: usize, cols: usize) -> Self {
        Self::f64s(values, vec![rows, cols])
    }

    /// A tensor (column-major) written row-major, as numpy reads it.
    fn tensor(t: &Tensor) -> Self {
        let mut values = Vec::with_capacity(t.data.len());
        for i in 0..t.rows {
            values.extend((0..t.cols).map(|j| t.data[j * t.rows + i]));
        }
        Self::rows(&values, t.rows, t.cols)
    }
}

/// The checksum of a header (its checksum empty) and the tensors, in name order.
fn checksum<'a>(
    header: &str,
    tensors: impl Iterator<Item = (&'a str, Dtype, &'a [usize], &'a [u8])>,
) -> String {
    let mut sorted: Vec<_> = tensors.collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    let mut h = Fnv1a::default();
    h.write(header.as_bytes());
    for (name, dtype, shape, bytes) in sorted {
        h.write(name.as_bytes());
        h.write(&[0]);
        h.write(format!("{dtype:?}").as_bytes());
        for d in shape {
            h.write(&(*d as u64).to_le_bytes());
        }
        h.write(bytes);
    }
    h.hex()
}

/// The names of a run's networks with their parameters, in checkpoint order.
fn nets(tr: &Trainer) -> Vec<(String, Vec<&faer::Mat<f64>>)> {
    let mut nets = vec![
        ("actor".to_string(), tr.policy.actor.tensors()),
        ("class_k".to_string(), tr.policy.kappa.tensors()),
        ("actor_target".to_string(), tr.policy.actor_target.tensors()),
        (
            "class_k_target".to_string(),
            tr.policy.kappa_target.tensors(),
        ),
    ];
    for (i, (c, t)) in tr.critics.nets.iter().zip(&tr.critics.targets).enumerate() {
        nets.push((format!("critic{}", i + 1), c.tensors()));
        nets.push((format!("critic{}_target", i + 1), t.tensors()));
    }
    nets
}

/// The run's optimisers with the names of the networks they step.
fn optimisers(tr: &Trainer) -> Vec<(String, &Adam)> {
    let mut opts = vec![
        ("actor".to_string(), &tr.policy.actor_opt),
        ("class_k".to_string(), &tr.policy.kappa_opt),
    ];
    for (i, o) in tr.critics.opts.iter().enumerate() {
        opts.push((format!("critic{}", i + 1), o));
    }
    opts
}

impl Trainer {
    /// Writes everything the run needs to resume exactly (networks, targets, optimisers, replay
    /// buffer, generator state, logs) as one safetensors file, atomically (see
    /// [`amcbf_nets::write_atomic`]): an interrupted or failed write leaves the file as it was.
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let bad = |m: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message: m,
        };
        let mut blobs: Vec<(String, Blob)> = Vec::new();
        for (name, params) in nets(self) {
            for (k, p) in params.into_iter().enumerate() {
                blobs.push((format!("{name}.{k}"), Blob::tensor(&Tensor::from_mat(p))));
            }
        }
        for (name, opt) in optimisers(self) {
            let (m, v) = opt.moments();
            for (which, moments) in [("m", m), ("v", v)] {
                for (k, t) in moments.iter().enumerate() {
                    blobs.push((format!("adam.{name}.{which}.{k}"), Blob::tensor(t)));
                }
            }
        }
        let r = &self.replay;
        let w = r.widths().unwrap_or(Widths {
            state: 0,
            task: 0,
            action: 0,
        });
        let (c, n) = (r.columns(), r.len());
        for (field, values, width) in [
            ("x", &c.x, w.state),
            ("task", &c.task, w.task),
            ("u_rl", &c.u_rl, w.action),
            ("u_r", &c.u_r, w.action),
            ("x_next", &c.x_next, w.state),
        ] {
            blobs.push((format!("replay.{field}"), Blob::rows(values, n, width)));
        }
        blobs.push(("replay.r".to_string(), Blob::f64s(&c.r, vec![n])));
        blobs.push((
            "replay.done".to_string(),
            Blob {
                dtype: Dtype::U8,
                shape: vec![n],
                bytes: c.done.clone(),
            },
        ));
        let mut header = Header {
            format: FORMAT.to_string(),
            format_version: RUN_STATE_VERSION,
            run: self.cfg.name(),
            fingerprint: self.cfg.fingerprint(),
            episode: self.episode,
            total_steps: self.total_steps,
            updates: self.updates,
            skipped_updates: self.skipped_updates,
            rng: self.rng.clone(),
            optimiser_steps: optimisers(self).iter().map(|(_, o)| o.steps()).collect(),
            replay_next: r.next_slot(),
            replay_widths: [w.state, w.task, w.action],
            episodes: self.episodes.clone(),
            curve: self.curve.clone(),
            checksum: String::new(),
        };
        let json = |h: &Header| serde_json::to_string(h).map_err(|e| bad(e.to_string()));
        header.checksum = checksum(
            &json(&header)?,
            blobs
                .iter()
                .map(|(n, b)| (n.as_str(), b.dtype, b.shape.as_slice(), b.bytes.as_slice())),
        );
        let metadata = HashMap::from([(KEY.to_string(), json(&header)?)]);
        let bytes =
            safetensors::serialize(blobs.iter().map(|(n, b)| (n.as_str(), b)), Some(metadata))
                .map_err(|e| bad(e.to_string()))?;
        amcbf_nets::write_atomic(path, &bytes).map_err(|e| bad(e.to_string()))
    }

    /// Resumes a run from a checkpoint written by [`Trainer::save_checkpoint`] for the same
    /// configuration. A file that is not whole, of another format or version, of another run or
    /// other settings, or whose checksum, shapes or values do not check out is refused with an
    /// error that names the file and what is wrong; nothing is resumed from it.
    pub fn resume(cfg: RunConfig, path: &Path) -> Result<Self, TrainError> {
        let bad = |m: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message: m,
        };
        let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
        if bytes.first() == Some(&b'{') {
            return Err(bad(format!(
                "a JSON checkpoint of an earlier version of amcbf; this build reads safetensors checkpoints (format_version {RUN_STATE_VERSION})"
            )));
        }
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(format!("not a whole safetensors file ({e})")))?;
        let (_, meta) = SafeTensors::read_metadata(&bytes)
            .map_err(|e| bad(format!("not a whole safetensors file ({e})")))?;
        let text = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(KEY))
            .ok_or_else(|| bad(format!("no '{KEY}' entry in the header's __metadata__")))?;
        let mut header = read_header(text).map_err(bad)?;
        let recorded = std::mem::take(&mut header.checksum);
        let unsigned = serde_json::to_string(&header).map_err(|e| bad(e.to_string()))?;
        header.checksum = recorded;
        let views = st.tensors();
        let sum = checksum(
            &unsigned,
            views
                .iter()
                .map(|(n, v)| (n.as_str(), v.dtype(), v.shape(), v.data())),
        );
        if sum != header.checksum {
            return Err(bad(format!(
                "checksum {sum} does not match the recorded {} (the file was changed or damaged)",
                header.checksum
            )));
        }
        let (name, fingerprint) = (cfg.name(), cfg.fingerprint());
        if header.run != name || header.fingerprint != fingerprint {
            return Err(bad(format!(
                "a checkpoint of run {} with settings {}, not of run {name} with settings {fingerprint} (another scenario, method, seed or setting)",
                header.run, header.fingerprint,
            )));
        }
        let mut tr = Self::new(cfg)?;
        restore(&mut tr, &st, header).map_err(bad)?;
        Ok(tr)
    }
}

/// The header, after its format and version are checked (so that another version is named as
/// such, not as a field this build does not know).
fn read_header(text: &str) -> Result<Header, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("header: {e}"))?;
    if v["format"] != FORMAT {
        return Err(format!("header format {}, not {FORMAT:?}", v["format"]));
    }
    if v["format_version"] != RUN_STATE_VERSION {
        return Err(format!(
            "format_version {} (this build reads {RUN_STATE_VERSION})",
            v["format_version"]
        ));
    }
    serde_json::from_value(v).map_err(|e| format!("header: {e}"))
}

/// The `F64` tensor `name` as its shape and values (row-major).
fn values(st: &SafeTensors<'_>, name: &str) -> Result<(Vec<usize>, Vec<f64>), String> {
    let v = st.tensor(name).map_err(|_| format!("no tensor {name}"))?;
    if v.dtype() != Dtype::F64 {
        return Err(format!("tensor {name} is {:?}, not F64", v.dtype()));
    }
    let data = v
        .data()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("chunks of 8")))
        .collect();
    Ok((v.shape().to_vec(), data))
}

/// The matrices `prefix.0`, `prefix.1`, ... as tensors (column-major), up to the first missing.
fn tensors(st: &SafeTensors<'_>, prefix: &str) -> Result<Vec<Tensor>, String> {
    let mut out = Vec::new();
    while st.tensor(&format!("{prefix}.{}", out.len())).is_ok() {
        let name = format!("{prefix}.{}", out.len());
        let (shape, rows_first) = values(st, &name)?;
        let &[rows, cols] = shape.as_slice() else {
            return Err(format!("tensor {name} has shape {shape:?}, not a matrix"));
        };
        let mut data = Vec::with_capacity(rows_first.len());
        for j in 0..cols {
            data.extend((0..rows).map(|i| rows_first[i * cols + j]));
        }
        out.push(Tensor { rows, cols, data });
    }
    Ok(out)
}

/// Copies the checked state into a freshly built trainer of the same settings; on an error
/// the trainer is to be dropped (it may be partly restored).
fn restore(tr: &mut Trainer, st: &SafeTensors<'_>, h: Header) -> Result<(), String> {
    let restore_into = |name: &str, model: &mut dyn Params| -> Result<(), String> {
        let ck = Checkpoint {
            format_version: amcbf_nets::FORMAT_VERSION,
            kind: name.to_string(),
            params: tensors(st, name)?,
        };
        ck.restore_params(Path::new(name), name, model)
            .map_err(|e| e.to_string())
    };
    restore_into("actor", &mut tr.policy.actor)?;
    restore_into("class_k", &mut tr.policy.kappa)?;
    restore_into("actor_target", &mut tr.policy.actor_target)?;
    restore_into("class_k_target", &mut tr.policy.kappa_target)?;
    for i in 0..tr.critics.nets.len() {
        restore_into(&format!("critic{}", i + 1), &mut tr.critics.nets[i])?;
        restore_into(
            &format!("critic{}_target", i + 1),
            &mut tr.critics.targets[i],
        )?;
    }
    let shapes = |m: &dyn Params| -> Vec<(usize, usize)> {
        m.tensors().iter().map(|t| (t.nrows(), t.ncols())).collect()
    };
    let mut shape_of = vec![shapes(&tr.policy.actor), shapes(&tr.policy.kappa)];
    shape_of.extend(tr.critics.nets.iter().map(|c| shapes(c)));
    let fresh: Vec<(String, Adam)> = optimisers(tr)
        .into_iter()
        .map(|(n, o)| (n, o.clone()))
        .collect();
    if h.optimiser_steps.len() != fresh.len() {
        return Err(format!(
            "{} optimisers recorded, the run has {}",
            h.optimiser_steps.len(),
            fresh.len()
        ));
    }
    let mut opts = Vec::with_capacity(fresh.len());
    for (k, (name, opt)) in fresh.into_iter().enumerate() {
        let m = tensors(st, &format!("adam.{name}.m"))?;
        let v = tensors(st, &format!("adam.{name}.v"))?;
        let opt = opt
            .with_moments(h.optimiser_steps[k], (m, v), &shape_of[k])
            .map_err(|e| format!("the {name} optimiser: {e}"))?;
        opts.push(opt);
    }
    tr.replay = read_replay(st, &h, tr.replay.capacity())?;
    let mut opts = opts.into_iter();
    tr.policy.actor_opt = opts.next().expect("counted");
    tr.policy.kappa_opt = opts.next().expect("counted");
    tr.critics.opts = opts.collect();
    tr.curve = h.curve;
    tr.rng = h.rng;
    tr.episode = h.episode;
    tr.total_steps = h.total_steps;
    tr.updates = h.updates;
    tr.skipped_updates = h.skipped_updates;
    tr.episodes = h.episodes;
    Ok(())
}

/// The replay buffer from its tensors, checked against the header and the run's capacity.
fn read_replay(st: &SafeTensors<'_>, h: &Header, capacity: usize) -> Result<ReplayBuffer, String> {
    let [state, task, action] = h.replay_widths;
    let widths = Widths {
        state,
        task,
        action,
    };
    let field = |name: &str, width: usize| -> Result<Vec<f64>, String> {
        let full = format!("replay.{name}");
        let (shape, data) = values(st, &full)?;
        match shape.as_slice() {
            [_, w] if *w == width => Ok(data),
            _ => Err(format!(
                "tensor {full} has shape {shape:?}, rows of {width} expected"
            )),
        }
    };
    let (r_shape, r) = values(st, "replay.r")?;
    let done = st
        .tensor("replay.done")
        .map_err(|_| "no tensor replay.done".to_string())?;
    if done.dtype() != Dtype::U8 || r_shape.len() != 1 || done.shape() != r_shape.as_slice() {
        return Err(format!(
            "replay.done ({:?} {:?}) does not match replay.r ({r_shape:?})",
            done.dtype(),
            done.shape()
        ));
    }
    let columns = Columns {
        x: field("x", state)?,
        task: field("task", task)?,
        u_rl: field("u_rl", action)?,
        u_r: field("u_r", action)?,
        r,
        x_next: field("x_next", state)?,
        done: done.data().to_vec(),
    };
    ReplayBuffer::from_columns(capacity, h.replay_next, widths, columns)
}
