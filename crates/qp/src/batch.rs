use std::sync::Mutex;

use crate::adjoint::{self, QpGradient, Sink};
use crate::error::{LayerError, SettingsError, ThreadPoolError};
use crate::layer::QpLayer;
use crate::problem::QpProblem;
use crate::relax::Relaxation;
use crate::settings::{Backend, QpSettings};
use crate::solution::QpSolution;

/// Solves and differentiates many instances in parallel on a fixed number of threads.
///
/// Instance `k` of a batch goes to thread `k / ceil(B / threads)`, each thread with its own
/// [`QpLayer`]; a layer's result depends only on the instance (its Clarabel solvers are built
/// from the shape alone), so results are identical for any thread count.
///
/// A batch whose estimated work is small (a few hundred fast-path instances, or a handful that
/// need Clarabel) runs every chunk on the calling thread, in order, with the same layers: handing
/// work to the pool costs more than it saves there, and the results are the same bits either way.
pub struct BatchLayer {
    settings: QpSettings,
    layers: Vec<Mutex<QpLayer>>,
    pool: Option<rayon::ThreadPool>,
    /// The estimated work (microseconds) from which a batch is split across the pool.
    min_work_us: f64,
    /// Problems of finished tape operations, refilled in place by the next ones.
    #[cfg_attr(not(feature = "tape"), allow(dead_code))]
    pub(crate) spare_problems: Spares<QpProblem>,
    /// Their solutions, written over by the next ones.
    #[cfg_attr(not(feature = "tape"), allow(dead_code))]
    pub(crate) spare_solutions: Spares<QpSolution>,
}

/// Batches of values kept for reuse (their allocations), each kept whole: at most 64 batches.
#[cfg_attr(not(feature = "tape"), allow(dead_code))]
pub(crate) struct Spares<T>(Mutex<Vec<Vec<T>>>);

impl<T> Default for Spares<T> {
    fn default() -> Self {
        Self(Mutex::default())
    }
}

#[cfg(feature = "tape")]
impl<T> Spares<T> {
    const MOST: usize = 64;

    /// A kept batch of at most `count` values (empty when none is kept).
    pub(crate) fn take(&self, count: usize) -> Vec<T> {
        let mut spares = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let mut batch = spares.pop().unwrap_or_default();
        batch.truncate(count);
        batch
    }

    /// Keeps `values` as one batch, when there is room.
    pub(crate) fn give(&self, values: Vec<T>) {
        let mut spares = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if spares.len() < Self::MOST && values.capacity() > 0 {
            spares.push(values);
        }
    }
}

/// Estimated serial work of one call (microseconds) from which a batch is split across the pool
/// by default ([`Par::threads`]): about what handing a batch to the pool and back costs, so that
/// below it the pool would lose time (the `qp.batch*` bench rows show where the crossing is on a
/// machine).
pub const PARALLEL_MIN_WORK_US: f64 = 200.0;

/// How a [`BatchLayer`] runs its batches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Par {
    /// Every batch on the calling thread.
    Serial,
    /// On `threads` threads, the caller's included; a batch is split across them once its
    /// estimated serial work reaches `min_work_us` microseconds (below, handing it to the pool
    /// costs more than it saves), else it runs on the calling thread. Results never depend on
    /// either.
    Threads {
        /// Threads, the caller's included (at least 1).
        threads: usize,
        /// Estimated work (microseconds) from which a batch is split.
        min_work_us: f64,
    },
}

impl Par {
    /// `threads` threads with the default cut-off, [`PARALLEL_MIN_WORK_US`]; one thread is
    /// [`Par::Serial`].
    pub fn threads(threads: usize) -> Self {
        if threads <= 1 {
            Par::Serial
        } else {
            Par::Threads {
                threads,
                min_work_us: PARALLEL_MIN_WORK_US,
            }
        }
    }
}

/// Estimated time of one fast-path solve (microseconds), for [`PARALLEL_MIN_WORK_US`].
pub(crate) const FAST_SOLVE_US: f64 = 0.6;

/// Estimated time of one Clarabel solve (microseconds), for [`PARALLEL_MIN_WORK_US`].
pub(crate) const CLARABEL_SOLVE_US: f64 = 18.0;

/// Estimated time of one backward pass (microseconds), for [`PARALLEL_MIN_WORK_US`].
pub(crate) const BACKWARD_US: f64 = 0.7;

impl Default for BatchLayer {
    /// A serial layer with the default settings.
    fn default() -> Self {
        Self::serial(QpSettings::default()).expect("the default settings pass their check")
    }
}

impl BatchLayer {
    /// A layer that solves every batch on the calling thread (no pool), once the settings pass
    /// [`QpSettings::check`].
    pub fn serial(settings: QpSettings) -> Result<Self, SettingsError> {
        Ok(Self {
            layers: vec![Mutex::new(QpLayer::new(settings.clone())?)],
            settings,
            pool: None,
            min_work_us: PARALLEL_MIN_WORK_US,
            spare_problems: Spares::default(),
            spare_solutions: Spares::default(),
        })
    }

    /// A batch layer that runs as `par` says, once the settings pass [`QpSettings::check`].
    pub fn new(settings: QpSettings, par: Par) -> Result<Self, LayerError> {
        settings.check()?;
        let (threads, min_work_us) = match par {
            Par::Serial => (1, PARALLEL_MIN_WORK_US),
            Par::Threads {
                threads,
                min_work_us,
            } => (threads.max(1), min_work_us),
        };
        let pool = if threads > 1 {
            // The caller works too: the pool holds the other threads.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .build()
                .map_err(|e| ThreadPoolError {
                    threads,
                    reason: e.to_string(),
                })?;
            Some(pool)
        } else {
            None
        };
        let layers = (0..threads)
            .map(|_| QpLayer::new(settings.clone()).map(Mutex::new))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            settings,
            layers,
            pool,
            min_work_us,
            spare_problems: Spares::default(),
            spare_solutions: Spares::default(),
        })
    }

    /// Runs `run(t)` for every thread index `t`, chunk 0 on the calling thread, and concatenates
    /// the results in thread order; below the layer's cut-off ([`Par::Threads`]) of `work_us()` (estimated only
    /// when there is a pool), every chunk on the calling thread.
    fn split<T: Send>(
        &self,
        work_us: impl FnOnce() -> f64,
        run: impl Fn(usize) -> Vec<T> + Sync,
    ) -> Vec<T> {
        self.split_on(self.pool_for(work_us), run)
    }

    /// [`BatchLayer::split`] on `pool`, or on the calling thread without one.
    fn split_on<T: Send>(
        &self,
        pool: Option<&rayon::ThreadPool>,
        run: impl Fn(usize) -> Vec<T> + Sync,
    ) -> Vec<T> {
        let Some(pool) = pool else {
            return (0..self.threads()).flat_map(run).collect();
        };
        let mut parts: Vec<Vec<T>> = (0..self.threads()).map(|_| Vec::new()).collect();
        let (first, rest) = parts.split_at_mut(1);
        pool.in_place_scope(|scope| {
            for (t, slot) in rest.iter_mut().enumerate() {
                let run = &run;
                scope.spawn(move |_| *slot = run(t + 1));
            }
            first[0] = run(0);
        });
        parts.into_iter().flatten().collect()
    }

    /// The pool to split a call across: there is one, and the call's estimated serial work
    /// `work_us()` (estimated only then) reaches the layer's cut-off.
    fn pool_for(&self, work_us: impl FnOnce() -> f64) -> Option<&rayon::ThreadPool> {
        self.pool.as_ref().filter(|_| work_us() >= self.min_work_us)
    }

    /// Runs `run` on the chunks of `0..len` that [`BatchLayer::solve`] gives each thread (in
    /// parallel from the layer's cut-off of estimated work `work_us`), one result a chunk,
    /// in order.
    #[cfg(feature = "tape")]
    pub(crate) fn for_chunks<T: Send>(
        &self,
        len: usize,
        work_us: f64,
        run: impl Fn(std::ops::Range<usize>) -> T + Sync,
    ) -> Vec<T> {
        let chunk = len.div_ceil(self.threads()).max(1);
        self.split(
            || work_us,
            |t| {
                let start = (t * chunk).min(len);
                let end = ((t + 1) * chunk).min(len);
                vec![run(start..end)]
            },
        )
    }

    /// Number of threads.
    pub fn threads(&self) -> usize {
        self.layers.len()
    }

    /// The settings every thread's layer uses.
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// Solves every instance; with `relax`, an infeasible instance is solved relaxed
    /// ([`QpLayer::solve_or_relax`]).
    pub fn solve(&self, problems: &[QpProblem], relax: Option<&Relaxation>) -> Vec<QpSolution> {
        self.solve_reusing(problems, relax, Vec::new())
    }

    /// [`BatchLayer::solve`] into `solutions`: the solutions of an earlier batch are written
    /// over in place (keeping their allocations), and `solutions` ends with one per problem.
    /// The same results as `solve`, bit for bit.
    pub fn solve_into(
        &self,
        problems: &[QpProblem],
        relax: Option<&Relaxation>,
        solutions: &mut Vec<QpSolution>,
    ) {
        *solutions = self.solve_reusing(problems, relax, std::mem::take(solutions));
    }

    /// [`BatchLayer::solve`], writing into the `spares` (solutions of earlier batches) where
    /// there are enough of them, so that their allocations are reused.
    pub(crate) fn solve_reusing(
        &self,
        problems: &[QpProblem],
        relax: Option<&Relaxation>,
        mut spares: Vec<QpSolution>,
    ) -> Vec<QpSolution> {
        crate::qp_log::note_solve(problems, relax);
        let chunk = problems.len().div_ceil(self.threads()).max(1);
        let work = || -> f64 {
            let fast = |p: &QpProblem| {
                self.settings.backend != Backend::Clarabel && crate::fast::in_scope(p).is_some()
            };
            problems
                .iter()
                .map(|p| {
                    if fast(p) {
                        FAST_SOLVE_US
                    } else {
                        CLARABEL_SOLVE_US
                    }
                })
                .sum()
        };
        // One solution a problem, the spares first: every one is written over in place.
        spares.truncate(problems.len());
        spares.resize_with(problems.len(), || {
            QpSolution::empty(crate::solution::QpStatus::NumericalError, 0, 0)
        });
        // Chunk `t` on thread `t`'s layer, as `split` runs them.
        let solve_chunk = |t: usize, ps: &[QpProblem], sols: &mut [QpSolution]| {
            let mut layer = self.layers[t].lock().unwrap_or_else(|e| e.into_inner());
            for (p, sol) in ps.iter().zip(sols) {
                match relax {
                    Some(r) => layer.solve_or_relax_into(p, r, sol),
                    None => layer.solve_into(p, sol),
                }
            }
        };
        let Some(pool) = self.pool_for(work) else {
            for (t, (ps, sols)) in problems
                .chunks(chunk)
                .zip(spares.chunks_mut(chunk))
                .enumerate()
            {
                solve_chunk(t, ps, sols);
            }
            return spares;
        };
        // In parallel: each thread solves into its own chunk of the spares, joined in order.
        let mut parts: Vec<Mutex<Vec<QpSolution>>> = Vec::with_capacity(self.threads());
        for _ in 0..self.threads() {
            let rest = spares.split_off(chunk.min(spares.len()));
            parts.push(Mutex::new(std::mem::replace(&mut spares, rest)));
        }
        self.split_on(Some(pool), |t| {
            let start = (t * chunk).min(problems.len());
            let end = ((t + 1) * chunk).min(problems.len());
            let mut sols = std::mem::take(&mut *parts[t].lock().unwrap_or_else(|e| e.into_inner()));
            solve_chunk(t, &problems[start..end], &mut sols);
            sols
        })
    }

    /// [`BatchLayer::backward`] for a batch of one shape (every problem `n` variables and `m` rows
    /// of `G`), written into the flat arrays of `out` instead of one [`QpGradient`] an instance;
    /// `grads_u` holds instance `k`'s `dL/du*` at `k n .. (k + 1) n`. The same numbers, bit for
    /// bit; `dL/dQ` is `d_u u^T` with `d_u` the gradient of `q` (see [`QpGradient`]).
    ///
    /// # Panics
    /// When the lengths do not fit the batch: a problem of another shape, a slice of `out` or
    /// `grads_u` of the wrong length, or `lower`/`upper`/`norm_bound` given or missing against
    /// the problems' box and norm bound.
    #[track_caller]
    pub fn backward_into(
        &self,
        problems: &[QpProblem],
        solutions: &[QpSolution],
        grads_u: &[f64],
        out: BatchGradients<'_>,
    ) {
        let len = problems.len();
        let (n, m) = problems.first().map_or((0, 0), |p| (p.n(), p.m()));
        let boxed = problems.first().is_some_and(|p| p.bounds.is_some());
        let normed = problems.first().is_some_and(|p| p.norm_bound.is_some());
        assert!(
            solutions.len() == len
                && grads_u.len() == len * n
                && problems.iter().all(|p| p.n() == n
                    && p.m() == m
                    && p.bounds.is_some() == boxed
                    && p.norm_bound.is_some() == normed),
            "backward_into: {len} problems of {n} variables and {m} rows, {} solutions and {} \
             entries of grad_u, or problems of different shapes",
            solutions.len(),
            grads_u.len(),
        );
        let mut out = out;
        out.check_and_zero(len, n, m, boxed, normed);
        let tol = self.settings.active_tol;
        let chunk = len.div_ceil(self.threads()).max(1);
        let mut parts = Vec::with_capacity(self.threads());
        let mut rest = Some(out);
        for _ in 0..self.threads() {
            let (head, tail) = rest.take().expect("one part a thread").split(chunk, n, m);
            parts.push(Mutex::new(Some(head)));
            rest = Some(tail);
        }
        self.split(
            || BACKWARD_US * len as f64,
            |t| {
                let Some(mut part) = parts[t].lock().unwrap_or_else(|e| e.into_inner()).take()
                else {
                    return Vec::<()>::new();
                };
                let start = (t * chunk).min(len);
                let end = ((t + 1) * chunk).min(len);
                for (i, k) in (start..end).enumerate() {
                    let sink = Sink {
                        q: &mut part.q[i * n..(i + 1) * n],
                        g: faer::MatMut::from_row_major_slice_mut(
                            &mut part.G[i * m * n..(i + 1) * m * n],
                            m,
                            n,
                        ),
                        h: &mut part.h[i * m..(i + 1) * m],
                        lower: part
                            .lower
                            .as_deref_mut()
                            .map(|l| &mut l[i * n..(i + 1) * n]),
                        upper: part
                            .upper
                            .as_deref_mut()
                            .map(|u| &mut u[i * n..(i + 1) * n]),
                        norm_bound: part.norm_bound.as_deref_mut().map(|r| &mut r[i]),
                    };
                    adjoint::backward_into(
                        &problems[k],
                        &solutions[k],
                        &grads_u[k * n..(k + 1) * n],
                        tol,
                        sink,
                    );
                }
                Vec::new()
            },
        );
    }

    /// The gradient of every instance given its `dL/du*` (one `Vec` per instance).
    ///
    /// # Panics
    /// When the three slices differ in length or a `grad_u` has the wrong length.
    #[track_caller]
    pub fn backward(
        &self,
        problems: &[QpProblem],
        solutions: &[QpSolution],
        grads_u: &[Vec<f64>],
    ) -> Vec<QpGradient> {
        assert!(
            problems.len() == solutions.len() && problems.len() == grads_u.len(),
            "backward: {} problems, {} solutions, {} gradients",
            problems.len(),
            solutions.len(),
            grads_u.len()
        );
        let tol = self.settings.active_tol;
        let chunk = problems.len().div_ceil(self.threads()).max(1);
        let run = |t: usize| -> Vec<QpGradient> {
            let start = (t * chunk).min(problems.len());
            let end = ((t + 1) * chunk).min(problems.len());
            (start..end)
                .map(|k| {
                    assert_eq!(
                        grads_u[k].len(),
                        problems[k].n(),
                        "backward: grad_u[{k}] has the wrong length"
                    );
                    adjoint::backward(&problems[k], &solutions[k], &grads_u[k], tol)
                })
                .collect()
        };
        self.split(|| BACKWARD_US * problems.len() as f64, run)
    }
}

/// Where [`BatchLayer::backward_into`] writes the gradients of a batch of `B` problems with `n`
/// variables and `m` rows of `G`: instance after instance, each instance's part contiguous.
/// Every slice is overwritten whole (an instance without a solution gets zeros).
#[allow(non_snake_case)]
pub struct BatchGradients<'a> {
    /// `dL/dq`, `B n`.
    pub q: &'a mut [f64],
    /// `dL/dG`, `B m n`: instance `k`'s `m x n` matrix row-major from `k m n`.
    pub G: &'a mut [f64],
    /// `dL/dh`, `B m`.
    pub h: &'a mut [f64],
    /// `dL/dlower`, `B n`: given exactly when the problems have a box.
    pub lower: Option<&'a mut [f64]>,
    /// `dL/dupper`, `B n`: given exactly when the problems have a box.
    pub upper: Option<&'a mut [f64]>,
    /// `dL/dnorm_bound`, `B`: given exactly when the problems have a norm bound.
    pub norm_bound: Option<&'a mut [f64]>,
}

impl<'a> BatchGradients<'a> {
    /// Asserts the lengths for `len` instances, and zeros every slice.
    #[track_caller]
    fn check_and_zero(&mut self, len: usize, n: usize, m: usize, boxed: bool, normed: bool) {
        let sized = |s: Option<&[f64]>, want: Option<usize>| match (s, want) {
            (Some(s), Some(w)) => s.len() == w,
            (None, None) => true,
            _ => false,
        };
        let side = |b: bool| b.then_some(len * n);
        assert!(
            self.q.len() == len * n
                && self.G.len() == len * m * n
                && self.h.len() == len * m
                && sized(self.lower.as_deref(), side(boxed))
                && sized(self.upper.as_deref(), side(boxed))
                && sized(self.norm_bound.as_deref(), normed.then_some(len)),
            "backward_into: the gradient slices do not fit {len} problems of {n} variables and \
             {m} rows (box: {boxed}, norm bound: {normed})"
        );
        for s in [Some(&mut *self.q), Some(&mut *self.G), Some(&mut *self.h)]
            .into_iter()
            .chain([
                self.lower.as_deref_mut(),
                self.upper.as_deref_mut(),
                self.norm_bound.as_deref_mut(),
            ])
            .flatten()
        {
            s.fill(0.0);
        }
    }

    /// The first `count` instances' parts, and the rest.
    fn split(self, count: usize, n: usize, m: usize) -> (Self, Self) {
        let count = count.min(self.q.len() / n.max(1));
        let (q, q_rest) = self.q.split_at_mut(count * n);
        let (g, g_rest) = self.G.split_at_mut(count * m * n);
        let (h, h_rest) = self.h.split_at_mut(count * m);
        let halves = |s: Option<&'a mut [f64]>, at: usize| match s {
            Some(s) => {
                let (a, b) = s.split_at_mut(at);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        let (lower, lower_rest) = halves(self.lower, count * n);
        let (upper, upper_rest) = halves(self.upper, count * n);
        let (norm_bound, norm_rest) = halves(self.norm_bound, count);
        (
            Self {
                q,
                G: g,
                h,
                lower,
                upper,
                norm_bound,
            },
            Self {
                q: q_rest,
                G: g_rest,
                h: h_rest,
                lower: lower_rest,
                upper: upper_rest,
                norm_bound: norm_rest,
            },
        )
    }
}
