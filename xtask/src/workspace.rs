//! Where the workspace is, and the grid on which class-K functions are sampled.

use std::path::{Path, PathBuf};

/// The workspace root, found from this crate's manifest directory.
pub(crate) fn project_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace root")
        .to_path_buf()
}

/// The grid on which trained class-K functions are sampled for figures and `summary.json`.
pub(crate) fn class_k_grid() -> Vec<f64> {
    (0..=40).map(|k| -1.0 + 0.1 * k as f64).collect()
}

/// The approach speeds (along a barrier's normal, towards the obstacle when positive) at which
/// `amcbf-ctx`'s context gate is sampled for the report: -1.5 to 1.5 in steps of 0.25, the
/// range of the cars' speeds.
pub(crate) fn context_grid() -> Vec<f64> {
    (0..=12).map(|k| -1.5 + 0.25 * k as f64).collect()
}

/// `git describe --always --dirty` in `dir`, or `unknown`.
pub(crate) fn commit(dir: &Path) -> String {
    std::process::Command::new("git")
        .args(["describe", "--always", "--dirty"])
        .current_dir(dir)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map_or_else(|| "unknown".to_string(), |s| s.trim().to_string())
}
