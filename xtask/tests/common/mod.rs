//! Helpers shared by the xtask tests: the binary under test, the workspace root and a fresh
//! temporary folder. Each test file uses some of them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `xtask` binary built for these tests.
pub fn xtask() -> Command {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
}

/// The JSON file at `path`, read and parsed.
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// An empty folder of this test process, `amcbf-<suite>-<name>-<pid>` under the temp dir.
pub fn temp(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("amcbf-{suite}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Polls `done` every 2 ms until it holds, failing with `never` after two minutes and with
/// `ended` if `child` exits first (the point to stop it at must come while it runs).
pub fn wait_until(
    child: &mut std::process::Child,
    never: &str,
    ended: &str,
    mut done: impl FnMut() -> bool,
) {
    let t0 = std::time::Instant::now();
    while !done() {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(120),
            "{never}"
        );
        assert!(child.try_wait().unwrap().is_none(), "{ended}");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}
