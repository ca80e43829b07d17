//! Scenarios for ftc-mas: ROS 2 parameter files turned into typed, checked
//! structs, and the padded model the step loop runs on.
//!
//! A scenario file is what `--params-file` takes: `/**:` then
//! `ros__parameters:`, values scalars or flat arrays (matrices flat,
//! row-major, with their dimensions given once in `system.*`). Loading
//! refuses, with an error naming the parameter, its value and what was
//! expected, anything the model cannot run (see `Scenario::from_map`).

pub mod design;
pub mod error;
pub mod fpu;
pub mod linalg;
pub mod machine;
pub mod model;
pub mod netloop;
pub mod reader;
pub mod rng;
pub mod rosparams;
pub mod scenario;
pub mod testing;
pub mod validate;
pub mod view;

pub use error::ParamError;
pub use model::{dispatch, padded_dim, DimVisitor, Mat, Model, Vect};
pub use rosparams::{ParamFile, ParamMap, ParamValue};
pub use scenario::*;
