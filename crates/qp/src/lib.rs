#![doc = include_str!("../README.md")]
//!
//! A differentiable convex QP layer, the safety filter of AM-CBF.
//!
//! One instance, in the layer's standard form:
//!
//! ```text
//! minimize    1/2 u^T Q u + q^T u
//! subject to  G u <= h,   lower <= u <= upper (optional),   ||u||_2 <= r (optional)
//! ```
//!
//! The CBF filter `min ||u - u_rl||^2 s.t. L_f h + L_g h u >= -kappa(h)` is the instance `Q = 2 I`,
//! `q = -2 u_rl`, `G = -L_g h`, `h = L_f h + kappa(h)` ([`QpProblem::filter`]).
//!
//! **Forward.** [`QpLayer::solve`] uses Clarabel (built once per shape, reused through its data
//! updates) and then *polishes*: on the detected active set it solves the KKT equations
//! `Q u + q + G_A^T lambda + mu u = 0`, `G_A u = h_A`, `1/2 (u^T u - r^2) = 0` exactly and keeps
//! the point when it is primal and dual feasible. Small filter instances (`Q = c I`, `n <= 8`)
//! take an exact active-set fast path instead ([`Backend`]). Infeasibility is a status;
//! [`QpLayer::solve_relaxed`] adds penalised non-negative slacks to chosen rows.
//!
//! **Backward.** [`QpLayer::backward`] differentiates `u*` implicitly (OptNet): with `g = dL/du*`,
//! it solves `[Q + mu I, G_A^T, u; G_A, 0, 0; u^T, 0, 0] [d_u; d_l; d_m] = [-g; 0; 0]` and returns
//! `dL/dq = d_u`, `dL/dh_A = -d_l`, `dL/dG_A = lambda d_u^T + d_l u^T`, `dL/dQ = d_u u^T`,
//! `dL/dr = -r d_m` ([`QpGradient`]).
//!
//! **Batches and the tape.** [`BatchLayer`] solves and differentiates many instances on a fixed
//! number of threads with thread-count-independent results; [`qp_layer`] records a batch as one
//! operation of `amcbf-tape`.
//!
//! ```
//! use amcbf_qp::{QpLayer, QpProblem, QpSettings, QpStatus};
//! # use faer::Mat;
//! // Filter u_rl = (0.5, 0.2) against the half-plane u_0 + u_1 >= 1.2 in the box [-1, 1]^2.
//! let g = Mat::from_fn(1, 2, |_, _| -1.0);
//! let problem = QpProblem::filter(&[0.5, 0.2], g, vec![-1.2])
//!     .unwrap()
//!     .with_box(vec![-1.0; 2], vec![1.0; 2])
//!     .unwrap();
//! let mut layer = QpLayer::default();
//! let sol = layer.solve(&problem);
//! assert_eq!(sol.status, QpStatus::Solved);
//! assert!((sol.u[0] - 0.75).abs() < 1e-12 && (sol.u[1] - 0.45).abs() < 1e-12);
//! // d(u_0 + u_1)/dh: tightening the CBF row moves the action one-for-one.
//! let grad = layer.backward(&problem, &sol, &[1.0, 1.0]);
//! assert!((grad.h[0] - (-1.0)).abs() < 1e-12);
//! ```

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
