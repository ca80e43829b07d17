//! Helpers shared by the `ftc` command-line tests (`cli.rs`, `plot.rs`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `ftc` binary of this build.
pub fn ftc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ftc"))
}

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// `ftc-SUITE-PID-NAME` in the temporary directory, removed if it exists.
/// Earlier runs' directories of the suite go on the first call.
pub fn tmp(suite: &str, name: &str) -> PathBuf {
    static SWEEP: std::sync::Once = std::sync::Once::new();
    SWEEP.call_once(|| ftc_tests::remove_stale_dirs(&format!("ftc-{suite}-")));
    let d = std::env::temp_dir().join(format!("ftc-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Asserts that a command exited with 0, showing its standard error if not.
pub fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `cmd` and asserts that it exited with 0, showing the command and
/// its standard error if not.
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{:?} failed: {}",
        cmd,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A JSON file (a run's summary.json, ...).
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}
