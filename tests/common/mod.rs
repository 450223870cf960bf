//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `$REEFMAP_DATA/rel`: panics when the variable is unset (the data tests are `#[ignore]`d
/// without it and say so) and fails when the file is missing, never passing silently.
pub fn data(rel: &str) -> PathBuf {
    let Some(root) = std::env::var_os("REEFMAP_DATA") else {
        panic!("set REEFMAP_DATA to the shared data folder (../shared/data) to run this test");
    };
    let path = Path::new(&root).join(rel);
    assert!(
        path.exists(),
        "{} is missing (REEFMAP_DATA = {})",
        path.display(),
        Path::new(&root).display()
    );
    path
}

/// Run the real `reefmap` binary.
pub fn reefmap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_reefmap"))
        .args(args)
        .output()
        .expect("run the reefmap binary")
}

/// `reefmap simulate --out DIR ARGS... --quiet`, asserting it succeeds.
pub fn simulate(dir: &Path, args: &[&str]) {
    let mut all = vec!["simulate", "--out", dir.to_str().expect("utf-8 path")];
    all.extend_from_slice(args);
    all.push("--quiet");
    let o = reefmap(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `reefmap process DIVE --out OUT ARGS... --json`, asserting it succeeds: its summary.
pub fn process_json(dive: &Path, out: &Path, args: &[&str]) -> serde_json::Value {
    let mut all = vec![
        "process",
        dive.to_str().expect("utf-8 path"),
        "--out",
        out.to_str().expect("utf-8 path"),
        "--json",
    ];
    all.extend_from_slice(args);
    let o = reefmap(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON object on stdout")
}
