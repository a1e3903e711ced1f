//! The QP layer's compiled core (`amcbf._core.solve`, `amcbf._core.vjp`): it takes float64
//! numpy arrays (the package's Python side converts anything else first), checks their shapes,
//! builds the [`QpProblem`]s of one instance or a batch (an argument with a leading batch
//! dimension has one part per instance, one without it is shared), solves and differentiates
//! them on a [`BatchLayer`] with the GIL released, and returns numpy arrays.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use amcbf_qp::{
    Backend, BatchGradients, BatchLayer, Par, QpProblem, QpSettings, QpSolution, RelaxRows,
    Relaxation,
};
use faer::MatRef;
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

/// One call's problem parts as the Python side passes them, in one tuple: `Q`, `q`, `G`, `h`,
/// `lower`, `upper`, `norm_bound` (each an array or `None`).
#[derive(FromPyObject)]
#[allow(non_snake_case)]
pub(crate) struct Parts<'py>(
    Option<Array<'py>>,
    Option<Array<'py>>,
    Option<Array<'py>>,
    Option<Array<'py>>,
    Option<Array<'py>>,
    Option<Array<'py>>,
    Option<Array<'py>>,
);

impl<'py> Parts<'py> {
    /// The parts with `grad_u` in [`PARTS`]'s order.
    fn with<'a>(&'a self, grad_u: Option<&'a Array<'py>>) -> [Option<&'a Array<'py>>; 8] {
        [
            self.0.as_ref(),
            self.1.as_ref(),
            self.2.as_ref(),
            self.3.as_ref(),
            self.4.as_ref(),
            self.5.as_ref(),
            self.6.as_ref(),
            grad_u,
        ]
    }
}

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

    /// Makes `problems` the call's instances, each validated as [`QpProblem::from_parts`]
    /// validates it; an error names the instance in a batch. The problems of an earlier call are
    /// refilled in place, and a `Q` equal to the one a problem holds is not checked again (so a
    /// batch's shared `Q` is checked and factored once).
    fn fill(&self, problems: &mut Vec<QpProblem>) -> PyResult<()> {
        let (n, m) = (self.n, self.m);
        let [q_mat, q, g, h, lower, upper, norm] =
            ["Q", "q", "G", "h", "lower", "upper", "norm_bound"].map(|k| self.get(k));
        let (q_mat, q) = (q_mat.expect("checked"), q.expect("checked"));
        let named = |k: usize, e: amcbf_qp::ProblemError| {
            PyValueError::new_err(if self.batched {
                format!("instance {k}: {e}")
            } else {
                e.to_string()
            })
        };
        problems.truncate(self.b);
        for k in 0..self.b {
            let gk = g.map_or(&[][..], |g| g.of(k));
            let parts = (
                MatRef::from_row_major_slice(q_mat.of(k), n, n),
                q.of(k),
                MatRef::from_row_major_slice(gk, m, n),
                h.map_or(&[][..], |h| h.of(k)),
                lower.map(|p| p.of(k)),
                upper.map(|p| p.of(k)),
                norm.map(|p| p.of(k)[0]),
            );
            let (qm, qv, gm, hv, lo, up, r) = parts;
            if k == problems.len() {
                let p = match problems.last() {
                    // A copy of the previous instance, refilled below (its Q already checked).
                    Some(prev) => prev.clone(),
                    None => QpProblem::from_parts(
                        qm.to_owned(),
                        qv.to_vec(),
                        gm.to_owned(),
                        hv.to_vec(),
                        lo.map(<[f64]>::to_vec),
                        up.map(<[f64]>::to_vec),
                        r,
                    )
                    .map_err(|e| named(k, e))?,
                };
                problems.push(p);
            }
            problems[k]
                .set_parts(qm, qv, gm, hv, lo, up, r)
                .map_err(|e| named(k, e))?;
        }
        Ok(())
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

/// The problems and solutions of the last call, refilled by the next one (their allocations
/// kept): a call takes them, and gives them back when it is done.
#[derive(Default)]
struct Spares {
    problems: Vec<QpProblem>,
    solutions: Vec<QpSolution>,
}

static SPARES: Mutex<Spares> = Mutex::new(Spares {
    problems: Vec::new(),
    solutions: Vec::new(),
});

impl Spares {
    /// The kept problems and solutions (empty when another call holds them).
    fn take() -> Self {
        std::mem::take(&mut *SPARES.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// The kept problems refilled with `batch`'s instances, and the kept solutions.
    fn for_batch(batch: &Batch) -> PyResult<Self> {
        let mut spares = Self::take();
        batch.fill(&mut spares.problems)?;
        Ok(spares)
    }

    /// Keeps them for the next call.
    fn give(self) {
        *SPARES.lock().unwrap_or_else(|e| e.into_inner()) = self;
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
        BatchLayer::new(settings, Par::threads(threads))
            .map_err(|e| PyValueError::new_err(e.to_string()))?,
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
pub(crate) fn solve<'py>(
    py: Python<'py>,
    parts: Parts<'py>,
    relax: RelaxArg,
    backend: &str,
    threads: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let batch = Batch::read(parts.with(None))?;
    let relax = relaxation(relax, batch.m)?;
    let layer = layer(backend, threads)?;
    let Spares {
        problems,
        mut solutions,
    } = Spares::for_batch(&batch)?;
    let (problems, solutions) = py.detach(|| {
        layer.solve_into(&problems, relax.as_ref(), &mut solutions);
        (problems, solutions)
    });
    let u = batch.array(py, minimisers(&solutions, batch.n), &[batch.n]);
    let statuses = batch.statuses(py, &solutions);
    Spares {
        problems,
        solutions,
    }
    .give();
    Ok((u, statuses?))
}

/// `dL/dQ = d_u u^T` per instance with `d_u = dL/dq` (every entry independent), and its
/// symmetric part (a symmetric parametrisation); zero for an instance without a solution.
fn q_matrix_gradients(solutions: &[QpSolution], dq: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let b = solutions.len();
    let (mut dq_mat, mut dq_sym) = (vec![0.0; b * n * n], vec![0.0; b * n * n]);
    for (k, sol) in solutions.iter().enumerate() {
        if !sol.status.has_solution() {
            continue;
        }
        let (d_u, at) = (&dq[k * n..(k + 1) * n], k * n * n);
        for i in 0..n {
            for j in 0..n {
                dq_mat[at + i * n + j] = d_u[i] * sol.u[j];
            }
        }
        for i in 0..n {
            for j in 0..n {
                dq_sym[at + i * n + j] = 0.5 * (dq_mat[at + i * n + j] + dq_mat[at + j * n + i]);
            }
        }
    }
    (dq_mat, dq_sym)
}

/// Solves one instance or a batch and differentiates `sum_k grad_u[k]^T u*_k`: returns a dict
/// of gradients with the keys of the `qp_json` example (`Q` treating every entry as
/// independent, `Q_sym` for a symmetric parametrisation, `q`, `G`, `h`, and `lower`, `upper`,
/// `norm_bound`, `None` where the problem has no such part), plus `u` and `status`. An instance
/// without a solution has a zero gradient.
#[pyfunction]
pub(crate) fn vjp<'py>(
    py: Python<'py>,
    parts: Parts<'py>,
    grad_u: Array<'py>,
    relax: RelaxArg,
    backend: &str,
    threads: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let batch = Batch::read(parts.with(Some(&grad_u)))?;
    let (b, n, m) = (batch.b, batch.n, batch.m);
    let g_u = batch.get("grad_u").expect("given");
    if let Some(i) = g_u.values.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "grad_u holds a non-finite value {} at flat index {i}",
            g_u.values[i]
        )));
    }
    let grads_u: Vec<f64> = (0..b).flat_map(|k| g_u.of(k)).copied().collect();
    let relax = relaxation(relax, m)?;
    let layer = layer(backend, threads)?;
    let Spares {
        problems,
        mut solutions,
    } = Spares::for_batch(&batch)?;
    let has_box = batch.get("lower").is_some() && batch.get("upper").is_some();
    let has_norm = batch.get("norm_bound").is_some();
    let (mut dq, mut dg, mut dh) = (vec![0.0; b * n], vec![0.0; b * m * n], vec![0.0; b * m]);
    let side = if has_box { b * n } else { 0 };
    let (mut dlower, mut dupper) = (vec![0.0; side], vec![0.0; side]);
    let mut dnorm = vec![0.0; if has_norm { b } else { 0 }];
    let (problems, solutions) = py.detach(|| {
        layer.solve_into(&problems, relax.as_ref(), &mut solutions);
        let out = BatchGradients {
            q: &mut dq,
            G: &mut dg,
            h: &mut dh,
            lower: has_box.then_some(&mut dlower[..]),
            upper: has_box.then_some(&mut dupper[..]),
            norm_bound: has_norm.then_some(&mut dnorm[..]),
        };
        layer.backward_into(&problems, &solutions, &grads_u, out);
        (problems, solutions)
    });
    let (dq_mat, dq_sym) = q_matrix_gradients(&solutions, &dq, n);
    let out = PyDict::new(py);
    out.set_item("Q", batch.array(py, dq_mat, &[n, n]))?;
    out.set_item("Q_sym", batch.array(py, dq_sym, &[n, n]))?;
    out.set_item("q", batch.array(py, dq, &[n]))?;
    out.set_item("G", batch.array(py, dg, &[m, n]))?;
    out.set_item("h", batch.array(py, dh, &[m]))?;
    out.set_item("lower", has_box.then(|| batch.array(py, dlower, &[n])))?;
    out.set_item("upper", has_box.then(|| batch.array(py, dupper, &[n])))?;
    out.set_item("norm_bound", has_norm.then(|| batch.array(py, dnorm, &[])))?;
    out.set_item("u", batch.array(py, minimisers(&solutions, n), &[n]))?;
    let statuses = batch.statuses(py, &solutions);
    Spares {
        problems,
        solutions,
    }
    .give();
    out.set_item("status", statuses?)?;
    Ok(out)
}
