use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder};
use serde::{Deserialize, Serialize};

use crate::error::SettingsError;

/// Which forward solver runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The fast exact path where the instance is in its scope (`Q = c I`, `n <= 8`, at most
    /// [`FAST_MAX_ROWS`] rows of `G`; relaxed problems too), Clarabel otherwise, when the fast
    /// path fails, or to confirm an infeasibility verdict whose Farkas certificate (the fast
    /// path's multipliers of the rows it found dependent) does not check with a margin.
    #[default]
    Auto,
    /// Always Clarabel.
    Clarabel,
    /// The fast path; outside its scope or on failure it still falls back to Clarabel.
    Fast,
}

/// Whether the interior-point solution is polished on its active set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Polish {
    /// Solve the equality-constrained KKT system of the detected active set and keep that point
    /// when it is primal and dual feasible (the default).
    #[default]
    On,
    /// Return the interior-point iterate as it is.
    Off,
}

/// Largest number of `G` rows the fast path takes.
pub const FAST_MAX_ROWS: usize = 16;
/// Largest number of variables the fast path takes.
pub const FAST_MAX_VARS: usize = 8;

/// Settings of a [`crate::QpLayer`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QpSettings {
    /// Forward solver.
    pub backend: Backend,
    /// Polishing of Clarabel's solution.
    pub polish: Polish,
    /// Clarabel's iteration limit.
    pub max_iter: u32,
    /// Clarabel's gap and feasibility tolerances.
    pub tolerance: f64,
    /// The weakly-active rule of the adjoint: a row (or the norm bound) enters the adjoint's
    /// active set only when its multiplier exceeds `active_tol * (1 + max multiplier)`. A row
    /// whose multiplier and slack are both below it is weakly active and treated as inactive:
    /// the gradient is then the one-sided derivative in which the row stays slack.
    pub active_tol: f64,
}

impl QpSettings {
    /// Checks every setting's range (and that Clarabel takes them): `max_iter` in
    /// `1..=1_000_000`, `tolerance` finite in `(0, 1)`, `active_tol` finite in `[0, 1)`. A layer
    /// is only built from checked settings ([`crate::QpLayer::new`]).
    pub fn check(&self) -> Result<(), SettingsError> {
        let bad = |name, value: String, need: &str| SettingsError {
            name,
            value,
            need: need.to_string(),
        };
        if !(1..=1_000_000).contains(&self.max_iter) {
            return Err(bad(
                "max_iter",
                self.max_iter.to_string(),
                "must be in 1..=1000000",
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(bad(
                "tolerance",
                self.tolerance.to_string(),
                "must be finite in (0, 1)",
            ));
        }
        if !(self.active_tol.is_finite() && (0.0..1.0).contains(&self.active_tol)) {
            return Err(bad(
                "active_tol",
                self.active_tol.to_string(),
                "must be finite in [0, 1)",
            ));
        }
        try_settings(self).map(|_| ()).map_err(|e| {
            bad(
                "tolerance",
                self.tolerance.to_string(),
                &format!("Clarabel refuses it: {e}"),
            )
        })
    }
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            backend: Backend::Auto,
            polish: Polish::On,
            max_iter: 100,
            tolerance: 1e-9,
            active_tol: 1e-9,
        }
    }
}

/// Clarabel's settings for `s`, or Clarabel's refusal.
pub(crate) fn try_settings(s: &QpSettings) -> Result<DefaultSettings<f64>, String> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .equilibrate_enable(false)
        .max_iter(s.max_iter)
        .tol_gap_abs(s.tolerance)
        .tol_gap_rel(s.tolerance)
        .tol_feas(s.tolerance)
        .build()
        .map_err(|e| e.to_string())
}
