#![doc = include_str!("../README.md")]
//!
//! The compiled core of the Python package `amcbf` (`amcbf._core`): the QP layer (module `qp`)
//! and the scenario environments with their safety filter (modules `envs` and `session`).

mod envs;
mod qp;
mod session;

use pyo3::prelude::*;

/// The filter and the environments allocate small vectors on every step (rows, problems,
/// observations); mimalloc serves them from thread-local pages (the QP layer's Python calls and
/// the environments' steps alike).
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

use qp::{solve, vjp, QpError};

/// The module `amcbf._core`.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(solve, m)?)?;
    m.add_function(wrap_pyfunction!(vjp, m)?)?;
    m.add("QpError", m.py().get_type::<QpError>())?;
    m.add_class::<envs::CoreEnv>()?;
    m.add_class::<envs::CoreVecEnv>()?;
    m.add("ResetNeeded", m.py().get_type::<envs::ResetNeeded>())?;
    m.add("FilterFailure", m.py().get_type::<envs::FilterFailure>())?;
    m.add("OUTCOMES", envs::outcome_names())?;
    m.add("SCENARIOS", session::builtin_names())?;
    Ok(())
}
