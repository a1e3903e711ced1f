//! The environments' compiled core (`amcbf._core.Env`, `amcbf._core.VecEnv`): the scenario
//! worlds of `amcbf-envs` with their filter, stepped in Rust; `amcbf.envs` wraps them as
//! Gymnasium environments.

use amcbf_envs::EpisodeEnd;
use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::session::{load_scenario, EnvError, OnFailure, Session, Shield, Stepped};

create_exception!(
    _core,
    ResetNeeded,
    PyRuntimeError,
    "step() before the first reset(), or after the episode ended: call reset() first."
);
create_exception!(
    _core,
    FilterFailure,
    PyRuntimeError,
    "The safety filter found no action for this step; the environment's state is unchanged."
);

fn py_err(e: EnvError) -> PyErr {
    match e {
        EnvError::Order(m) => ResetNeeded::new_err(m),
        e @ EnvError::FilterFailed { .. } => FilterFailure::new_err(e.to_string()),
        e => PyValueError::new_err(e.to_string()),
    }
}

fn on_failure(word: &str) -> PyResult<OnFailure> {
    match word {
        "raise" => Ok(OnFailure::Raise),
        "zero" => Ok(OnFailure::Zero),
        other => Err(PyValueError::new_err(format!(
            "on_filter_failure {other:?}: one of \"raise\", \"zero\""
        ))),
    }
}

/// Fills `info` with what a step reports: cost, actions, filter flags, barriers; at the end of
/// the episode its outcome and totals.
fn step_info<'py>(
    py: Python<'py>,
    session: &Session,
    s: Stepped,
    info: &Bound<'py, PyDict>,
) -> PyResult<()> {
    info.set_item("cost", s.cost)?;
    info.set_item(
        "proposed_action",
        PyArray1::from_vec(py, s.filtered.proposed),
    )?;
    info.set_item(
        "filtered_action",
        PyArray1::from_vec(py, s.filtered.applied),
    )?;
    info.set_item("infeasible", s.filtered.infeasible)?;
    info.set_item("relaxed", s.filtered.relaxed)?;
    info.set_item("max_slack", s.filtered.max_slack)?;
    info.set_item("filter_status", s.filtered.status)?;
    let barriers = session.barriers();
    let min = barriers.iter().copied().fold(f64::INFINITY, f64::min);
    info.set_item("barriers", PyArray1::from_vec(py, barriers))?;
    info.set_item("min_barrier", min)?;
    info.set_item("goal_distance", session.env.goal_distance())?;
    if let Some(end) = s.end {
        episode_info(session, end, info)?;
    }
    Ok(())
}

/// The episode's outcome (the project's episode ends) and totals.
fn episode_info(session: &Session, end: EpisodeEnd, info: &Bound<'_, PyDict>) -> PyResult<()> {
    use EpisodeEnd as E;
    let t = session.totals.as_ref().expect("an episode ran");
    info.set_item("outcome", end.name())?;
    info.set_item("success", end == E::Goal)?;
    info.set_item("collision", end == E::Collision)?;
    info.set_item("out_of_arena", end == E::OutOfArena)?;
    info.set_item("trapped", end == E::Trapped)?;
    info.set_item("stalled", end == E::Stalled)?;
    info.set_item("stuck", matches!(end, E::Trapped | E::Stalled))?;
    info.set_item("time_limit", end == E::TimeLimit)?;
    info.set_item("episode_return", t.ret)?;
    info.set_item("episode_discounted_return", t.discounted)?;
    info.set_item("episode_length", session.env.state().t)?;
    info.set_item("episode_min_barrier", t.min_barrier)?;
    info.set_item("episode_infeasible_steps", t.infeasible_steps)?;
    info.set_item("episode_seed", t.seed)?;
    Ok(())
}

/// What reset reports: the episode's seed, start, goal, obstacles and barrier values.
fn reset_info<'py>(py: Python<'py>, session: &Session) -> PyResult<Bound<'py, PyDict>> {
    let info = PyDict::new(py);
    let s = session.env.state();
    info.set_item("episode_seed", session.totals.as_ref().map(|t| t.seed))?;
    info.set_item("state", PyArray1::from_slice(py, &s.x))?;
    info.set_item("goal", PyArray1::from_slice(py, &s.goal))?;
    let obstacles: Vec<f64> = session
        .env
        .obstacles()
        .iter()
        .flat_map(|b| [b.center[0], b.center[1], b.radius])
        .collect();
    let k = obstacles.len() / 3;
    let obstacles = Array2::from_shape_vec((k, 3), obstacles).expect("k x 3");
    info.set_item("obstacles", PyArray2::from_owned_array(py, obstacles))?;
    let barriers = session.barriers();
    let min = barriers.iter().copied().fold(f64::INFINITY, f64::min);
    info.set_item("barriers", PyArray1::from_vec(py, barriers))?;
    info.set_item("min_barrier", min)?;
    Ok(info)
}

/// One scenario environment with its filter (`amcbf.envs.AmcbfEnv` wraps it).
#[pyclass(module = "amcbf._core", name = "Env")]
pub(crate) struct CoreEnv {
    session: Session,
}

/// What both environment classes tell about their world.
fn describe<'py>(py: Python<'py>, session: &Session) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let s = session.scenario();
    let (low, high) = session.action_bounds();
    d.set_item("name", &s.name)?;
    d.set_item("obs_dim", session.env.obs_dim())?;
    d.set_item("action_low", low)?;
    d.set_item("action_high", high)?;
    d.set_item("norm_bound", s.system.limits.norm)?;
    d.set_item("obstacles", session.env.obstacles().len())?;
    d.set_item("max_steps", s.episode.max_steps)?;
    d.set_item("dt", s.system.dt)?;
    d.set_item("gamma", s.training.gamma)?;
    d.set_item("filter", &session.filter.name)?;
    d.set_item("filtered", matches!(session.filter.shield, Shield::On(..)))?;
    d.set_item("has_policy", session.filter.actor.is_some())?;
    let seeds: Vec<u64> = (0..s.evaluation.episodes as u64)
        .map(|k| s.evaluation.episode_seed(k))
        .collect();
    d.set_item("evaluation_seeds", seeds)?;
    let json = serde_json::to_string(s).expect("a scenario serialises");
    d.set_item("scenario_json", json)?;
    Ok(d)
}

#[pymethods]
impl CoreEnv {
    #[new]
    fn new(
        scenario: &str,
        filter: &str,
        overrides: Vec<String>,
        on_filter_failure: &str,
    ) -> PyResult<Self> {
        let s = load_scenario(scenario, &overrides).map_err(py_err)?;
        let session = Session::new(&s, filter, on_failure(on_filter_failure)?).map_err(py_err)?;
        Ok(Self { session })
    }

    /// The world's sizes, limits and settings.
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        describe(py, &self.session)
    }

    /// Starts the episode of reset seed `seed`: `(obs, info)`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyDict>)> {
        let obs = self.session.reset(seed);
        Ok((PyArray1::from_vec(py, obs), reset_info(py, &self.session)?))
    }

    /// One step: `(obs, reward, terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let mut stepped = self.session.step(action.as_slice()?).map_err(py_err)?;
        let (reward, end) = (stepped.reward, stepped.end);
        let obs = std::mem::take(&mut stepped.obs);
        let info = PyDict::new(py);
        step_info(py, &self.session, stepped, &info)?;
        let terminated = end.is_some_and(|e| e.is_terminal());
        let truncated = end.is_some_and(|e| !e.is_terminal());
        Ok((
            PyArray1::from_vec(py, obs),
            reward,
            terminated,
            truncated,
            info,
        ))
    }

    /// The nominal controller's action at the current state.
    fn nominal_action<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        if self.session.totals.is_none() {
            return Err(ResetNeeded::new_err(
                "nominal_action before reset: call reset() first",
            ));
        }
        Ok(PyArray1::from_vec(py, self.session.nominal()))
    }

    /// The trained run's deterministic action at observation `obs` (a filter given as a run).
    fn policy_action<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let Some(actor) = &self.session.filter.actor else {
            return Err(PyValueError::new_err(
                "policy_action needs a trained run as the filter (make(..., filter=RUN_FOLDER))",
            ));
        };
        let obs = obs.as_slice()?;
        if obs.len() != self.session.env.obs_dim() {
            return Err(PyValueError::new_err(format!(
                "obs has {} entries, the scenario's observation has {}",
                obs.len(),
                self.session.env.obs_dim()
            )));
        }
        Ok(PyArray1::from_vec(py, actor.act(obs)))
    }
}

/// `n` environments of one scenario and filter, stepped together in Rust with the GIL released
/// (`amcbf.envs.AmcbfVectorEnv` wraps it), autoreset in Gymnasium's next-step mode.
#[pyclass(module = "amcbf._core", name = "VecEnv")]
pub(crate) struct CoreVecEnv {
    sessions: Vec<Session>,
    /// Each environment's stream of reset seeds for its autoresets, seeded at `reset`.
    streams: Vec<ChaCha8Rng>,
    /// Environments whose episode ended in the last step: the next step resets them.
    pending: Vec<bool>,
}

/// A batch's arrays, filled in Rust and handed to numpy whole.
struct Batch {
    obs: Vec<f64>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    reset: Vec<bool>,
    cost: Vec<f64>,
    proposed: Vec<f64>,
    filtered: Vec<f64>,
    infeasible: Vec<bool>,
    relaxed: Vec<bool>,
    barriers: Vec<f64>,
    min_barrier: Vec<f64>,
    /// Episode end code (`-1` none, else the index into `EpisodeEnd::ALL`).
    end: Vec<i8>,
    episode_return: Vec<f64>,
    episode_discounted_return: Vec<f64>,
    episode_length: Vec<i64>,
    episode_min_barrier: Vec<f64>,
    episode_infeasible_steps: Vec<i64>,
    episode_seed: Vec<u64>,
}

/// The smallest vector env stepped on the thread pool.
const PARALLEL_FROM: usize = 32;

/// One environment's row of a batch.
struct Row {
    obs: Vec<f64>,
    reward: f64,
    reset: bool,
    stepped: Option<Stepped>,
    barriers: Vec<f64>,
    episode: Option<(i8, f64, f64, i64, f64, i64, u64)>,
}

#[pymethods]
impl CoreVecEnv {
    #[new]
    fn new(
        scenario: &str,
        filter: &str,
        overrides: Vec<String>,
        on_filter_failure: &str,
        num_envs: usize,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let s = load_scenario(scenario, &overrides).map_err(py_err)?;
        let failure = on_failure(on_filter_failure)?;
        let sessions = (0..num_envs)
            .map(|_| Session::new(&s, filter, failure))
            .collect::<Result<Vec<_>, _>>()
            .map_err(py_err)?;
        Ok(Self {
            streams: (0..num_envs)
                .map(|i| ChaCha8Rng::seed_from_u64(i as u64))
                .collect(),
            pending: vec![false; num_envs],
            sessions,
        })
    }

    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        describe(py, &self.sessions[0])
    }

    /// Resets every environment, environment `i` with reset seed `seeds[i]` (its later
    /// autoresets draw their seeds from a stream seeded by it): `(obs, info)`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<u64>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
        let n = self.sessions.len();
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!(
                "{} seeds for {n} environments",
                seeds.len()
            )));
        }
        let d = self.sessions[0].env.obs_dim();
        let mut obs = Vec::with_capacity(n * d);
        for (i, &seed) in seeds.iter().enumerate() {
            obs.extend(self.sessions[i].reset(seed));
            self.streams[i] = ChaCha8Rng::seed_from_u64(seed);
            self.pending[i] = false;
        }
        let k = self.sessions[0].env.obstacles().len();
        let barriers: Vec<f64> = self.sessions.iter().flat_map(|s| s.barriers()).collect();
        let info = PyDict::new(py);
        info.set_item("episode_seed", seeds)?;
        info.set_item("barriers", array2(py, barriers, n, k))?;
        Ok((array2(py, obs, n, d), info))
    }

    /// Steps every environment with its row of `actions` (`n x m`), or resets the ones whose
    /// episode ended in the last step (their row is ignored). Every row is checked, and every
    /// filter solved, before any environment moves: on an error none has.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.sessions.len();
        let shape = actions.shape();
        let m = self.sessions[0].action_dim();
        if shape != [n, m] {
            return Err(PyValueError::new_err(format!(
                "actions has shape {shape:?}, the vector env takes ({n}, {m})"
            )));
        }
        let actions = actions.as_array();
        let actions: Vec<f64> = actions.iter().copied().collect();
        let pending = &self.pending;
        let streams = &mut self.streams;
        let sessions = &mut self.sessions;
        // Below PARALLEL_FROM environments the pool's wake-up costs more than it saves.
        let parallel = n >= PARALLEL_FROM;
        let rows: Result<Vec<Row>, EnvError> = py.detach(|| {
            // Deciding changes nothing: every row is checked and filtered before any moves.
            let decide = |(i, s): (usize, &mut Session)| {
                (!pending[i]).then(|| {
                    s.decide(&actions[i * m..(i + 1) * m])
                        .map_err(|e| prefix(i, e))
                })
            };
            let decided: Vec<_> = if parallel {
                sessions
                    .par_iter_mut()
                    .enumerate()
                    .with_min_len(8)
                    .map(decide)
                    .collect()
            } else {
                sessions.iter_mut().enumerate().map(decide).collect()
            };
            let mut jobs = Vec::with_capacity(n);
            for ((s, d), stream) in sessions.iter_mut().zip(decided).zip(streams.iter_mut()) {
                jobs.push(match d {
                    Some(d) => (s, Job::Step(d?)),
                    None => (s, Job::Reset(stream.next_u64())),
                });
            }
            let step = |(s, job): (&mut Session, Job)| row(s, job);
            Ok(if parallel {
                jobs.into_par_iter().with_min_len(8).map(step).collect()
            } else {
                jobs.into_iter().map(step).collect()
            })
        });
        let rows = rows.map_err(py_err)?;
        for (p, r) in self.pending.iter_mut().zip(&rows) {
            *p = r.stepped.as_ref().is_some_and(|s| s.end.is_some());
        }
        let d = self.sessions[0].env.obs_dim();
        let k = self.sessions[0].env.obstacles().len();
        batch_dict(py, collect(rows, n, m), n, d, m, k)
    }
}

/// Error `e` of environment `i`, saying which.
fn prefix(i: usize, e: EnvError) -> EnvError {
    match e {
        EnvError::Argument(m) => EnvError::Argument(format!("environment {i}: {m}")),
        e => e,
    }
}

/// What an environment does in a vector step.
enum Job {
    /// Its decided step.
    Step(crate::session::Decision),
    /// Its autoreset (its episode ended in the last step), from this reset seed.
    Reset(u64),
}

/// One environment's step or autoreset.
fn row(s: &mut Session, job: Job) -> Row {
    match job {
        Job::Reset(seed) => {
            let obs = s.reset(seed);
            Row {
                obs,
                reward: 0.0,
                reset: true,
                stepped: None,
                barriers: s.barriers(),
                episode: None,
            }
        }
        Job::Step(decision) => {
            let mut stepped = s.apply(decision);
            let obs = std::mem::take(&mut stepped.obs);
            let episode = stepped.end.map(|end| {
                let t = s.totals.as_ref().expect("an episode ran");
                let code = EpisodeEnd::ALL
                    .iter()
                    .position(|&e| e == end)
                    .expect("every end") as i8;
                (
                    code,
                    t.ret,
                    t.discounted,
                    s.env.state().t as i64,
                    t.min_barrier,
                    t.infeasible_steps as i64,
                    t.seed,
                )
            });
            Row {
                obs,
                reward: stepped.reward,
                reset: false,
                barriers: s.barriers(),
                stepped: Some(stepped),
                episode,
            }
        }
    }
}

fn collect(rows: Vec<Row>, n: usize, m: usize) -> Batch {
    let mut b = Batch {
        obs: Vec::new(),
        reward: Vec::with_capacity(n),
        terminated: Vec::with_capacity(n),
        truncated: Vec::with_capacity(n),
        reset: Vec::with_capacity(n),
        cost: Vec::with_capacity(n),
        proposed: Vec::with_capacity(n * m),
        filtered: Vec::with_capacity(n * m),
        infeasible: Vec::with_capacity(n),
        relaxed: Vec::with_capacity(n),
        barriers: Vec::new(),
        min_barrier: Vec::with_capacity(n),
        end: Vec::with_capacity(n),
        episode_return: Vec::with_capacity(n),
        episode_discounted_return: Vec::with_capacity(n),
        episode_length: Vec::with_capacity(n),
        episode_min_barrier: Vec::with_capacity(n),
        episode_infeasible_steps: Vec::with_capacity(n),
        episode_seed: Vec::with_capacity(n),
    };
    for r in rows {
        b.obs.extend(r.obs);
        b.reward.push(r.reward);
        b.reset.push(r.reset);
        let end = r.stepped.as_ref().and_then(|s| s.end);
        b.terminated.push(end.is_some_and(|e| e.is_terminal()));
        b.truncated.push(end.is_some_and(|e| !e.is_terminal()));
        match r.stepped {
            Some(s) => {
                b.cost.push(s.cost);
                b.proposed.extend(s.filtered.proposed);
                b.filtered.extend(s.filtered.applied);
                b.infeasible.push(s.filtered.infeasible);
                b.relaxed.push(s.filtered.relaxed);
            }
            None => {
                b.cost.push(0.0);
                b.proposed.extend(std::iter::repeat_n(f64::NAN, m));
                b.filtered.extend(std::iter::repeat_n(f64::NAN, m));
                b.infeasible.push(false);
                b.relaxed.push(false);
            }
        }
        b.min_barrier
            .push(r.barriers.iter().copied().fold(f64::INFINITY, f64::min));
        b.barriers.extend(r.barriers);
        let (code, ret, disc, len, minb, inf, seed) =
            r.episode
                .unwrap_or((-1, f64::NAN, f64::NAN, 0, f64::NAN, 0, 0));
        b.end.push(code);
        b.episode_return.push(ret);
        b.episode_discounted_return.push(disc);
        b.episode_length.push(len);
        b.episode_min_barrier.push(minb);
        b.episode_infeasible_steps.push(inf);
        b.episode_seed.push(seed);
    }
    b
}

fn array2<'py>(py: Python<'py>, v: Vec<f64>, n: usize, d: usize) -> Bound<'py, PyArray2<f64>> {
    PyArray2::from_owned_array(py, Array2::from_shape_vec((n, d), v).expect("n x d"))
}

fn batch_dict<'py>(
    py: Python<'py>,
    b: Batch,
    n: usize,
    d: usize,
    m: usize,
    k: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    out.set_item("obs", array2(py, b.obs, n, d))?;
    out.set_item("reward", PyArray1::from_vec(py, b.reward))?;
    out.set_item("terminated", PyArray1::from_vec(py, b.terminated))?;
    out.set_item("truncated", PyArray1::from_vec(py, b.truncated))?;
    out.set_item("reset", PyArray1::from_vec(py, b.reset))?;
    out.set_item("cost", PyArray1::from_vec(py, b.cost))?;
    out.set_item("proposed_action", array2(py, b.proposed, n, m))?;
    out.set_item("filtered_action", array2(py, b.filtered, n, m))?;
    out.set_item("infeasible", PyArray1::from_vec(py, b.infeasible))?;
    out.set_item("relaxed", PyArray1::from_vec(py, b.relaxed))?;
    out.set_item("barriers", array2(py, b.barriers, n, k))?;
    out.set_item("min_barrier", PyArray1::from_vec(py, b.min_barrier))?;
    // The episodes' arrays only when one ended: most steps end none.
    if b.end.iter().any(|&c| c >= 0) {
        out.set_item("end", PyArray1::from_vec(py, b.end))?;
        out.set_item("episode_return", PyArray1::from_vec(py, b.episode_return))?;
        out.set_item(
            "episode_discounted_return",
            PyArray1::from_vec(py, b.episode_discounted_return),
        )?;
        out.set_item("episode_length", PyArray1::from_vec(py, b.episode_length))?;
        out.set_item(
            "episode_min_barrier",
            PyArray1::from_vec(py, b.episode_min_barrier),
        )?;
        out.set_item(
            "episode_infeasible_steps",
            PyArray1::from_vec(py, b.episode_infeasible_steps),
        )?;
        out.set_item("episode_seed", PyArray1::from_vec(py, b.episode_seed))?;
    }
    Ok(out)
}

/// The names of the vector env's `end` codes ([`EpisodeEnd::ALL`]'s order).
pub(crate) fn outcome_names() -> Vec<&'static str> {
    EpisodeEnd::ALL.iter().map(|&e| e.name()).collect()
}
