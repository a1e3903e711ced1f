#![doc = include_str!("../README.md")]
//!
//! The compiled core of the Python package `amcbf_qp` (`amcbf_qp._core`). The package's Python
//! side (`python/amcbf_qp/__init__.py`) checks and broadcasts the arguments and hands this module
//! flat, C-ordered float64 buffers of a batch of `b` instances with `n` variables and `m` rows of
//! `G`; this module builds the [`QpProblem`]s, solves and differentiates them on a
//! [`BatchLayer`] with the GIL released, and returns flat buffers again.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use amcbf_qp::{Backend, BatchLayer, QpProblem, QpSettings, QpSolution, RelaxRows, Relaxation};
use faer::Mat;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

create_exception!(
    _core,
    QpError,
    PyException,
    "An instance has no solution to differentiate (infeasible without a relaxation, or the solver failed)."
);

/// One batch of instances as flat, C-ordered buffers (checked for length by [`Batch::read`]).
struct Batch<'a> {
    b: usize,
    n: usize,
    m: usize,
    q_mat: &'a [f64],
    q: &'a [f64],
    g: &'a [f64],
    h: &'a [f64],
    lower: Option<&'a [f64]>,
    upper: Option<&'a [f64]>,
    norm_bound: Option<&'a [f64]>,
}

fn slice<'a>(name: &str, a: &'a PyReadonlyArray1<'_, f64>, len: usize) -> PyResult<&'a [f64]> {
    let s = a
        .as_slice()
        .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))?;
    if s.len() != len {
        return Err(PyValueError::new_err(format!(
            "{name} has {} values, expected {len}",
            s.len()
        )));
    }
    Ok(s)
}

impl<'a> Batch<'a> {
    #[allow(clippy::too_many_arguments, non_snake_case)]
    fn read(
        dims: (usize, usize, usize),
        Q: &'a PyReadonlyArray1<'_, f64>,
        q: &'a PyReadonlyArray1<'_, f64>,
        G: &'a PyReadonlyArray1<'_, f64>,
        h: &'a PyReadonlyArray1<'_, f64>,
        lower: &'a Option<PyReadonlyArray1<'_, f64>>,
        upper: &'a Option<PyReadonlyArray1<'_, f64>>,
        norm_bound: &'a Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let (b, n, m) = dims;
        let opt = |name: &str, a: &'a Option<PyReadonlyArray1<'_, f64>>, len: usize| {
            a.as_ref().map(|a| slice(name, a, len)).transpose()
        };
        Ok(Self {
            b,
            n,
            m,
            q_mat: slice("Q", Q, b * n * n)?,
            q: slice("q", q, b * n)?,
            g: slice("G", G, b * m * n)?,
            h: slice("h", h, b * m)?,
            lower: opt("lower", lower, b * n)?,
            upper: opt("upper", upper, b * n)?,
            norm_bound: opt("norm_bound", norm_bound, b)?,
        })
    }

    /// The instances, each validated by [`QpProblem::from_parts`]; an error names the instance
    /// when there is more than one.
    fn problems(&self) -> PyResult<Vec<QpProblem>> {
        let (n, m) = (self.n, self.m);
        (0..self.b)
            .map(|k| {
                let part = |v: &[f64], len: usize| v[k * len..(k + 1) * len].to_vec();
                let qm = &self.q_mat[k * n * n..(k + 1) * n * n];
                let gm = &self.g[k * m * n..(k + 1) * m * n];
                QpProblem::from_parts(
                    Mat::from_fn(n, n, |i, j| qm[i * n + j]),
                    part(self.q, n),
                    Mat::from_fn(m, n, |i, j| gm[i * n + j]),
                    part(self.h, m),
                    self.lower.map(|v| part(v, n)),
                    self.upper.map(|v| part(v, n)),
                    self.norm_bound.map(|v| v[k]),
                )
                .map_err(|e| {
                    PyValueError::new_err(if self.b > 1 {
                        format!("instance {k}: {e}")
                    } else {
                        e.to_string()
                    })
                })
            })
            .collect()
    }
}

/// One [`BatchLayer`] per (backend, threads), built on first use and kept: its Clarabel
/// workspaces and thread pool are set up once, not per call.
fn layer(backend: &str, threads: usize) -> PyResult<Arc<BatchLayer>> {
    type Layers = HashMap<(String, usize), Arc<BatchLayer>>;
    static LAYERS: OnceLock<Mutex<Layers>> = OnceLock::new();
    let key = (backend.to_owned(), threads);
    let backend = match backend {
        "auto" => Backend::Auto,
        "clarabel" => Backend::Clarabel,
        "fast" => Backend::Fast,
        other => {
            return Err(PyValueError::new_err(format!(
                "backend must be 'auto', 'clarabel' or 'fast', got '{other}'"
            )))
        }
    };
    if threads == 0 {
        return Err(PyValueError::new_err("threads must be at least 1, got 0"));
    }
    let mut layers = LAYERS
        .get_or_init(Mutex::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(l) = layers.get(&key) {
        return Ok(l.clone());
    }
    let settings = QpSettings {
        backend,
        ..QpSettings::default()
    };
    let l = Arc::new(
        BatchLayer::new(settings, threads).map_err(|e| PyValueError::new_err(e.to_string()))?,
    );
    layers.insert(key, l.clone());
    Ok(l)
}

/// The relaxation asked for: `None`, or the penalties and (optionally) the rows of `G` that may
/// be relaxed.
fn relaxation(
    relax: Option<(f64, f64, Option<Vec<usize>>)>,
    m: usize,
) -> PyResult<Option<Relaxation>> {
    let Some((linear, quadratic, rows)) = relax else {
        return Ok(None);
    };
    let rows = match rows {
        None => RelaxRows::All,
        Some(rows) => {
            if let Some(r) = rows.iter().find(|&&r| r >= m) {
                return Err(PyValueError::new_err(format!(
                    "relax rows: row {r} does not exist (G has {m} rows)"
                )));
            }
            RelaxRows::Only(rows)
        }
    };
    Relaxation::new(rows, linear, quadratic)
        .map(Some)
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// A solution's status as the package reports it: the crate's word, or `relaxed` for a point of
/// the relaxed problem.
fn status(sol: &QpSolution) -> &'static str {
    if sol.is_relaxed() {
        "relaxed"
    } else {
        sol.status.as_str()
    }
}

/// The minimisers, flat (`NaN` where an instance has no solution), and the statuses.
fn minimisers(solutions: &[QpSolution], n: usize) -> (Vec<f64>, Vec<&'static str>) {
    let mut u = Vec::with_capacity(solutions.len() * n);
    for s in solutions {
        if s.status.has_solution() {
            u.extend_from_slice(&s.u);
        } else {
            u.extend(std::iter::repeat_n(f64::NAN, n));
        }
    }
    (u, solutions.iter().map(status).collect())
}

/// What a call returns: `u` (flat), the statuses, and its own third part.
type Solved<'py, T> = (Bound<'py, PyArray1<f64>>, Vec<&'static str>, T);

/// Solves a batch: returns `u` (flat, `b * n`; `NaN` for an instance without a solution) and
/// one status per instance.
#[pyfunction]
#[pyo3(signature = (dims, Q, q, G, h, lower, upper, norm_bound, relax, backend, threads))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn solve<'py>(
    py: Python<'py>,
    dims: (usize, usize, usize),
    Q: PyReadonlyArray1<'py, f64>,
    q: PyReadonlyArray1<'py, f64>,
    G: PyReadonlyArray1<'py, f64>,
    h: PyReadonlyArray1<'py, f64>,
    lower: Option<PyReadonlyArray1<'py, f64>>,
    upper: Option<PyReadonlyArray1<'py, f64>>,
    norm_bound: Option<PyReadonlyArray1<'py, f64>>,
    relax: Option<(f64, f64, Option<Vec<usize>>)>,
    backend: &str,
    threads: usize,
) -> PyResult<Solved<'py, ()>> {
    let batch = Batch::read(dims, &Q, &q, &G, &h, &lower, &upper, &norm_bound)?;
    let problems = batch.problems()?;
    let relax = relaxation(relax, batch.m)?;
    let layer = layer(backend, threads)?;
    let solutions = py.detach(|| layer.solve(&problems, relax.as_ref()));
    let (u, statuses) = minimisers(&solutions, batch.n);
    Ok((PyArray1::from_vec(py, u), statuses, ()))
}

/// Solves a batch and differentiates `sum_k grad_u[k]^T u*_k`: returns `u`, the statuses and a
/// dict of flat gradients with the keys of the `qp_json` example (`Q` treating every entry as
/// independent, `Q_sym` for a symmetric parametrisation, `q`, `G`, `h`, and `lower`, `upper`,
/// `norm_bound` where the problem has them). An instance without a solution has a zero gradient.
#[pyfunction]
#[pyo3(signature = (dims, Q, q, G, h, lower, upper, norm_bound, grad_u, relax, backend, threads))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn vjp<'py>(
    py: Python<'py>,
    dims: (usize, usize, usize),
    Q: PyReadonlyArray1<'py, f64>,
    q: PyReadonlyArray1<'py, f64>,
    G: PyReadonlyArray1<'py, f64>,
    h: PyReadonlyArray1<'py, f64>,
    lower: Option<PyReadonlyArray1<'py, f64>>,
    upper: Option<PyReadonlyArray1<'py, f64>>,
    norm_bound: Option<PyReadonlyArray1<'py, f64>>,
    grad_u: PyReadonlyArray1<'py, f64>,
    relax: Option<(f64, f64, Option<Vec<usize>>)>,
    backend: &str,
    threads: usize,
) -> PyResult<Solved<'py, Bound<'py, PyDict>>> {
    let batch = Batch::read(dims, &Q, &q, &G, &h, &lower, &upper, &norm_bound)?;
    let (b, n, m) = (batch.b, batch.n, batch.m);
    let grad_u = slice("grad_u", &grad_u, b * n)?;
    let grads_u: Vec<Vec<f64>> = grad_u.chunks(n).map(<[f64]>::to_vec).collect();
    let problems = batch.problems()?;
    let relax = relaxation(relax, m)?;
    let layer = layer(backend, threads)?;
    let (solutions, grads) = py.detach(|| {
        let solutions = layer.solve(&problems, relax.as_ref());
        let grads = layer.backward(&problems, &solutions, &grads_u);
        (solutions, grads)
    });
    let (u, statuses) = minimisers(&solutions, n);
    let flat = |m: &Mat<f64>, out: &mut Vec<f64>| {
        for i in 0..m.nrows() {
            for j in 0..m.ncols() {
                out.push(m[(i, j)]);
            }
        }
    };
    let (mut dq_mat, mut dq_sym, mut dg) = (
        Vec::with_capacity(b * n * n),
        Vec::with_capacity(b * n * n),
        Vec::with_capacity(b * m * n),
    );
    let (mut dq, mut dh) = (Vec::with_capacity(b * n), Vec::with_capacity(b * m));
    let (mut dlower, mut dupper, mut dnorm) = (Vec::new(), Vec::new(), Vec::new());
    for g in &grads {
        flat(&g.Q, &mut dq_mat);
        flat(&g.Q_sym, &mut dq_sym);
        flat(&g.G, &mut dg);
        dq.extend_from_slice(&g.q);
        dh.extend_from_slice(&g.h);
        if let (Some(l), Some(u)) = (&g.lower, &g.upper) {
            dlower.extend_from_slice(l);
            dupper.extend_from_slice(u);
        }
        if let Some(r) = g.norm_bound {
            dnorm.push(r);
        }
    }
    let out = PyDict::new(py);
    out.set_item("Q", PyArray1::from_vec(py, dq_mat))?;
    out.set_item("Q_sym", PyArray1::from_vec(py, dq_sym))?;
    out.set_item("q", PyArray1::from_vec(py, dq))?;
    out.set_item("G", PyArray1::from_vec(py, dg))?;
    out.set_item("h", PyArray1::from_vec(py, dh))?;
    let has_box = batch.lower.is_some();
    out.set_item("lower", has_box.then(|| PyArray1::from_vec(py, dlower)))?;
    out.set_item("upper", has_box.then(|| PyArray1::from_vec(py, dupper)))?;
    out.set_item(
        "norm_bound",
        batch
            .norm_bound
            .is_some()
            .then(|| PyArray1::from_vec(py, dnorm)),
    )?;
    Ok((PyArray1::from_vec(py, u), statuses, out))
}

/// The module `amcbf_qp._core`.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(solve, m)?)?;
    m.add_function(wrap_pyfunction!(vjp, m)?)?;
    m.add("QpError", m.py().get_type::<QpError>())?;
    Ok(())
}
