use std::sync::Mutex;

use crate::adjoint::{self, QpGradient};
use crate::error::ThreadPoolError;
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

/// Estimated serial work of one call (microseconds) from which a batch is split across the pool:
/// about what handing a batch to the pool and back costs, so that below it the pool would lose
/// time (the `qp.batch*` bench rows show where the crossing is on a machine).
pub(crate) const PARALLEL_MIN_WORK_US: f64 = 200.0;

/// Estimated time of one fast-path solve (microseconds), for [`PARALLEL_MIN_WORK_US`].
pub(crate) const FAST_SOLVE_US: f64 = 0.6;

/// Estimated time of one Clarabel solve (microseconds), for [`PARALLEL_MIN_WORK_US`].
pub(crate) const CLARABEL_SOLVE_US: f64 = 18.0;

/// Estimated time of one backward pass (microseconds), for [`PARALLEL_MIN_WORK_US`].
pub(crate) const BACKWARD_US: f64 = 0.7;

impl BatchLayer {
    /// A layer that solves every batch on the calling thread (no pool, so it cannot fail).
    pub fn serial(settings: QpSettings) -> Self {
        Self {
            layers: vec![Mutex::new(QpLayer::new(settings.clone()))],
            settings,
            pool: None,
            spare_problems: Spares::default(),
            spare_solutions: Spares::default(),
        }
    }

    /// A batch layer on `threads` threads (`1` runs on the caller's thread).
    pub fn new(settings: QpSettings, threads: usize) -> Result<Self, ThreadPoolError> {
        let threads = threads.max(1);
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
            .map(|_| Mutex::new(QpLayer::new(settings.clone())))
            .collect();
        Ok(Self {
            settings,
            layers,
            pool,
            spare_problems: Spares::default(),
            spare_solutions: Spares::default(),
        })
    }

    /// Runs `run(t)` for every thread index `t`, chunk 0 on the calling thread, and concatenates
    /// the results in thread order; below [`PARALLEL_MIN_WORK_US`] of `work_us()` (estimated only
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
    /// `work_us()` (estimated only then) reaches [`PARALLEL_MIN_WORK_US`].
    fn pool_for(&self, work_us: impl FnOnce() -> f64) -> Option<&rayon::ThreadPool> {
        self.pool
            .as_ref()
            .filter(|_| work_us() >= PARALLEL_MIN_WORK_US)
    }

    /// Runs `run` on the chunks of `0..len` that [`BatchLayer::solve`] gives each thread (in
    /// parallel from [`PARALLEL_MIN_WORK_US`] of estimated work `work_us`), one result a chunk,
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

    /// [`BatchLayer::solve`], writing into the `spares` (solutions of earlier batches) where
    /// there are enough of them, so that their allocations are reused.
    pub(crate) fn solve_reusing(
        &self,
        problems: &[QpProblem],
        relax: Option<&Relaxation>,
        mut spares: Vec<QpSolution>,
    ) -> Vec<QpSolution> {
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
