//! Files are written atomically (`amcbf_nets::write_atomic`: a temporary file, then a rename).

use std::path::Path;

use anyhow::Context;

/// Writes `text` to `path` so that an interrupted run never leaves a half-written file.
pub(crate) fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    amcbf_nets::write_atomic(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}
