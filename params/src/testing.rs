//! Fixtures for the workspace's unit tests: the scenarios shipped in
//! `params/` of this source tree (the path is this crate's, fixed at build
//! time, so nothing here is for an installed binary).

use crate::{Model, ParamMap, Scenario};
use nalgebra::Const;
use std::path::{Path, PathBuf};

/// `params/<file>` in the source tree.
pub fn shipped_path(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(file)
}

/// A shipped scenario as it is (panics if it does not load).
pub fn shipped(file: &str) -> Scenario {
    Scenario::load(&shipped_path(file), &ParamMap::new()).unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// The paper's example and its model at the paper's dimension (n = 2).
pub fn paper() -> (Scenario, Model<Const<2>>) {
    let sc = shipped("paper.yaml");
    let m = Model::new(&sc, Const::<2>);
    (sc, m)
}
