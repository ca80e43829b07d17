//! Shared helpers of the ftc-mas integration tests (`tests/tests/*.rs`).

use std::path::{Path, PathBuf};

use ftc_params::{parse_overrides, ParamFile, Scenario};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// A shipped scenario, with `-p`-style overrides.
pub fn scenario(name: &str, overrides: &[&str]) -> Scenario {
    let path = repo().join("params").join(format!("{name}.yaml"));
    let file = ParamFile::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let o = parse_overrides(overrides.iter().copied()).unwrap_or_else(|e| panic!("{e}"));
    Scenario::from_file(&file, &o).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Runs a scenario in memory: (summary, trajectory.csv text).
pub fn run(sc: &Scenario) -> (ftc_sim::Summary, String) {
    let mut rec = ftc_sim::output::CsvRecorder::new(&sc.dims);
    let s = ftc_sim::run(sc, &mut rec);
    (s, rec.trajectory)
}
