use faer::{Mat, MatRef};

use crate::error::ProblemError;

/// One QP in the standard form of the layer:
///
/// ```text
/// minimize    1/2 u^T Q u + q^T u
/// subject to  G u <= h,   lower <= u <= upper (optional),   ||u||_2 <= norm_bound (optional)
/// ```
///
/// Validated at construction; the fields are read-only afterwards.
#[derive(Clone, Debug)]
#[allow(non_snake_case)]
pub struct QpProblem {
    pub(crate) Q: Mat<f64>,
    pub(crate) q: Vec<f64>,
    pub(crate) G: Mat<f64>,
    pub(crate) h: Vec<f64>,
    pub(crate) bounds: Option<(Vec<f64>, Vec<f64>)>,
    pub(crate) norm_bound: Option<f64>,
    /// The box and the norm bound apply to the first `bounded` variables (all of them for a
    /// user's problem; the relaxed problem appends unbounded slack variables).
    pub(crate) bounded: usize,
}

/// Checks that every value is finite; the index is formatted only for the offending entry.
fn check_finite<I: std::fmt::Display>(
    part: &'static str,
    values: impl IntoIterator<Item = (I, f64)>,
) -> Result<(), ProblemError> {
    for (index, value) in values {
        if !value.is_finite() {
            return Err(ProblemError::NonFinite {
                part,
                index: index.to_string(),
                value,
            });
        }
    }
    Ok(())
}

/// A matrix position, printed `[i][j]`.
struct At(usize, usize);

impl std::fmt::Display for At {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}][{}]", self.0, self.1)
    }
}

/// A vector position, printed `[i]`.
struct AtVec(usize);

impl std::fmt::Display for AtVec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}]", self.0)
    }
}

fn shape_err(part: &'static str, got: (usize, usize), expected: (usize, usize)) -> ProblemError {
    ProblemError::Shape {
        part,
        got: format!("{}x{}", got.0, got.1),
        expected: format!("{}x{}", expected.0, expected.1),
    }
}

fn mat_entries(m: MatRef<'_, f64>) -> impl Iterator<Item = (At, f64)> + '_ {
    (0..m.nrows()).flat_map(move |i| (0..m.ncols()).map(move |j| (At(i, j), m[(i, j)])))
}

fn vec_entries(v: &[f64]) -> impl Iterator<Item = (AtVec, f64)> + '_ {
    v.iter().enumerate().map(|(i, x)| (AtVec(i), *x))
}

/// A box of `n` entries a side: the right lengths, finite, and `lower <= upper`.
fn check_box(n: usize, lower: &[f64], upper: &[f64]) -> Result<(), ProblemError> {
    for (part, v) in [("lower", lower), ("upper", upper)] {
        if v.len() != n {
            return Err(shape_err(part, (v.len(), 1), (n, 1)));
        }
        check_finite(part, vec_entries(v))?;
    }
    match (0..n).find(|&i| lower[i] > upper[i]) {
        Some(index) => Err(ProblemError::BoundsCrossed {
            index,
            lower: lower[index],
            upper: upper[index],
        }),
        None => Ok(()),
    }
}

/// `q` of length `n`, `G` with `n` columns (or no rows), `h` one entry per row of `G`.
#[allow(non_snake_case)]
fn check_linear_shapes(
    n: usize,
    q: &[f64],
    G: MatRef<'_, f64>,
    h: &[f64],
) -> Result<(), ProblemError> {
    if q.len() != n {
        return Err(shape_err("q", (q.len(), 1), (n, 1)));
    }
    if G.ncols() != n && G.nrows() != 0 {
        return Err(shape_err("G", (G.nrows(), G.ncols()), (G.nrows(), n)));
    }
    if h.len() != G.nrows() {
        return Err(shape_err("h", (h.len(), 1), (G.nrows(), 1)));
    }
    Ok(())
}

/// `q`, `G` and `h` finite.
#[allow(non_snake_case)]
fn check_linear(q: &[f64], G: MatRef<'_, f64>, h: &[f64]) -> Result<(), ProblemError> {
    check_finite("q", vec_entries(q))?;
    check_finite("G", mat_entries(G))?;
    check_finite("h", vec_entries(h))
}

/// A norm bound: positive and finite.
fn check_norm_bound(r: f64) -> Result<(), ProblemError> {
    if r.is_finite() && r > 0.0 {
        Ok(())
    } else {
        Err(ProblemError::NormBound(r))
    }
}

#[allow(non_snake_case)]
impl QpProblem {
    /// Validates and builds a problem. `G` is `m x n` (`m = 0` allowed), `h` has length `m`.
    pub fn new(Q: Mat<f64>, q: Vec<f64>, G: Mat<f64>, h: Vec<f64>) -> Result<Self, ProblemError> {
        Self::check_q(Q.as_ref())?;
        Self::with_checked_q(Q, q, G, h)
    }

    /// Checks that `Q` is square, non-empty, finite, symmetric and positive definite.
    pub(crate) fn check_q(Q: MatRef<'_, f64>) -> Result<(), ProblemError> {
        let n = Q.nrows();
        if n == 0 {
            return Err(ProblemError::Empty);
        }
        if Q.ncols() != n {
            return Err(shape_err("Q", (Q.nrows(), Q.ncols()), (n, n)));
        }
        check_finite("Q", mat_entries(Q))?;
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (Q[(i, j)], Q[(j, i)]);
                if (a - b).abs() > 1e-12 * (1.0 + a.abs().max(b.abs())) {
                    return Err(ProblemError::NotSymmetric { i, j, a, b });
                }
            }
        }
        if Q.llt(faer::Side::Lower).is_err() {
            return Err(ProblemError::NotPositiveDefinite);
        }
        Ok(())
    }

    /// [`QpProblem::new`] for a `Q` that passed [`QpProblem::check_q`] (a batch's shared `Q`,
    /// checked once): validates the rest.
    pub(crate) fn with_checked_q(
        Q: Mat<f64>,
        q: Vec<f64>,
        G: Mat<f64>,
        h: Vec<f64>,
    ) -> Result<Self, ProblemError> {
        let n = Q.nrows();
        check_linear_shapes(n, &q, G.as_ref(), &h)?;
        check_linear(&q, G.as_ref(), &h)?;
        let G = if G.nrows() == 0 { Mat::zeros(0, n) } else { G };
        Ok(Self {
            Q,
            q,
            G,
            h,
            bounds: None,
            norm_bound: None,
            bounded: n,
        })
    }

    /// Overwrites this problem, in place (keeping its allocations), with the one
    /// `with_checked_q(Q, q, G, h)` and then `with_options(bounds, norm_bound)` would build from
    /// entries given by index (`G` by `(row, column)`), and validates it as they do. On an error
    /// the problem's contents are unspecified.
    #[allow(non_snake_case)]
    #[cfg(feature = "tape")]
    pub(crate) fn refill(
        &mut self,
        Q: &Mat<f64>,
        (m, q, G, h): (
            usize,
            impl Fn(usize) -> f64,
            impl Fn(usize, usize) -> f64,
            impl Fn(usize) -> f64,
        ),
        bounds: Option<(impl Fn(usize) -> f64, impl Fn(usize) -> f64)>,
        norm_bound: Option<f64>,
    ) -> Result<(), ProblemError> {
        let n = Q.nrows();
        if self.Q.nrows() != n || self.Q.ncols() != n {
            self.Q = Q.clone();
        } else {
            self.Q.copy_from(Q);
        }
        self.q.clear();
        self.q.extend((0..n).map(&q));
        if self.G.nrows() != m || self.G.ncols() != n {
            self.G = Mat::zeros(m, n);
        }
        for j in 0..n {
            for i in 0..m {
                self.G[(i, j)] = G(i, j);
            }
        }
        self.h.clear();
        self.h.extend((0..m).map(&h));
        check_linear(&self.q, self.G.as_ref(), &self.h)?;
        self.bounded = n;
        self.norm_bound = None;
        match bounds {
            Some((lower, upper)) => {
                let (mut l, mut u) = self.bounds.take().unwrap_or_default();
                l.clear();
                l.extend((0..n).map(lower));
                u.clear();
                u.extend((0..n).map(upper));
                check_box(n, &l, &u)?;
                self.bounds = Some((l, u));
            }
            None => self.bounds = None,
        }
        if let Some(r) = norm_bound {
            check_norm_bound(r)?;
            self.norm_bound = Some(r);
        }
        Ok(())
    }

    /// Adds the box `lower <= u <= upper`.
    pub fn with_box(mut self, lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, ProblemError> {
        check_box(self.n(), &lower, &upper)?;
        self.bounds = Some((lower, upper));
        Ok(self)
    }

    /// Adds the norm bound `||u||_2 <= r`.
    pub fn with_norm_bound(mut self, r: f64) -> Result<Self, ProblemError> {
        check_norm_bound(r)?;
        self.norm_bound = Some(r);
        Ok(self)
    }

    /// Builds a problem from optional parts, as in the reference JSON (`null` for absent parts).
    pub fn from_parts(
        Q: Mat<f64>,
        q: Vec<f64>,
        G: Mat<f64>,
        h: Vec<f64>,
        lower: Option<Vec<f64>>,
        upper: Option<Vec<f64>>,
        norm_bound: Option<f64>,
    ) -> Result<Self, ProblemError> {
        Self::check_q(Q.as_ref())?;
        Self::with_checked_q(Q, q, G, h)?.with_options(lower, upper, norm_bound)
    }

    /// Adds the optional box and norm bound of [`QpProblem::from_parts`].
    pub(crate) fn with_options(
        self,
        lower: Option<Vec<f64>>,
        upper: Option<Vec<f64>>,
        norm_bound: Option<f64>,
    ) -> Result<Self, ProblemError> {
        let p = match (lower, upper) {
            (Some(l), Some(u)) => self.with_box(l, u)?,
            (None, None) => self,
            (Some(_), None) => return Err(ProblemError::HalfBox { given: "lower" }),
            (None, Some(_)) => return Err(ProblemError::HalfBox { given: "upper" }),
        };
        match norm_bound {
            Some(r) => p.with_norm_bound(r),
            None => Ok(p),
        }
    }

    /// The CBF filter instance `min ||u - u_rl||^2 s.t. G u <= h` (`Q = 2 I`, `q = -2 u_rl`).
    pub fn filter(u_rl: &[f64], G: Mat<f64>, h: Vec<f64>) -> Result<Self, ProblemError> {
        let n = u_rl.len();
        let Q = Mat::from_fn(n, n, |i, j| if i == j { 2.0 } else { 0.0 });
        Self::new(Q, u_rl.iter().map(|v| -2.0 * v).collect(), G, h)
    }

    /// Number of variables `n`.
    pub fn n(&self) -> usize {
        self.Q.nrows()
    }
    /// Number of rows `m` of `G`.
    pub fn m(&self) -> usize {
        self.G.nrows()
    }
    /// `Q`.
    pub fn Q(&self) -> &Mat<f64> {
        &self.Q
    }
    /// `q`.
    pub fn q(&self) -> &[f64] {
        &self.q
    }
    /// `G`.
    pub fn G(&self) -> &Mat<f64> {
        &self.G
    }
    /// `h`.
    pub fn h(&self) -> &[f64] {
        &self.h
    }
    /// `(lower, upper)` when a box is set.
    pub fn bounds(&self) -> Option<(&[f64], &[f64])> {
        self.bounds
            .as_ref()
            .map(|(l, u)| (l.as_slice(), u.as_slice()))
    }
    /// The norm bound when set.
    pub fn norm_bound(&self) -> Option<f64> {
        self.norm_bound
    }

    /// Replaces the linear data in place (same shapes), for reuse in a loop without reallocation.
    /// Values are checked for finiteness.
    pub fn set_linear(&mut self, q: &[f64], G: &Mat<f64>, h: &[f64]) -> Result<(), ProblemError> {
        if q.len() != self.n() {
            return Err(shape_err("q", (q.len(), 1), (self.n(), 1)));
        }
        if G.nrows() != self.m() || (G.ncols() != self.n() && self.m() > 0) {
            return Err(shape_err("G", (G.nrows(), G.ncols()), (self.m(), self.n())));
        }
        if h.len() != self.m() {
            return Err(shape_err("h", (h.len(), 1), (self.m(), 1)));
        }
        check_linear(q, G.as_ref(), h)?;
        self.q.copy_from_slice(q);
        if self.m() > 0 {
            self.G.copy_from(G);
        }
        self.h.copy_from_slice(h);
        Ok(())
    }

    /// Makes this problem the one [`QpProblem::from_parts`] would build from these parts, in
    /// place: a batch refills the problems of its previous call instead of allocating new ones.
    /// Everything is validated first, as `from_parts` does, so on an error the problem is
    /// unchanged; `Q` is checked (its Cholesky factor included) only when it differs from the
    /// problem's own, which passed the check already.
    #[allow(clippy::too_many_arguments)]
    pub fn set_parts(
        &mut self,
        Q: MatRef<'_, f64>,
        q: &[f64],
        G: MatRef<'_, f64>,
        h: &[f64],
        lower: Option<&[f64]>,
        upper: Option<&[f64]>,
        norm_bound: Option<f64>,
    ) -> Result<(), ProblemError> {
        let n = Q.nrows();
        let same_q = self.Q.nrows() == n
            && self.Q.ncols() == Q.ncols()
            && (0..n).all(|j| (0..n).all(|i| self.Q[(i, j)].to_bits() == Q[(i, j)].to_bits()));
        if !same_q {
            Self::check_q(Q)?;
        }
        check_linear_shapes(n, q, G, h)?;
        check_linear(q, G, h)?;
        match (lower, upper) {
            (Some(l), Some(u)) => check_box(n, l, u)?,
            (None, None) => {}
            (Some(_), None) => return Err(ProblemError::HalfBox { given: "lower" }),
            (None, Some(_)) => return Err(ProblemError::HalfBox { given: "upper" }),
        }
        if let Some(r) = norm_bound {
            check_norm_bound(r)?;
        }
        if !same_q {
            self.Q = Q.to_owned();
        }
        self.q.clear();
        self.q.extend_from_slice(q);
        let m = G.nrows();
        if self.G.nrows() != m || self.G.ncols() != n {
            self.G = Mat::zeros(m, n);
        }
        if m > 0 {
            self.G.copy_from(G);
        }
        self.h.clear();
        self.h.extend_from_slice(h);
        self.bounds = match (lower, upper, self.bounds.take()) {
            (Some(l), Some(u), kept) => {
                let (mut kl, mut ku) = kept.unwrap_or_default();
                kl.clear();
                kl.extend_from_slice(l);
                ku.clear();
                ku.extend_from_slice(u);
                Some((kl, ku))
            }
            _ => None,
        };
        self.norm_bound = norm_bound;
        self.bounded = n;
        Ok(())
    }

    /// Number of linear rows the solver sees: `G`, then the upper bounds, then the lower bounds.
    pub(crate) fn rows(&self) -> usize {
        self.m()
            + if self.bounds.is_some() {
                2 * self.bounded
            } else {
                0
            }
    }

    /// Linear row `i` of the stacked system `A u <= b` (G rows, `e_j` upper rows, `-e_j` lower rows):
    /// its coefficient of `u_j`.
    #[inline]
    pub(crate) fn row_coef(&self, i: usize, j: usize) -> f64 {
        let m = self.m();
        if i < m {
            self.G[(i, j)]
        } else if i < m + self.bounded {
            f64::from(i - m == j)
        } else {
            -f64::from(i - m - self.bounded == j)
        }
    }

    /// Right-hand side of stacked linear row `i`.
    #[inline]
    pub(crate) fn row_rhs(&self, i: usize) -> f64 {
        let m = self.m();
        if i < m {
            self.h[i]
        } else {
            let (l, u) = self
                .bounds
                .as_ref()
                .expect("box rows exist only with a box");
            if i < m + self.bounded {
                u[i - m]
            } else {
                -l[i - m - self.bounded]
            }
        }
    }

    /// `Q = c I` for some `c > 0`: the scale `c`.
    pub(crate) fn scaled_identity(&self) -> Option<f64> {
        let n = self.n();
        let c = self.Q[(0, 0)];
        let ok = (0..n).all(|i| (0..n).all(|j| self.Q[(i, j)] == if i == j { c } else { 0.0 }));
        (ok && c > 0.0).then_some(c)
    }
}
