//! The relaxed problem: a non-negative slack `s_i` on chosen rows of `G`, penalised in the
//! objective, with every other constraint (other rows, box, norm bound) kept hard:
//!
//! ```text
//! minimize    1/2 u^T Q u + q^T u + sum_i (linear_penalty s_i + quadratic_penalty / 2 s_i^2)
//! subject to  G_i u - s_i <= h_i (relaxed rows),  G_i u <= h_i (others),  s >= 0,  box, norm
//! ```
//!
//! It is again a QP of the layer's form (in `(u, s)`, with the box and norm on `u` only), so it
//! is solved and differentiated by the same code.

use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::error::RelaxationError;
use crate::problem::QpProblem;

/// Which rows of `G` may be relaxed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RelaxRows {
    /// Every row of `G` (the box and norm bound stay hard).
    #[default]
    All,
    /// Only these rows of `G`.
    Only(Vec<usize>),
}

/// Settings of a relaxed solve, checked once when made ([`Relaxation::new`], or when read with
/// serde), so that every solve can use them as they are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RelaxationFields")]
pub struct Relaxation {
    rows: RelaxRows,
    linear_penalty: f64,
    quadratic_penalty: f64,
}

/// [`Relaxation`]'s fields as written in a file, before they are checked.
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RelaxationFields {
    rows: RelaxRows,
    linear_penalty: f64,
    quadratic_penalty: f64,
}

impl Default for RelaxationFields {
    fn default() -> Self {
        let d = Relaxation::default();
        Self {
            rows: d.rows,
            linear_penalty: d.linear_penalty,
            quadratic_penalty: d.quadratic_penalty,
        }
    }
}

impl TryFrom<RelaxationFields> for Relaxation {
    type Error = RelaxationError;
    fn try_from(f: RelaxationFields) -> Result<Self, RelaxationError> {
        Relaxation::new(f.rows, f.linear_penalty, f.quadratic_penalty)
    }
}

impl Default for Relaxation {
    /// Every row, `linear_penalty` 1e3, `quadratic_penalty` 2.
    fn default() -> Self {
        Self {
            rows: RelaxRows::All,
            linear_penalty: 1e3,
            quadratic_penalty: 2.0,
        }
    }
}

impl Relaxation {
    /// A slack on `rows`, penalised by `linear_penalty sum s_i + quadratic_penalty / 2 sum s_i^2`.
    /// Above the rows' multipliers the linear penalty is exact (no slack when the hard problem
    /// is feasible); the quadratic one keeps the extended `Q` positive definite, and its default
    /// 2 equals the CBF filter's `Q = 2 I`, so that the relaxed filter keeps `Q = c I` (and the
    /// fast path).
    ///
    /// # Errors
    /// When `quadratic_penalty` is not positive and finite, or `linear_penalty` not non-negative
    /// and finite.
    pub fn new(
        rows: RelaxRows,
        linear_penalty: f64,
        quadratic_penalty: f64,
    ) -> Result<Self, RelaxationError> {
        if !(quadratic_penalty.is_finite() && quadratic_penalty > 0.0) {
            return Err(RelaxationError {
                name: "quadratic_penalty",
                need: "positive and finite",
                value: quadratic_penalty,
            });
        }
        if !(linear_penalty.is_finite() && linear_penalty >= 0.0) {
            return Err(RelaxationError {
                name: "linear_penalty",
                need: "non-negative and finite",
                value: linear_penalty,
            });
        }
        Ok(Self {
            rows,
            linear_penalty,
            quadratic_penalty,
        })
    }

    /// The rows that get a slack.
    pub fn rows(&self) -> &RelaxRows {
        &self.rows
    }

    /// The weight of `sum s_i`.
    pub fn linear_penalty(&self) -> f64 {
        self.linear_penalty
    }

    /// The weight of `1/2 sum s_i^2`.
    pub fn quadratic_penalty(&self) -> f64 {
        self.quadratic_penalty
    }

    /// The relaxed rows of `p`, in order.
    pub(crate) fn rows_of(&self, p: &QpProblem) -> Vec<usize> {
        match &self.rows {
            RelaxRows::All => (0..p.m()).collect(),
            RelaxRows::Only(rows) => {
                let mut r: Vec<usize> = rows.iter().copied().filter(|&i| i < p.m()).collect();
                r.sort_unstable();
                r.dedup();
                r
            }
        }
    }

    /// The extended problem in `(u, s)`.
    #[allow(non_snake_case)]
    pub(crate) fn extend(&self, p: &QpProblem) -> QpProblem {
        let relaxed = self.rows_of(p);
        let (n, m, k) = (p.n(), p.m(), relaxed.len());
        let Q = Mat::from_fn(n + k, n + k, |i, j| {
            if i < n && j < n {
                p.Q[(i, j)]
            } else if i == j {
                self.quadratic_penalty
            } else {
                0.0
            }
        });
        let mut q = p.q.clone();
        q.extend(std::iter::repeat_n(self.linear_penalty, k));
        let G = Mat::from_fn(m + k, n + k, |i, j| match (i < m, j < n) {
            (true, true) => p.G[(i, j)],
            (true, false) => -f64::from(relaxed[j - n] == i),
            (false, true) => 0.0,
            (false, false) => -f64::from(i - m == j - n),
        });
        let mut h = p.h.clone();
        h.extend(std::iter::repeat_n(0.0, k));
        QpProblem {
            Q,
            q,
            G,
            h,
            bounds: p.bounds.clone(),
            norm_bound: p.norm_bound,
            bounded: p.n(),
        }
    }
}
