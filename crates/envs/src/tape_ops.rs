//! Per-column maps with exact Jacobians as tape operations: the dynamics step, the barrier
//! terms, the observation and the reward, so multi-step training differentiates through them.

use amcbf_dynamics::{CircularBarrier, ControlAffine, Stepper, MAX_CONTROL_DIM, MAX_STATE_DIM};
use amcbf_tape::{CustomOp, Mat, MatRef, Tape, Var};

use crate::car::Car;
use crate::cbf::terms_per_obstacle;
use crate::features::Features;
use crate::scenario::SystemKind;
use crate::task::{obstacles_of, GOAL_DIM, OBSTACLE_ROWS};

/// `f(column, context, out, jac)`: writes the map's value of one input column (with its column
/// of the constant context rows, empty without a context) and, when `jac` is given, its Jacobian
/// with respect to the input column (row-major, `out_dim x in_dim`). The values must not depend
/// on whether `jac` is given.
type ColumnFn = Box<dyn FnMut(&[f64], &[f64], &mut [f64], Option<&mut [f64]>) + Send>;

struct ColumnMap {
    name: &'static str,
    out_dim: usize,
    f: ColumnFn,
    /// Every column's Jacobian (`out_dim x in_dim`, row-major), one after another.
    jacobians: Vec<f64>,
    /// One column of the context (reused).
    context: Vec<f64>,
}

impl ColumnMap {
    /// The map of every column of `x` (with the same column of `context`, if given), with the
    /// Jacobians kept when `jacobians`.
    fn apply(
        &mut self,
        x: MatRef<'_, f64>,
        context: Option<MatRef<'_, f64>>,
        jacobians: bool,
    ) -> Mat<f64> {
        let (n, b) = (x.nrows(), x.ncols());
        let per = self.out_dim * n;
        let mut out = Mat::zeros(self.out_dim, b);
        let mut col = [0.0; MAX_COLUMN];
        let col = &mut col[..n];
        self.context.resize(context.map_or(0, |c| c.nrows()), 0.0);
        self.jacobians.clear();
        if jacobians {
            self.jacobians.resize(per * b, 0.0);
        }
        for j in 0..b {
            for (i, c) in col.iter_mut().enumerate() {
                *c = x[(i, j)];
            }
            if let Some(ctx) = context {
                for (i, c) in self.context.iter_mut().enumerate() {
                    *c = ctx[(i, j)];
                }
            }
            let jac = jacobians.then(|| &mut self.jacobians[j * per..(j + 1) * per]);
            (self.f)(col, &self.context, out.col_as_slice_mut(j), jac);
        }
        out
    }
}

/// The most rows a column map's differentiated input has: a state and a control, stacked.
const MAX_COLUMN: usize = MAX_STATE_DIM + MAX_CONTROL_DIM;

impl CustomOp for ColumnMap {
    fn name(&self) -> &str {
        self.name
    }

    fn forward(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        self.apply(inputs[0], inputs.get(1).copied(), true)
    }

    fn forward_values(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        self.apply(inputs[0], inputs.get(1).copied(), false)
    }

    fn backward(
        &self,
        inputs: &[MatRef<'_, f64>],
        _output: MatRef<'_, f64>,
        grad: MatRef<'_, f64>,
    ) -> Vec<Option<Mat<f64>>> {
        let n = inputs[0].nrows();
        let per = self.out_dim * n;
        let g = Mat::from_fn(n, grad.ncols(), |k, j| {
            let jac = &self.jacobians[j * per..(j + 1) * per];
            (0..self.out_dim)
                .map(|i| jac[i * n + k] * grad[(i, j)])
                .sum()
        });
        // The context is a constant of the map: no gradient flows to it.
        let mut grads = vec![Some(g)];
        grads.extend((1..inputs.len()).map(|_| None));
        grads
    }
}

/// Records the column map `f` of `input`, with the constant rows `context` beside each column.
fn column_map(
    tape: &mut Tape,
    name: &'static str,
    input: Var,
    context: Option<Var>,
    out_dim: usize,
    f: ColumnFn,
) -> Var {
    let op = Box::new(ColumnMap {
        name,
        out_dim,
        f,
        jacobians: Vec::new(),
        context: Vec::new(),
    });
    match context {
        Some(c) => tape.custom(op, &[input, c]),
        None => tape.custom(op, &[input]),
    }
}

/// `x_{k+1}` (`n x B`) from `x` (`n x B`) and `u` (`3 x B`), differentiable in both.
pub fn step_on_tape(tape: &mut Tape, car: Car, stepper: Stepper, x: Var, u: Var) -> Var {
    let xu = tape.concat_rows(&[x, u]);
    let (n, m) = (car.state_dim(), car.control_dim());
    // The step's Jacobians, per column, in arrays that live as long as the op.
    let (mut jx, mut ju) = (
        [0.0; MAX_STATE_DIM * MAX_STATE_DIM],
        [0.0; MAX_STATE_DIM * MAX_CONTROL_DIM],
    );
    let f: ColumnFn = Box::new(move |col, _, out, jac| {
        stepper.step_with_jacobians(&car, &col[..n], &col[n..n + m], out, &mut jx, &mut ju);
        let Some(jac) = jac else { return };
        for i in 0..n {
            jac[i * (n + m)..i * (n + m) + n].copy_from_slice(&jx[i * n..i * n + n]);
            jac[i * (n + m) + n..(i + 1) * (n + m)].copy_from_slice(&ju[i * m..i * m + m]);
        }
    });
    column_map(tape, "dynamics_step", xu, None, n, f)
}

/// Rows of barrier terms per obstacle, from `x` (`n x B`): for the first-order car
/// `[h, L_f h, L_g h (3)]`, for the second-order car `[h, hdot, L_f^2 h, L_g L_f h (3)]`.
pub fn barrier_terms_on_tape(tape: &mut Tape, features: &Features, car: Car, x: Var) -> Var {
    barrier_terms_of(
        tape,
        Obstacles::Fixed(&features.barriers),
        features.kind,
        car,
        x,
    )
}

/// Where a column map finds the obstacles of each column.
#[derive(Clone, Copy)]
pub(crate) enum Obstacles<'a> {
    /// The same obstacles for every column.
    Fixed(&'a [CircularBarrier]),
    /// Each column's own, from the rows of its task (see [`crate::task_rows`]), with the filter's
    /// `margin` on every radius; `fallback` for a task of the goal alone.
    Task {
        task: Var,
        fallback: &'a [CircularBarrier],
        margin: f64,
    },
}

/// [`barrier_terms_on_tape`] for the given barriers (the filter's, which may carry a margin).
pub(crate) fn barrier_terms_of(
    tape: &mut Tape,
    obstacles: Obstacles<'_>,
    kind: SystemKind,
    car: Car,
    x: Var,
) -> Var {
    let per = terms_per_obstacle(kind);
    match obstacles {
        Obstacles::Fixed(barriers) => {
            let count = barriers.len();
            let barriers = barriers.to_vec();
            let f: ColumnFn = Box::new(move |col, _, out, jac| {
                obstacle_terms_of_all(&barriers, kind, car, col, out, jac);
            });
            column_map(tape, "barrier_terms", x, None, per * count, f)
        }
        Obstacles::Task {
            task,
            fallback,
            margin,
        } => {
            let count = obstacle_count(tape, task, fallback);
            let fallback = fallback.to_vec();
            let mut barriers = Vec::with_capacity(count);
            let f: ColumnFn = Box::new(move |col, rows, out, jac| {
                obstacles_of(rows, &fallback, Some(margin), &mut barriers);
                obstacle_terms_of_all(&barriers, kind, car, col, out, jac);
            });
            column_map(tape, "barrier_terms", x, Some(task), per * count, f)
        }
    }
}

/// The number of obstacles of the tasks `task` (`task_dim x B`): their rows', or `fallback`'s
/// for tasks of the goal alone.
fn obstacle_count(tape: &Tape, task: Var, fallback: &[CircularBarrier]) -> usize {
    let rows = tape.shape(task).0;
    if rows <= GOAL_DIM {
        fallback.len()
    } else {
        (rows - GOAL_DIM) / OBSTACLE_ROWS
    }
}

/// The barrier terms of every obstacle at `x` into `out` (`per` terms an obstacle, the layout of
/// [`barrier_terms_on_tape`]), with their state gradients into `jac` when given (row-major, one
/// row of `n` per term).
pub(crate) fn obstacle_terms_of_all(
    barriers: &[CircularBarrier],
    kind: SystemKind,
    car: Car,
    x: &[f64],
    out: &mut [f64],
    jac: Option<&mut [f64]>,
) {
    let (n, m) = (car.state_dim(), car.control_dim());
    let per = terms_per_obstacle(kind);
    let Some(jac) = jac else {
        for (o, b) in barriers.iter().enumerate() {
            let out = &mut out[o * per..(o + 1) * per];
            match kind {
                SystemKind::FirstOrder => {
                    let (h, lf_h, lg_h) = b.rd1_values(&car, x);
                    out[0] = h;
                    out[1] = lf_h;
                    out[2..2 + m].copy_from_slice(&lg_h[..m]);
                }
                SystemKind::SecondOrder => {
                    let t = b.rd2(&amcbf_dynamics::DubinsSecondOrder, x);
                    out[..3].copy_from_slice(&[t.h, t.hdot, t.lf2_h]);
                    out[3..3 + m].copy_from_slice(&t.lg_lf_h[..m]);
                }
            }
        }
        return;
    };
    for (o, b) in barriers.iter().enumerate() {
        let r = o * per;
        let mut put = |k: usize, v: f64, grad: &[f64]| {
            out[r + k] = v;
            for (d, g) in jac[(r + k) * n..(r + k + 1) * n].iter_mut().zip(grad) {
                *d = *g;
            }
        };
        match kind {
            SystemKind::FirstOrder => {
                let t = b.rd1(&car, x);
                put(0, t.h, &t.dh_dx);
                put(1, t.lf_h, &t.dlf_h_dx);
                for j in 0..m {
                    put(2 + j, t.lg_h[j], &t.dlg_h_dx[j]);
                }
            }
            SystemKind::SecondOrder => {
                let t = b.rd2(&amcbf_dynamics::DubinsSecondOrder, x);
                put(0, t.h, &t.dh_dx);
                put(1, t.hdot, &t.dhdot_dx);
                put(2, t.lf2_h, &t.dlf2_h_dx);
                for j in 0..m {
                    put(3 + j, t.lg_lf_h[j], &t.dlg_lf_h_dx[j]);
                }
            }
        }
    }
}

/// The arena walls' barrier terms (`per * walls x B`, the layout of [`barrier_terms_on_tape`]).
pub(crate) fn wall_terms_on_tape(
    tape: &mut Tape,
    walls: &[crate::walls::Wall],
    kind: SystemKind,
    car: Car,
    x: Var,
) -> Var {
    let per = terms_per_obstacle(kind);
    let walls = walls.to_vec();
    let count = walls.len();
    let f: ColumnFn = Box::new(move |col, _, out, jac| {
        crate::walls::Wall::terms_of_all(&walls, &car, kind, col, out, jac);
    });
    column_map(tape, "wall_terms", x, None, per * count, f)
}

/// The barrier values `h_i = ||p - c_i||^2 - r_i^2` (`obstacles x B`) of `x` (`n x B`) in the
/// tasks `task` (`task_dim x B`, see [`crate::task_rows`]; a task of the goal alone has the
/// scenario's obstacles).
pub fn barrier_values_on_tape(tape: &mut Tape, features: &Features, x: Var, task: Var) -> Var {
    let fallback = features.barriers.clone();
    let count = obstacle_count(tape, task, &fallback);
    let n = features.state_dim();
    let mut barriers = Vec::with_capacity(count);
    let f: ColumnFn = Box::new(move |col, rows, out, mut jac| {
        obstacles_of(rows, &fallback, None, &mut barriers);
        for (o, b) in barriers.iter().enumerate() {
            out[o] = b.h(col);
            let Some(jac) = jac.as_deref_mut() else {
                continue;
            };
            let row = &mut jac[o * n..(o + 1) * n];
            row.fill(0.0);
            row[0] = 2.0 * (col[0] - b.center[0]);
            row[1] = 2.0 * (col[1] - b.center[1]);
        }
    });
    column_map(tape, "barrier_values", x, Some(task), count, f)
}

/// The observation (`obs_dim x B`) of `x` (`n x B`) in the tasks `task` (`task_dim x B`: the
/// goals, then each column's obstacles, see [`crate::task_rows`]; the goals alone (`3 x B`) stand
/// for tasks with the scenario's obstacles).
pub fn observe_on_tape(tape: &mut Tape, features: &Features, x: Var, task: Var) -> Var {
    let feats = features.clone();
    let count = obstacle_count(tape, task, &features.barriers);
    let d = features.obs_dim();
    let mut barriers = Vec::with_capacity(count);
    let f: ColumnFn = Box::new(move |col, rows, out, jac| {
        obstacles_of(rows, &feats.barriers, None, &mut barriers);
        feats.observe_among(col, &rows[..GOAL_DIM], &barriers, out, jac);
    });
    column_map(tape, "observe", x, Some(task), d, f)
}

/// The per-step reward (`1 x B`) of `x` (`n x B`) in the tasks `task` (`task_dim x B`; the
/// reward reads their goals).
pub fn reward_on_tape(tape: &mut Tape, features: &Features, x: Var, task: Var) -> Var {
    let feats = features.clone();
    let f: ColumnFn = Box::new(move |col, rows, out, jac| {
        out[0] = feats.reward(col, &rows[..GOAL_DIM], jac);
    });
    column_map(tape, "reward", x, Some(task), 1, f)
}
