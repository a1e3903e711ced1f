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

use crate::problem::{QpProblem, RelaxationError};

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

/// Settings of a relaxed solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Relaxation {
    /// The rows that get a slack.
    pub rows: RelaxRows,
    /// Weight of `sum s_i`; above the rows' multipliers the penalty is exact (no slack when
    /// the hard problem is feasible).
    pub linear_penalty: f64,
    /// Weight of `1/2 sum s_i^2`; keeps the extended `Q` positive definite. The default 2 equals
    /// the CBF filter's `Q = 2 I`, so the relaxed filter keeps `Q = c I` (and the fast path).
    pub quadratic_penalty: f64,
}

impl Default for Relaxation {
    fn default() -> Self {
        Self {
            rows: RelaxRows::All,
            linear_penalty: 1e3,
            quadratic_penalty: 2.0,
        }
    }
}

impl Relaxation {
    /// Checks the penalties.
    pub fn validate(&self) -> Result<(), RelaxationError> {
        if !(self.quadratic_penalty.is_finite() && self.quadratic_penalty > 0.0) {
            let value = self.quadratic_penalty;
            return Err(RelaxationError {
                name: "quadratic_penalty",
                need: "positive and finite",
                value,
            });
        }
        if !(self.linear_penalty.is_finite() && self.linear_penalty >= 0.0) {
            let value = self.linear_penalty;
            return Err(RelaxationError {
                name: "linear_penalty",
                need: "non-negative and finite",
                value,
            });
        }
        Ok(())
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
