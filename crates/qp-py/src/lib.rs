#![doc = include_str!("../README.md")]
//!
//! The compiled core of the Python package `amcbf_qp` (`amcbf_qp._core`). It takes float64
//! numpy arrays (the package's Python side converts anything else first), checks their shapes,
//! builds the [`QpProblem`]s of one instance or a batch (an argument with a leading batch
//! dimension has one part per instance, one without it is shared), solves and differentiates
//! them on a [`BatchLayer`] with the GIL released, and returns numpy arrays.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use amcbf_qp::{Backend, BatchLayer, QpProblem, QpSettings, QpSolution, RelaxRows, Relaxation};
use faer::Mat;
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{PyArray, PyReadonlyArrayDyn, PyUntypedArrayMethods};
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

/// One argument: its values in C order and, when it has a leading batch dimension, its size.
struct Part {
    values: Vec<f64>,
    batch: Option<usize>,
    /// Values of one instance.
    len: usize,
}

impl Part {
    /// Instance `k`'s values (the shared ones when the part has no batch dimension).
    fn of(&self, k: usize) -> &[f64] {
        let k = if self.batch.is_some() { k } else { 0 };
        &self.values[k * self.len..(k + 1) * self.len]
    }
}

fn dims(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_owned(),
        [a] => format!("({a},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Reads `a` as a part of one instance's shape `want`, or of `(batch,) + want`.
fn part(
    name: &str,
    a: &PyReadonlyArrayDyn<'_, f64>,
    want: &[usize],
    n: usize,
    m: usize,
) -> PyResult<Part> {
    let shape = a.shape();
    let batch = if shape == want {
        None
    } else if shape.len() == want.len() + 1 && &shape[1..] == want {
        Some(shape[0])
    } else {
        let each: Vec<String> = want.iter().map(usize::to_string).collect();
        let batched = format!("(batch, {})", each.join(", ")).replace(", )", ",)");
        return Err(PyValueError::new_err(format!(
            "{name} has shape {}, expected {} or {batched} (n = {n} from q, m = {m} from G)",
            dims(shape),
            dims(want)
        )));
    };
    Ok(Part {
        values: a.as_array().iter().copied().collect(),
        batch,
        len: want.iter().product(),
    })
}

/// The arguments of one call, checked: `b` instances (1 without a batch dimension) of `n`
/// variables and `m` rows of `G`.
struct Batch {
    batched: bool,
    b: usize,
    n: usize,
    m: usize,
    parts: Vec<(&'static str, Option<Part>)>,
}

type Array<'py> = PyReadonlyArrayDyn<'py, f64>;

/// The parts of a call, in the order the Python functions take them.
const PARTS: [&str; 8] = ["Q", "q", "G", "h", "lower", "upper", "norm_bound", "grad_u"];

impl Batch {
    #[allow(non_snake_case)]
    /// Reads the arguments, in the order of [`PARTS`].
    fn read(args: [Option<&Array<'_>>; 8]) -> PyResult<Self> {
        let [q_mat, q, g, ..] = args;
        let (Some(_), Some(q)) = (q_mat, q) else {
            return Err(PyValueError::new_err("Q and q are required"));
        };
        let qs = q.shape();
        if !(1..=2).contains(&qs.len()) || qs[qs.len() - 1] == 0 {
            return Err(PyValueError::new_err(format!(
                "q must have shape (n,) or (batch, n) with n >= 1, got {}",
                dims(qs)
            )));
        }
        let n = qs[qs.len() - 1];
        let m = match g {
            Some(g) if (2..=3).contains(&g.ndim()) => g.shape()[g.ndim() - 2],
            Some(g) => {
                return Err(PyValueError::new_err(format!(
                    "G must have shape (m, n) or (batch, m, n), got {}",
                    dims(g.shape())
                )))
            }
            None => 0,
        };
        let mut parts = Vec::with_capacity(8);
        for (name, a) in PARTS.into_iter().zip(args) {
            let want: &[usize] = match name {
                "Q" => &[n, n],
                "G" => &[m, n],
                "h" => &[m],
                "norm_bound" => &[],
                _ => &[n],
            };
            parts.push((name, a.map(|a| part(name, a, want, n, m)).transpose()?));
        }
        let sizes: Vec<(&str, usize)> = parts
            .iter()
            .filter_map(|(name, p)| Some((*name, p.as_ref()?.batch?)))
            .collect();
        if sizes.iter().any(|&(_, s)| s != sizes[0].1) {
            let list: Vec<String> = sizes.iter().map(|(k, s)| format!("{k} has {s}")).collect();
            return Err(PyValueError::new_err(format!(
                "batch sizes differ: {}",
                list.join(", ")
            )));
        }
        Ok(Self {
            batched: !sizes.is_empty(),
            b: sizes.first().map_or(1, |s| s.1),
            n,
            m,
            parts,
        })
    }

    fn get(&self, name: &str) -> Option<&Part> {
        self.parts
            .iter()
            .find(|(k, _)| *k == name)
            .and_then(|(_, p)| p.as_ref())
    }

    /// The instances, each validated by [`QpProblem::from_parts`]; an error names the instance
    /// in a batch.
    fn problems(&self) -> PyResult<Vec<QpProblem>> {
        let (n, m) = (self.n, self.m);
        let (q_mat, q) = (
            self.get("Q").expect("checked"),
            self.get("q").expect("checked"),
        );
        let (g, h) = (self.get("G"), self.get("h"));
        let (lower, upper, norm) = (self.get("lower"), self.get("upper"), self.get("norm_bound"));
        let named = |k: usize, e: amcbf_qp::ProblemError| {
            PyValueError::new_err(if self.batched {
                format!("instance {k}: {e}")
            } else {
                e.to_string()
            })
        };
        let shared = [Some(q_mat), lower, upper, norm]
            .iter()
            .all(|p| p.is_none_or(|p| p.batch.is_none()));
        if shared && self.b > 1 {
            // Q, the box and the norm bound are the same for every instance: check them (and
            // factor Q) once, then give each instance its own linear part.
            let first = self.problem(0).map_err(|e| named(0, e))?;
            let mut problems = vec![first; self.b];
            for (k, p) in problems.iter_mut().enumerate().skip(1) {
                let gk = g.map_or(&[][..], |g| g.of(k));
                let h = h.map_or(&[][..], |h| h.of(k));
                p.set_linear(q.of(k), &Mat::from_fn(m, n, |i, j| gk[i * n + j]), h)
                    .map_err(|e| named(k, e))?;
            }
            return Ok(problems);
        }
        (0..self.b)
            .map(|k| self.problem(k).map_err(|e| named(k, e)))
            .collect()
    }

    /// Instance `k`, validated by [`QpProblem::from_parts`].
    fn problem(&self, k: usize) -> Result<QpProblem, amcbf_qp::ProblemError> {
        let (n, m) = (self.n, self.m);
        let (q_mat, q) = (
            self.get("Q").expect("checked"),
            self.get("q").expect("checked"),
        );
        let (g, h) = (self.get("G"), self.get("h"));
        let (lower, upper, norm) = (self.get("lower"), self.get("upper"), self.get("norm_bound"));
        let qk = q_mat.of(k);
        let gk = g.map_or(&[][..], |g| g.of(k));
        QpProblem::from_parts(
            Mat::from_fn(n, n, |i, j| qk[i * n + j]),
            q.of(k).to_vec(),
            Mat::from_fn(m, n, |i, j| gk[i * n + j]),
            h.map_or(Vec::new(), |h| h.of(k).to_vec()),
            lower.map(|p| p.of(k).to_vec()),
            upper.map(|p| p.of(k).to_vec()),
            norm.map(|p| p.of(k)[0]),
        )
    }

    /// `values` (`b` instances of `shape` each) as one numpy array, with the batch dimension
    /// when the call had one.
    fn array<'py>(&self, py: Python<'py>, values: Vec<f64>, shape: &[usize]) -> Bound<'py, PyAny> {
        let full = if self.batched {
            [&[self.b][..], shape].concat()
        } else {
            shape.to_vec()
        };
        let a =
            ArrayD::from_shape_vec(IxDyn(&full), values).expect("lengths match by construction");
        PyArray::from_owned_array(py, a).into_any()
    }

    /// The statuses: one word, or a list in a batch.
    fn statuses<'py>(
        &self,
        py: Python<'py>,
        solutions: &[QpSolution],
    ) -> PyResult<Bound<'py, PyAny>> {
        let words: Vec<&str> = solutions.iter().map(status).collect();
        if self.batched {
            Ok(words.into_pyobject(py)?.into_any())
        } else {
            Ok(words[0].into_pyobject(py)?.into_any())
        }
    }
}

/// One [`BatchLayer`] per (backend, threads), built on first use and kept: its Clarabel
/// workspaces and thread pool are set up once, not per call.
fn layer(backend: &str, threads: usize) -> PyResult<Arc<BatchLayer>> {
    type Layers = HashMap<(String, usize), Arc<BatchLayer>>;
    static LAYERS: OnceLock<Mutex<Layers>> = OnceLock::new();
    let mut layers = LAYERS
        .get_or_init(Mutex::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(l) = layers.get(&(backend.to_owned(), threads)) {
        return Ok(l.clone());
    }
    let kind = match backend {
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
    let settings = QpSettings {
        backend: kind,
        ..QpSettings::default()
    };
    let l = Arc::new(
        BatchLayer::new(settings, threads).map_err(|e| PyValueError::new_err(e.to_string()))?,
    );
    layers.insert((backend.to_owned(), threads), l.clone());
    Ok(l)
}

/// The relaxation asked for: `None`, or the penalties and (optionally) the rows of `G` that may
/// be relaxed.
type RelaxArg = Option<(f64, f64, Option<Vec<usize>>)>;

fn relaxation(relax: RelaxArg, m: usize) -> PyResult<Option<Relaxation>> {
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

/// The minimisers, flat (`NaN` where an instance has no solution).
fn minimisers(solutions: &[QpSolution], n: usize) -> Vec<f64> {
    let mut u = Vec::with_capacity(solutions.len() * n);
    for s in solutions {
        if s.status.has_solution() {
            u.extend_from_slice(&s.u);
        } else {
            u.extend(std::iter::repeat_n(f64::NAN, n));
        }
    }
    u
}

/// Solves one instance or a batch: returns `(u, status)`, `u` `NaN` for an instance without a
/// solution.
#[pyfunction]
#[pyo3(signature = (Q, q, G, h, lower, upper, norm_bound, relax, backend, threads))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn solve<'py>(
    py: Python<'py>,
    Q: Option<Array<'py>>,
    q: Option<Array<'py>>,
    G: Option<Array<'py>>,
    h: Option<Array<'py>>,
    lower: Option<Array<'py>>,
    upper: Option<Array<'py>>,
    norm_bound: Option<Array<'py>>,
    relax: RelaxArg,
    backend: &str,
    threads: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let batch = Batch::read([
        Q.as_ref(),
        q.as_ref(),
        G.as_ref(),
        h.as_ref(),
        lower.as_ref(),
        upper.as_ref(),
        norm_bound.as_ref(),
        None,
    ])?;
    let problems = batch.problems()?;
    let relax = relaxation(relax, batch.m)?;
    let layer = layer(backend, threads)?;
    let solutions = py.detach(|| layer.solve(&problems, relax.as_ref()));
    let u = batch.array(py, minimisers(&solutions, batch.n), &[batch.n]);
    Ok((u, batch.statuses(py, &solutions)?))
}

/// Solves one instance or a batch and differentiates `sum_k grad_u[k]^T u*_k`: returns a dict
/// of gradients with the keys of the `qp_json` example (`Q` treating every entry as
/// independent, `Q_sym` for a symmetric parametrisation, `q`, `G`, `h`, and `lower`, `upper`,
/// `norm_bound`, `None` where the problem has no such part), plus `u` and `status`. An instance
/// without a solution has a zero gradient.
#[pyfunction]
#[pyo3(signature = (Q, q, G, h, lower, upper, norm_bound, grad_u, relax, backend, threads))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn vjp<'py>(
    py: Python<'py>,
    Q: Option<Array<'py>>,
    q: Option<Array<'py>>,
    G: Option<Array<'py>>,
    h: Option<Array<'py>>,
    lower: Option<Array<'py>>,
    upper: Option<Array<'py>>,
    norm_bound: Option<Array<'py>>,
    grad_u: Array<'py>,
    relax: RelaxArg,
    backend: &str,
    threads: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let batch = Batch::read([
        Q.as_ref(),
        q.as_ref(),
        G.as_ref(),
        h.as_ref(),
        lower.as_ref(),
        upper.as_ref(),
        norm_bound.as_ref(),
        Some(&grad_u),
    ])?;
    let (b, n, m) = (batch.b, batch.n, batch.m);
    let g_u = batch.get("grad_u").expect("given");
    if let Some(i) = g_u.values.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "grad_u holds a non-finite value {} at flat index {i}",
            g_u.values[i]
        )));
    }
    let grads_u: Vec<Vec<f64>> = (0..b).map(|k| g_u.of(k).to_vec()).collect();
    let problems = batch.problems()?;
    let relax = relaxation(relax, m)?;
    let layer = layer(backend, threads)?;
    let (solutions, grads) = py.detach(|| {
        let solutions = layer.solve(&problems, relax.as_ref());
        let grads = layer.backward(&problems, &solutions, &grads_u);
        (solutions, grads)
    });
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
    out.set_item("Q", batch.array(py, dq_mat, &[n, n]))?;
    out.set_item("Q_sym", batch.array(py, dq_sym, &[n, n]))?;
    out.set_item("q", batch.array(py, dq, &[n]))?;
    out.set_item("G", batch.array(py, dg, &[m, n]))?;
    out.set_item("h", batch.array(py, dh, &[m]))?;
    let has_box = batch.get("lower").is_some() && batch.get("upper").is_some();
    out.set_item("lower", has_box.then(|| batch.array(py, dlower, &[n])))?;
    out.set_item("upper", has_box.then(|| batch.array(py, dupper, &[n])))?;
    let has_norm = batch.get("norm_bound").is_some();
    out.set_item("norm_bound", has_norm.then(|| batch.array(py, dnorm, &[])))?;
    out.set_item("u", batch.array(py, minimisers(&solutions, n), &[n]))?;
    out.set_item("status", batch.statuses(py, &solutions)?)?;
    Ok(out)
}

/// The module `amcbf_qp._core`.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(solve, m)?)?;
    m.add_function(wrap_pyfunction!(vjp, m)?)?;
    m.add("QpError", m.py().get_type::<QpError>())?;
    Ok(())
}
