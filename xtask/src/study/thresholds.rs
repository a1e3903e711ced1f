//! The claims' thresholds, read from `claims.toml` at the workspace root (one file, committed
//! before a final run; its hash goes into `summary.json`).

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// The thresholds of [`crate::study::claims`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Thresholds {
    /// Success IQM above which a learner is competent.
    pub(crate) success: f64,
    /// How many more collisions than nominal AM-CBF may have.
    pub(crate) collision_slack: f64,
    /// Trapped IQM above which a controller is trapped.
    pub(crate) trap: f64,
    /// How far below its own success AM-CBF may fall on a variant.
    pub(crate) transfer_slack: f64,
    /// Non-linearity above which a learned class-K function is not linear.
    pub(crate) nonlinearity: f64,
}

/// Where the thresholds came from, as `summary.json` records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct ThresholdsSource {
    /// FNV-1a of the file's bytes.
    pub(crate) file_hash: String,
    /// `git describe --always --dirty` of the workspace when the summary was made (`unknown`
    /// outside a git checkout).
    pub(crate) commit: String,
    pub(crate) thresholds: Thresholds,
}

impl Thresholds {
    /// Reads and checks `path`; an error names the file and the key.
    pub(crate) fn load(path: &Path) -> anyhow::Result<ThresholdsSource> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let text = std::str::from_utf8(&bytes)
            .with_context(|| format!("{}: not UTF-8", path.display()))?;
        let t: Thresholds =
            toml::from_str(text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        for (key, v, lo, hi) in [
            ("success", t.success, 0.0, 1.0),
            ("collision_slack", t.collision_slack, 0.0, 1.0),
            ("trap", t.trap, 0.0, 1.0),
            ("transfer_slack", t.transfer_slack, 0.0, 1.0),
            ("nonlinearity", t.nonlinearity, 0.0, f64::MAX),
        ] {
            anyhow::ensure!(
                v.is_finite() && v >= lo && v <= hi,
                "{}: {key} must be in [{lo}, {hi}], got {v}",
                path.display()
            );
        }
        Ok(ThresholdsSource {
            file_hash: crate::study::runs::fnv1a(&bytes),
            commit: commit(path.parent().unwrap_or(Path::new("."))),
            thresholds: t,
        })
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_file_loads_and_bad_values_name_their_key() {
        let root = crate::workspace::project_root();
        let s = Thresholds::load(&root.join("claims.toml")).unwrap();
        assert_eq!(s.thresholds.success, 0.9);
        assert_eq!(s.file_hash.len(), 16);
        let dir = std::env::temp_dir().join(format!("amcbf-thresholds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = std::fs::read_to_string(root.join("claims.toml")).unwrap();
        for (bad, key) in [
            (text.replace("trap = 0.5", "trap = 1.5"), "trap"),
            (text.replace("success = 0.9", "success = nan"), "success"),
            (format!("{text}\nunknown_key = 1.0\n"), "unknown_key"),
            (text.replace("nonlinearity = 0.05\n", ""), "nonlinearity"),
        ] {
            let p = dir.join("claims.toml");
            std::fs::write(&p, bad).unwrap();
            let err = Thresholds::load(&p).unwrap_err().to_string();
            assert!(err.contains(key) && err.contains("claims.toml"), "{err}");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}
