//! What the commands put out: files, written atomically (`amcbf_nets::write_atomic`: a
//! temporary file, then a rename), and progress bars, all in one style.

use std::path::Path;

use anyhow::Context;

/// Writes `text` to `path` so that an interrupted run never leaves a half-written file.
pub(crate) fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    amcbf_nets::write_atomic(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// A progress-bar style from a static `template`, with the project's bar characters.
pub(crate) fn bar_style(template: &str) -> indicatif::ProgressStyle {
    indicatif::ProgressStyle::with_template(template)
        .expect("static template")
        .progress_chars("=> ")
}

/// Where `path` sits relative to `base` (the output folder, for links in the report, or the
/// project root, for commands).
pub(crate) fn relative(path: &Path, base: &Path) -> String {
    path.strip_prefix(base)
        .unwrap_or(path)
        .display()
        .to_string()
}
