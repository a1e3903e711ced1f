#![doc = include_str!("../README.md")]
//!
//! Reverse-mode automatic differentiation over dense `f64` matrices.
//!
//! A [`Tape`] records every operation as a node that knows its inputs and how to send a gradient
//! back to them (micrograd at matrix granularity). [`Tape::backward`] walks the record in reverse
//! and returns [`Gradients`]: for a scalar loss `L` and any recorded [`Var`] `x`, `dL/dx`, a matrix
//! of the shape of `x`. A value used several times accumulates the gradients of all its uses.
//!
//! Values are [`faer::Mat`]; by convention in this workspace features are rows and batch samples
//! are columns, so a linear layer is `W x + b` with `b` broadcast across columns.
//!
//! Operations: [`Tape::matmul`], the fused layer [`Tape::affine`] (`act(W x + b)` as one node), the
//! network [`Tape::mlp`] (in `f32` as one node with `f32` products on a wide batch), [`Tape::add`], [`Tape::sub`], [`Tape::mul`], the broadcasts
//! [`Tape::add_col`], [`Tape::add_row`], [`Tape::mul_col`], [`Tape::mul_row`], the elementwise
//! [`Tape::scale`], [`Tape::offset`], [`Tape::neg`], [`Tape::relu`], [`Tape::tanh`], [`Tape::softplus`],
//! [`Tape::sigmoid`], [`Tape::abs`], [`Tape::exp`], [`Tape::square`], [`Tape::sin`], [`Tape::cos`], [`Tape::sqrt`], [`Tape::recip`], [`Tape::ln`], [`Tape::clamp`],
//! the reductions [`Tape::sum`], [`Tape::mean`], [`Tape::sum_rows`], [`Tape::sum_cols`],
//! [`Tape::mean_cols`], the shape operations [`Tape::slice_rows`], [`Tape::slice_cols`],
//! [`Tape::concat_rows`], [`Tape::concat_cols`], [`Tape::gather_cols`], and [`Tape::custom`] for
//! any operation that implements [`CustomOp`] (its own forward and vector-Jacobian product).
//!
//! A tape made with [`Tape::inference`] computes values and records nothing to differentiate.
//! [`Tape::with_products`] sets the precision of its matrix products ([`Products`]: `f64`, or
//! factors rounded to `f32` for speed).
//! Shape mismatches are programming errors: they panic, naming both shapes, at the caller's line.
//!
//! ```
//! use amcbf_tape::{Tape, Mat};
//! let mut tape = Tape::new();
//! let w = tape.leaf(Mat::from_fn(1, 2, |_, j| (j + 1) as f64)); // [1, 2]
//! let x = tape.leaf(Mat::from_fn(2, 1, |i, _| i as f64 + 3.0)); // [3, 4]^T
//! let y = tape.matmul(w, x); // 11
//! let loss = tape.square(y); // 121
//! let grads = tape.backward(loss);
//! assert_eq!(grads.wrt(w)[(0, 1)], 2.0 * 11.0 * 4.0);
//! ```

mod gradcheck;
mod ops;
mod products;
mod tape;
mod vector_state;

pub use faer::{Mat, MatMut, MatRef};
pub use gradcheck::{check_gradients, GradCheck, InputCheck};
pub use ops::affine::Activation;
pub use ops::custom::CustomOp;
pub use ops::unary::sigmoid;
pub use products::Products;
pub use tape::{Gradients, Mode, Tape, Var};

/// The tape's performance internals, for crates that build on its kernels and for benchmarks:
/// the padded matrices its SIMD loops expect, the bare f64 product, and the log and replay of a
/// computation's matrix products (the floor rows of `cargo xtask bench`).
pub mod perf {
    pub use crate::ops::matmul::product_f64;
    pub use crate::products::{log_products, ProductReplay, ProductShape, F32_MIN_MACS};
    pub use crate::tape::{padded_copy, padded_zeros, zero_padding};
}
