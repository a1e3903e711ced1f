//! `cargo xtask check-scenario FILE...`: exit 0 when every file is valid; otherwise one line per
//! problem (file, key, line and column where known) and a non-zero exit.

use std::path::PathBuf;

use amcbf_envs::Scenario;

/// Checks the files; returns whether all were valid.
pub(crate) fn run(files: &[PathBuf]) -> bool {
    let mut ok = true;
    for f in files {
        match Scenario::load(f) {
            Ok(s) => println!("{}: ok ({})", f.display(), s.name),
            Err(e) => {
                ok = false;
                for issue in &e.issues {
                    eprintln!("{issue}");
                }
            }
        }
    }
    ok
}
