//! The exact fast path for the filter's own instances: `Q = c I`, at most
//! [`FAST_MAX_VARS`] variables and [`FAST_MAX_ROWS`] rows of `G`, with a box and/or a norm bound.
//!
//! Without the norm bound the problem is the Euclidean projection of `u0 = -q / c` onto a
//! polyhedron, solved exactly by the dual active-set method of Goldfarb and Idnani (with the
//! identity Hessian): start at the unconstrained minimiser, add the most violated row, step in
//! primal and dual space, drop a row whose multiplier would turn negative. Finite, and it detects
//! infeasibility.
//!
//! With the norm bound active the solution is the projection for `Q = (c + mu) I` at the `mu > 0`
//! where `||u(mu)|| = r`. On a fixed active set `u(mu) = w + P q_perp / (c + mu)` with `w` the
//! least-norm point of the active rows, so `||u||^2 = ||w||^2 + ||P q||^2 / (c + mu)^2` and `mu`
//! has a closed form; iterating "solve the projection, update `mu` from its active set" (kept
//! inside a bisection bracket) stops when the active set repeats, at the exact solution.
//!
//! A relaxed problem ([`crate::Relaxation`]) bounds the norm of its first `bounded` variables
//! only, the slacks being free of it: then the metric is `(c + mu)` on that block and `c` on the
//! rest, each `mu` a projection in rescaled variables, and a bracketed secant finds the `mu`
//! where the bound holds with equality ([`find_mu_partial`]).

use crate::dense::lu_solve;
use crate::problem::QpProblem;
use crate::settings::{FAST_MAX_ROWS, FAST_MAX_VARS};
use crate::solution::{QpSolution, QpStatus, SolvedBy};

const MAX_ROWS: usize = FAST_MAX_ROWS + 2 * FAST_MAX_VARS;
type Row = [f64; FAST_MAX_VARS];

/// The stacked rows `a_i^T u <= b_i` of an instance, on the stack.
struct Rows {
    n: usize,
    count: usize,
    a: [Row; MAX_ROWS],
    b: [f64; MAX_ROWS],
}

impl Rows {
    /// Holds the stacked rows of `p` (its `G` rows, then the box's upper and lower rows) from
    /// now on; the entries beyond them are left as they were, and never read.
    fn fill(&mut self, p: &QpProblem) {
        let n = p.n();
        self.n = n;
        self.count = p.rows();
        for i in 0..self.count {
            for j in 0..n {
                self.a[i][j] = p.row_coef(i, j);
            }
            self.b[i] = p.row_rhs(i);
        }
    }
}

/// What the fast path keeps between calls: its stacked rows, so that a call fills only the rows
/// it has instead of zeroing the whole stack array.
pub(crate) struct Scratch {
    rows: Rows,
}

impl Default for Scratch {
    fn default() -> Self {
        Self {
            rows: Rows {
                n: 0,
                count: 0,
                a: [[0.0; FAST_MAX_VARS]; MAX_ROWS],
                b: [0.0; MAX_ROWS],
            },
        }
    }
}

/// The active rows of the projection, in the order they became active, on the stack (at most
/// `n <= FAST_MAX_VARS` of them: a row joins only when it is independent of those already in).
#[derive(Clone, Copy)]
struct Active {
    rows: [usize; FAST_MAX_VARS],
    len: usize,
}

impl Active {
    fn new() -> Self {
        Self {
            rows: [0; FAST_MAX_VARS],
            len: 0,
        }
    }

    fn clear(&mut self) {
        self.len = 0;
    }

    fn push(&mut self, row: usize) {
        self.rows[self.len] = row;
        self.len += 1;
    }

    /// Removes the `idx`-th active row, keeping the others' order (as `Vec::remove`).
    fn remove(&mut self, idx: usize) {
        self.rows.copy_within(idx + 1..self.len, idx);
        self.len -= 1;
    }
}

impl std::ops::Deref for Active {
    type Target = [usize];
    fn deref(&self) -> &[usize] {
        &self.rows[..self.len]
    }
}

impl std::ops::DerefMut for Active {
    fn deref_mut(&mut self) -> &mut [usize] {
        &mut self.rows[..self.len]
    }
}

fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// Whether an instance is in the fast path's scope; its scale `c` when it is.
pub(crate) fn in_scope(p: &QpProblem) -> Option<f64> {
    if p.n() > FAST_MAX_VARS || p.m() > FAST_MAX_ROWS {
        return None;
    }
    p.scaled_identity()
}

/// Solves `(N^T N) y = rhs` for the active rows `N` (at most `n` of them); `None` when the Gram
/// matrix is singular.
fn gram_solve(rows: &Rows, active: &[usize], rhs: &[f64]) -> Option<Row> {
    let k = active.len();
    let n = rows.n;
    let mut g = [0.0; FAST_MAX_VARS * FAST_MAX_VARS];
    for i in 0..k {
        for j in 0..k {
            g[i + j * k] = dot(&rows.a[active[i]][..n], &rows.a[active[j]][..n]);
        }
    }
    let mut y = [0.0; FAST_MAX_VARS];
    y[..k].copy_from_slice(&rhs[..k]);
    lu_solve(&mut g[..k * k], k, &mut y[..k]).then_some(y)
}

/// The inactive row that `u` violates most, by its distance `(a^T u - b) / |a|`, among those
/// violated beyond rounding (`1e-13` of the point's and the row's scale); `None` when `u` meets
/// every row.
fn most_violated(rows: &Rows, u: &Row, active: &Active, scale: f64) -> Option<usize> {
    let n = rows.n;
    let mut worst = None;
    let mut worst_v = 0.0;
    for i in 0..rows.count {
        if active.contains(&i) {
            continue;
        }
        let v = dot(&rows.a[i][..n], &u[..n]) - rows.b[i];
        let norm_a = dot(&rows.a[i][..n], &rows.a[i][..n]).sqrt();
        if v > 1e-13 * (scale * (1.0 + norm_a) + rows.b[i].abs())
            && v / norm_a.max(1e-300) > worst_v
        {
            worst_v = v / norm_a.max(1e-300);
            worst = Some(i);
        }
    }
    worst
}

enum Projection {
    Done,
    /// No point meets the rows; `lam` then holds the Farkas multipliers found (see [`certifies`]).
    Infeasible,
    Failed,
}

/// Goldfarb-Idnani for `min 1/2 ||u - u0||^2 s.t. rows`: writes `u`, the multipliers `lam`
/// (indexed by row) and the active rows. On [`Projection::Infeasible`] `lam` holds instead the
/// multipliers `y >= 0` of the dependence found: the row being added is a combination of the
/// active ones with coefficients `r <= 0`, so `y = (1 on it, -r on them)` has `A^T y = 0` up to
/// rounding.
fn project(
    rows: &Rows,
    u0: &[f64],
    u: &mut Row,
    lam: &mut [f64; MAX_ROWS],
    active: &mut Active,
) -> Projection {
    let n = rows.n;
    u[..n].copy_from_slice(&u0[..n]);
    lam[..rows.count].fill(0.0);
    active.clear();
    let scale = 1.0 + u0[..n].iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for _ in 0..4 * (rows.count + n) + 8 {
        let Some(p) = most_violated(rows, u, active, scale) else {
            return Projection::Done;
        };
        let ap = rows.a[p];
        // Add p, dropping rows on the way while the step is partial.
        loop {
            let mut nta = [0.0; FAST_MAX_VARS];
            for (idx, &j) in active.iter().enumerate() {
                nta[idx] = dot(&rows.a[j][..n], &ap[..n]);
            }
            let Some(r) = gram_solve(rows, active, &nta) else {
                return Projection::Failed;
            };
            let mut z = ap;
            for (idx, &j) in active.iter().enumerate() {
                for k in 0..n {
                    z[k] -= r[idx] * rows.a[j][k];
                }
            }
            let zz = dot(&z[..n], &z[..n]);
            let viol = dot(&ap[..n], &u[..n]) - rows.b[p];
            let t1 = if zz > 1e-20 * dot(&ap[..n], &ap[..n]) {
                viol / zz
            } else {
                f64::INFINITY
            };
            let mut t2 = f64::INFINITY;
            let mut drop = None;
            for (idx, &j) in active.iter().enumerate() {
                if r[idx] > 1e-14 {
                    let t = lam[j] / r[idx];
                    if t < t2 {
                        t2 = t;
                        drop = Some(idx);
                    }
                }
            }
            if !t1.is_finite() && !t2.is_finite() {
                lam.fill(0.0);
                lam[p] = 1.0;
                for (idx, &j) in active.iter().enumerate() {
                    lam[j] = (-r[idx]).max(0.0);
                }
                return Projection::Infeasible;
            }
            let t = t1.min(t2);
            if t1.is_finite() {
                for k in 0..n {
                    u[k] -= t * z[k];
                }
            }
            for (idx, &j) in active.iter().enumerate() {
                lam[j] -= t * r[idx];
            }
            lam[p] += t;
            if t1 <= t2 {
                active.push(p);
                break;
            }
            let idx = drop.expect("a partial step drops a row");
            lam[active[idx]] = 0.0;
            active.remove(idx);
        }
    }
    Projection::Failed
}

/// Solves `p` (in scope, scale `c`) exactly into `sol`. Returns `None` when the method could not
/// finish (the caller falls back to Clarabel), else whether the verdict is certain: always for a
/// solution, and for an infeasibility verdict when its Farkas multipliers pass [`certifies`].
pub(crate) fn solve(
    p: &QpProblem,
    c: f64,
    sol: &mut QpSolution,
    scratch: &mut Scratch,
) -> Option<bool> {
    let n = p.n();
    scratch.rows.fill(p);
    let rows = &scratch.rows;
    let mut u = [0.0; FAST_MAX_VARS];
    let mut lam = [0.0; MAX_ROWS];
    let mut active = Active::new();
    let mut u0 = [0.0; FAST_MAX_VARS];
    let at_scale = |s: f64, u0: &mut Row| {
        for j in 0..n {
            u0[j] = -p.q[j] / s;
        }
    };
    at_scale(c, &mut u0);
    match project(rows, &u0, &mut u, &mut lam, &mut active) {
        Projection::Done => {}
        Projection::Infeasible => {
            sol.status = QpStatus::Infeasible;
            sol.solved_by = SolvedBy::Fast;
            return Some(certifies(p, rows, &lam));
        }
        Projection::Failed => return None,
    }
    let mut mu = 0.0;
    // The projection's multipliers are those of the original problem times `lam_scale`.
    let mut lam_scale = c;
    let b = p.bounded;
    if let Some(r) = p.norm_bound.filter(|_| b < n) {
        // The norm bound on the first `b` variables only (the relaxed problem's slacks are
        // free of it): a metric that differs between the two blocks.
        if dot(&u[..b], &u[..b]).sqrt() > r {
            mu = find_mu_partial(p, rows, c, r, &mut u, &mut lam, &mut active)?;
            lam_scale = 1.0;
        }
    } else if let Some(r) = p.norm_bound {
        if dot(&u[..n], &u[..n]).sqrt() > r {
            // Is the ball reachable at all? The least-norm point of the polyhedron decides.
            let mut w = [0.0; FAST_MAX_VARS];
            let mut lw = [0.0; MAX_ROWS];
            let mut aw = Active::new();
            match project(rows, &[0.0; FAST_MAX_VARS], &mut w, &mut lw, &mut aw) {
                Projection::Done => {}
                _ => return None,
            }
            if dot(&w[..n], &w[..n]).sqrt() > r * (1.0 + 1e-9) {
                // The least-norm point's multipliers `lw` are the certificate: `w = -A^T lw`.
                sol.status = QpStatus::Infeasible;
                sol.solved_by = SolvedBy::Fast;
                return Some(certifies(p, rows, &lw));
            }
            mu = find_mu(p, rows, c, r, &mut u, &mut lam, &mut active)?;
            lam_scale = c + mu;
        }
    }
    // Multipliers of the original problem: the projection's scaled by c + mu (by nothing after
    // the two-block metric, whose projection gives them as they are).
    write_solution(rows, (&u, &lam, &active), (lam_scale, mu), sol);
    Some(true)
}

/// Writes the projection's point `u`, its multipliers `lam` (scaled by `lam_scale` into the
/// original problem's) on its `active` rows, the rows' slacks and the norm multiplier `mu` into
/// `sol`, as solved by the fast path.
fn write_solution(
    rows: &Rows,
    (u, lam, active): (&Row, &[f64; MAX_ROWS], &Active),
    (lam_scale, mu): (f64, f64),
    sol: &mut QpSolution,
) {
    let n = rows.n;
    for i in 0..rows.count {
        sol.lambda[i] = if active.contains(&i) {
            lam_scale * lam[i].max(0.0)
        } else {
            0.0
        };
        sol.active[i] = active.contains(&i);
        sol.slack[i] = if sol.active[i] {
            0.0
        } else {
            rows.b[i] - dot(&rows.a[i][..n], &u[..n])
        };
    }
    sol.u.copy_from_slice(&u[..n]);
    sol.mu = mu;
    sol.norm_active = mu > 0.0;
    sol.status = QpStatus::Solved;
    sol.solved_by = SolvedBy::Fast;
    sol.iterations = 0;
    sol.polished = true;
}

/// Whether the multipliers `y >= 0` (indexed by row) prove that no `u` meets the rows of `p`
/// together with its box and norm bound (a Farkas certificate). Every feasible `u` has
/// `g . u <= beta` with `g = A^T y` and `beta = y^T b`; the proof holds when the least `g . u`
/// over the box, or over the ball of a norm bound on every variable, exceeds `beta` by
/// [`CERTAIN`] of the terms summed: far beyond rounding, and beyond what Clarabel's tolerances
/// would accept as feasible, so that a certified verdict is the one Clarabel would give. A proof
/// that does not hold leaves the verdict uncertain, and `Auto` asks Clarabel.
fn certifies(p: &QpProblem, rows: &Rows, y: &[f64; MAX_ROWS]) -> bool {
    let n = rows.n;
    // g, beta, and the sizes of the terms summed into beta and into g.
    let mut g = [0.0; FAST_MAX_VARS];
    let (mut beta, mut b_size, mut a_size) = (0.0, 0.0, 0.0);
    for i in 0..rows.count {
        let yi = y[i].max(0.0);
        if yi == 0.0 {
            continue;
        }
        for k in 0..n {
            g[k] += yi * rows.a[i][k];
        }
        beta += yi * rows.b[i];
        b_size += yi * rows.b[i].abs();
        a_size += yi * rows.a[i][..n].iter().map(|a| a.abs()).sum::<f64>();
    }
    // The least g . u over each set known to hold every feasible point (the largest is kept),
    // and how far from the origin that set reaches.
    let (mut least, mut reach) = (f64::NEG_INFINITY, f64::INFINITY);
    if let Some((lower, upper)) = p.bounds() {
        if p.bounded == n {
            let boxed: f64 = (0..n).map(|k| (g[k] * lower[k]).min(g[k] * upper[k])).sum();
            least = least.max(boxed);
            reach = (0..n).fold(0.0f64, |a, k| a.max(lower[k].abs()).max(upper[k].abs()));
        }
    }
    if let Some(r) = p.norm_bound.filter(|_| p.bounded == n) {
        least = least.max(-r * dot(&g[..n], &g[..n]).sqrt());
        reach = reach.min(r);
    }
    let size = b_size + a_size * reach + least.abs();
    least.is_finite() && size.is_finite() && least - beta > CERTAIN * size
}

/// The margin of a certified infeasibility verdict, relative to the terms of its proof (1000
/// times Clarabel's default tolerance: a point it would accept violates the rows by less).
const CERTAIN: f64 = 1e-6;

/// The norm multiplier: iterate the closed form of the current active set inside a bracket.
fn find_mu(
    p: &QpProblem,
    rows: &Rows,
    c: f64,
    r: f64,
    u: &mut Row,
    lam: &mut [f64; MAX_ROWS],
    active: &mut Active,
) -> Option<f64> {
    let n = rows.n;
    let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
    let mut u0 = [0.0; FAST_MAX_VARS];
    for _ in 0..100 {
        // Closed form on the current active set.
        let (mut b_a, mut q_a) = ([0.0; FAST_MAX_VARS], [0.0; FAST_MAX_VARS]);
        for (idx, &i) in active.iter().enumerate() {
            b_a[idx] = rows.b[i];
            q_a[idx] = dot(&rows.a[i][..n], &p.q[..n]);
        }
        let y = gram_solve(rows, active, &b_a)?;
        let t = gram_solve(rows, active, &q_a)?;
        let (mut w, mut pq) = ([0.0; FAST_MAX_VARS], [0.0; FAST_MAX_VARS]);
        pq[..n].copy_from_slice(&p.q[..n]);
        for (idx, &i) in active.iter().enumerate() {
            for k in 0..n {
                w[k] += y[idx] * rows.a[i][k];
                pq[k] -= t[idx] * rows.a[i][k];
            }
        }
        let room = r * r - dot(&w[..n], &w[..n]);
        let pqn = dot(&pq[..n], &pq[..n]).sqrt();
        let mut mu = if room > 0.0 && pqn > 0.0 {
            pqn / room.sqrt() - c
        } else {
            f64::NAN
        };
        if !(mu > lo && mu < hi) {
            mu = if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                4.0 * (c + lo) - c
            };
        }
        for j in 0..n {
            u0[j] = -p.q[j] / (c + mu);
        }
        let before = *active;
        if !matches!(project(rows, &u0, u, lam, active), Projection::Done) {
            return None;
        }
        let nu = dot(&u[..n], &u[..n]).sqrt();
        let same = {
            let (mut a, mut b) = (*active, before);
            a.sort_unstable();
            b.sort_unstable();
            *a == *b
        };
        if (nu - r).abs() <= 1e-13 * r || (same && (nu - r).abs() <= 1e-10 * r) {
            return Some(mu);
        }
        if nu > r {
            lo = mu;
        } else {
            hi = mu;
        }
        if hi.is_finite() && hi - lo <= 1e-15 * (c + hi) {
            return Some(mu);
        }
    }
    None
}

/// The projection at `mu` in the two-block metric of [`find_mu_partial`] (`rows` rescaled into
/// `scaled`): writes `u`, the multipliers and the active rows there, and returns `||u_{..b}||`;
/// `None` when the projection fails.
fn project_two_block(
    p: &QpProblem,
    rows: &Rows,
    scaled: &mut Rows,
    (c, mu): (f64, f64),
    (u, lam, active): (&mut Row, &mut [f64; MAX_ROWS], &mut Active),
) -> Option<f64> {
    let (n, b) = (rows.n, p.bounded);
    let (mut y, mut u0) = ([0.0; FAST_MAX_VARS], [0.0; FAST_MAX_VARS]);
    let (sb, sc) = ((c + mu).sqrt(), c.sqrt());
    let root = |j: usize| if j < b { sb } else { sc };
    for i in 0..rows.count {
        for j in 0..n {
            scaled.a[i][j] = rows.a[i][j] / root(j);
        }
    }
    for j in 0..n {
        u0[j] = -p.q[j] / root(j);
    }
    if !matches!(project(scaled, &u0, &mut y, lam, active), Projection::Done) {
        return None;
    }
    for j in 0..n {
        u[j] = y[j] / root(j);
    }
    Some(dot(&u[..b], &u[..b]).sqrt())
}

/// The norm multiplier when the bound `||u_{..b}|| <= r` covers only the first `b` of the `n`
/// variables: the stationarity `D u + q + A^T lam = 0` with `D = diag((c + mu) I_b, c I_{n-b})`.
/// At a given `mu` the problem is a projection in the variables `y = D^(1/2) u` (rows
/// `a D^(-1/2)`, centre `-D^(-1/2) q`), whose multipliers are the original ones; `||u_{..b}||`
/// falls as `mu` grows, and `1 / ||u_{..b}||` is linear in `mu` when no row couples the blocks,
/// so a bracketed secant on `1 / ||u_{..b}|| - 1 / r` (bisection where it leaves the bracket)
/// finds the `mu` with `||u_{..b}|| = r`. Writes `u`, the multipliers and the active rows at it.
/// `None` when a projection fails or no `mu` brings the bound within reach (the caller falls
/// back to Clarabel, which tells an unreachable ball).
fn find_mu_partial(
    p: &QpProblem,
    rows: &Rows,
    c: f64,
    r: f64,
    u: &mut Row,
    lam: &mut [f64; MAX_ROWS],
    active: &mut Active,
) -> Option<f64> {
    let b = p.bounded;
    let mut scaled = Rows {
        n: rows.n,
        count: rows.count,
        a: rows.a,
        b: rows.b,
    };
    let mut at = |mu: f64, u: &mut Row, lam: &mut [f64; MAX_ROWS], active: &mut Active| {
        project_two_block(p, rows, &mut scaled, (c, mu), (u, lam, active))
    };
    // psi(mu) = 1 / ||u_{..b}(mu)|| - 1 / r rises with mu; psi(0) < 0 (the bound is violated).
    let psi = |norm: f64| 1.0 / norm - 1.0 / r;
    let nu0 = dot(&u[..b], &u[..b]).sqrt();
    let (mut lo, mut psi_lo) = (0.0f64, psi(nu0));
    let (mut hi, mut psi_hi) = (f64::INFINITY, f64::NAN);
    // Where psi would cross zero without rows: ||u_{..b}|| = nu0 c / (c + mu).
    let mut mu = c * (nu0 / r - 1.0);
    let mut side = 0i8;
    let mut short = false;
    for _ in 0..200 {
        if !(mu > lo && mu < hi) {
            mu = if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                4.0 * (c + lo) - c
            };
        }
        if mu > 1e16 * c {
            return None;
        }
        let nu = at(mu, u, lam, active)?;
        if (nu - r).abs() <= 1e-13 * r {
            return Some(mu);
        }
        let v = psi(nu);
        if v < 0.0 {
            (lo, psi_lo) = (mu, v);
            // Illinois: halve the weight of an end kept twice in a row.
            if side == -1 && hi.is_finite() {
                psi_hi *= 0.5;
            }
            side = -1;
        } else {
            (hi, psi_hi) = (mu, v);
            if side == 1 {
                psi_lo *= 0.5;
            }
            side = 1;
        }
        if hi.is_finite() && hi - lo <= 1e-15 * (c + hi) {
            return Some(mu);
        }
        // The secant through the bracket's ends; unbracketed, the zero of the line through lo
        // with the rows-free slope, but at least four times `c + lo` once that fell short
        // (rows that hold `u` against the bound move it slowly).
        mu = if hi.is_finite() {
            lo - psi_lo * (hi - lo) / (psi_hi - psi_lo)
        } else {
            let line = lo - psi_lo * r * (c + lo) / (1.0 + psi_lo * r);
            if short {
                line.max(4.0 * (c + lo) - c)
            } else {
                line
            }
        };
        short = !hi.is_finite();
    }
    None
}
