//! Why a problem, a relaxation or a batch layer was refused.

use thiserror::Error;

/// Why a QP's data was refused at construction.
#[derive(Clone, Debug, PartialEq, Error)]
#[non_exhaustive]
pub enum ProblemError {
    /// The problem has no variables.
    #[error("the problem has no variables (Q is 0x0)")]
    Empty,
    /// A part has the wrong shape.
    #[error("{part} has shape {got}, expected {expected}")]
    Shape {
        /// Which part (`Q`, `q`, `G`, `h`, `lower`, `upper`).
        part: &'static str,
        /// The shape given.
        got: String,
        /// The shape required.
        expected: String,
    },
    /// A part holds a NaN or an infinity.
    #[error("{part} holds a non-finite value {value} at {index}")]
    NonFinite {
        /// Which part.
        part: &'static str,
        /// Where (row, column) or (index).
        index: String,
        /// The offending value.
        value: f64,
    },
    /// `Q` is not symmetric.
    #[error("Q is not symmetric: Q[{i}][{j}] = {a} but Q[{j}][{i}] = {b}")]
    NotSymmetric {
        /// Row.
        i: usize,
        /// Column.
        j: usize,
        /// `Q[i][j]`.
        a: f64,
        /// `Q[j][i]`.
        b: f64,
    },
    /// `Q` is not positive definite.
    #[error("Q is not positive definite (its Cholesky factorisation fails)")]
    NotPositiveDefinite,
    /// A lower bound exceeds its upper bound.
    #[error("lower[{index}] = {lower} exceeds upper[{index}] = {upper}")]
    BoundsCrossed {
        /// Which coordinate.
        index: usize,
        /// Its lower bound.
        lower: f64,
        /// Its upper bound.
        upper: f64,
    },
    /// Only one of `lower` and `upper` was given.
    #[error("a box needs both lower and upper; only {given} was given")]
    HalfBox {
        /// The part that was given.
        given: &'static str,
    },
    /// The norm bound is not positive.
    #[error("norm_bound must be positive and finite, got {0}")]
    NormBound(f64),
}

/// A relaxation penalty is out of range (the quadratic one must be positive, the linear one
/// non-negative, both finite): the error of [`Relaxation::new`](crate::Relaxation::new).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("relaxation {name} must be {need}, got {value}")]
pub struct RelaxationError {
    /// `linear_penalty` or `quadratic_penalty`.
    pub name: &'static str,
    /// What it must be.
    pub need: &'static str,
    /// The value given.
    pub value: f64,
}

/// The batch layer's thread pool could not be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("cannot build a thread pool of {threads} threads: {reason}")]
pub struct ThreadPoolError {
    /// Threads asked for.
    pub threads: usize,
    /// Why it failed.
    pub reason: String,
}

/// A layer setting out of its range (or refused by Clarabel), named with its value.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("QP setting {name} = {value}: {need}")]
pub struct SettingsError {
    /// The setting (`QpSettings` field).
    pub name: &'static str,
    /// Its value.
    pub value: String,
    /// What it must be.
    pub need: String,
}

/// Why a [`crate::BatchLayer`] could not be built.
#[derive(Clone, Debug, Error)]
#[non_exhaustive]
pub enum LayerError {
    /// A setting is out of range.
    #[error(transparent)]
    Settings(#[from] SettingsError),
    /// The thread pool could not be built.
    #[error(transparent)]
    ThreadPool(#[from] ThreadPoolError),
}
