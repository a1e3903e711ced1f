use std::path::Path;

use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::error::NetsError;
use crate::params::Params;
use crate::tensor::Tensor;

/// The checkpoint format this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// A network's parameters as saved: `{"format_version", "kind", "params": [{rows, cols, data}]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// [`FORMAT_VERSION`] at writing.
    pub format_version: u32,
    /// What network the parameters belong to (e.g. `actor`, `critic`, `class_k`).
    pub kind: String,
    /// The parameter tensors in the network's order.
    pub params: Vec<Tensor>,
}

impl Checkpoint {
    /// A checkpoint of `params`.
    pub fn new(kind: &str, params: &[Mat<f64>]) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            kind: kind.to_string(),
            params: params.iter().map(Tensor::from_mat).collect(),
        }
    }

    /// A checkpoint of `model`'s parameters.
    pub fn of(kind: &str, model: &(impl Params + ?Sized)) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            kind: kind.to_string(),
            params: model.tensors().into_iter().map(Tensor::from_mat).collect(),
        }
    }

    /// Checks this checkpoint against a network's parameters and copies it into them; nothing is
    /// changed when any check fails. `origin` names the file in errors.
    pub fn restore(
        &self,
        origin: &Path,
        kind: &str,
        params: &mut [Mat<f64>],
    ) -> Result<(), NetsError> {
        let mut refs: Vec<&mut Mat<f64>> = params.iter_mut().collect();
        self.restore_refs(origin, kind, &mut refs)
    }

    /// [`Checkpoint::restore`] into `model`'s parameters.
    pub fn restore_params(
        &self,
        origin: &Path,
        kind: &str,
        model: &mut (impl Params + ?Sized),
    ) -> Result<(), NetsError> {
        self.restore_refs(origin, kind, &mut model.tensors_mut())
    }

    fn restore_refs(
        &self,
        origin: &Path,
        kind: &str,
        params: &mut [&mut Mat<f64>],
    ) -> Result<(), NetsError> {
        let path = origin.to_path_buf();
        if self.format_version != FORMAT_VERSION {
            return Err(NetsError::Version {
                path,
                found: self.format_version,
                expected: FORMAT_VERSION,
            });
        }
        if self.kind != kind {
            return Err(NetsError::Kind {
                path,
                found: self.kind.clone(),
                expected: kind.to_string(),
            });
        }
        if self.params.len() != params.len() {
            return Err(NetsError::Count {
                path,
                found: self.params.len(),
                expected: params.len(),
            });
        }
        let mut mats = Vec::with_capacity(params.len());
        for (index, (t, p)) in self.params.iter().zip(params.iter()).enumerate() {
            let expected = format!("{}x{}", p.nrows(), p.ncols());
            let found = format!("{}x{} with {} entries", t.rows, t.cols, t.data.len());
            if t.rows != p.nrows() || t.cols != p.ncols() {
                return Err(NetsError::Shape {
                    path,
                    index,
                    found,
                    expected,
                });
            }
            let Some(m) = t.to_mat() else {
                return Err(NetsError::Shape {
                    path,
                    index,
                    found,
                    expected,
                });
            };
            if let Some(entry) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(NetsError::NonFinite { path, index, entry });
            }
            mats.push(m);
        }
        for (p, m) in params.iter_mut().zip(mats) {
            **p = m;
        }
        Ok(())
    }
}

/// Writes `bytes` to `path` so that an interruption never leaves a half-written file: to a
/// hidden temporary file beside it, then a rename (atomic on one file system). Creates the
/// parent folder. Used for every file the workspace writes (checkpoints, run folders, reports).
///
/// The temporary name holds the process id and a per-process counter, so two processes (or
/// threads) writing the same file never share one; the last rename wins and each reader sees
/// one whole file. On a failed write (a full disk) the temporary file is removed and `path` is
/// left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let name = path
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy());
    let unique = NEXT.fetch_add(1, Ordering::Relaxed);
    let tmp = path.with_file_name(format!(".{name}.{}.{unique}.tmp", std::process::id()));
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Writes a checkpoint of `params` to `path` atomically (see [`write_atomic`]).
pub fn save_params(path: &Path, kind: &str, params: &[Mat<f64>]) -> Result<(), NetsError> {
    let json =
        serde_json::to_string(&Checkpoint::new(kind, params)).expect("checkpoints serialise");
    write_atomic(path, json.as_bytes()).map_err(|source| NetsError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Loads a checkpoint from `path` into `params`, checking version, kind, count, shapes and
/// finiteness first; on any error `params` is unchanged.
pub fn load_params(path: &Path, kind: &str, params: &mut [Mat<f64>]) -> Result<(), NetsError> {
    let text = std::fs::read_to_string(path).map_err(|source| NetsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let ck: Checkpoint = serde_json::from_str(&text).map_err(|e| NetsError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    ck.restore(path, kind, params)
}

/// The 64-bit FNV-1a hash (Fowler, Noll, Vo): `h = (h ^ byte) * 0x100000001b3` from
/// `h = 0xcbf29ce484222325`, fed in pieces. A stable fingerprint of settings and a check of a
/// file's integrity against accidents (a flipped byte, a truncated copy), not against forgery.
#[derive(Clone, Copy, Debug)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    /// Hashes `bytes` on.
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    /// The hash so far, as 16 hexadecimal digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }

    /// The hash of `bytes` alone, as 16 hexadecimal digits.
    pub fn of(bytes: &[u8]) -> String {
        let mut h = Self::default();
        h.write(bytes);
        h.hex()
    }
}
