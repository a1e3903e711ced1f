#![doc = include_str!("../README.md")]

mod adjoint;
mod batch;
mod clarabel_backend;
mod dense;
mod error;
mod fast;
mod kkt;
mod layer;
mod polish;
mod problem;
mod qp_log;
mod relax;
mod replay;
mod settings;
mod solution;
#[cfg(feature = "tape")]
mod tape_op;

pub use adjoint::QpGradient;
pub use batch::{BatchGradients, BatchLayer, Par, PARALLEL_MIN_WORK_US};
pub use error::{LayerError, ProblemError, RelaxationError, SettingsError, ThreadPoolError};
pub use layer::QpLayer;
pub use problem::QpProblem;
pub use qp_log::{log_qp, QpLog};
pub use relax::{RelaxRows, Relaxation};
pub use replay::QpReplay;
pub use settings::{Backend, Polish, QpSettings, FAST_MAX_ROWS, FAST_MAX_VARS};
pub use solution::{QpSolution, QpStatus, SolvedBy};
#[cfg(feature = "tape")]
pub use tape_op::{qp_layer, Outcome, QpInputs, QpSpec};
