//! The two losses of an update, recorded on the tape.
//!
//! * Critic: `(y - Q(s, u_R))^2` with `y = r + gamma (1 - done) Q'(s', filter(mu'(s'), kappa', s'))`.
//! * Actor and class-K: the H-step objective
//!   `J_H = sum_{k<H} gamma^k R(s_k, u_R,k) + gamma^H Q(s_H, u_R,H)`,
//!   `u_R,k = filter(mu(o_k), kappa, s_k)`, `s_{k+1} = step(s_k, u_R,k)`, differentiated end to end
//!   through actor, class-K, QP layer, dynamics and reward. `R(s_k, u_k)` is the reward of the
//!   state reached, as in the environment.
//!
//! With `training.rollout_masks` (the default) the rollout sees what ends an episode, as
//! `Env::step` does: a sample whose model state reaches the goal, hits an obstacle or leaves the
//! arena stops there. Its later rewards and its critic tail are masked out (the masks are
//! constants of the recorded values), and a crash costs `crash_penalty`. With
//! `training.safety_weight = w > 0` every rollout state adds the differentiable safety term
//! `-w sum_i max(0, -h_i(s_{k+1}))`, so a rollout that cuts into an obstacle has a gradient
//! pointing out of it.

use amcbf_envs::{
    barrier_values_on_tape, observe_on_tape, obstacles_of, reward_on_tape, step_on_tape, Env,
    EpisodeEnd, Features, Kappa, SafetyFilter, Training, GOAL_DIM,
};
use amcbf_nets::{Actor, Bound, Critic};
use amcbf_tape::{Mat, MatRef, Tape, Var};

use crate::batch::Minibatch;

/// What the objectives need from the world: the environment's model (car, step, observation and
/// reward), the safety filter and the batched QP layer.
pub struct World<'a> {
    /// The environment (for its model; its episode state is not touched).
    pub env: &'a Env,
    /// The safety filter.
    pub filter: &'a SafetyFilter,
    /// Discount.
    pub gamma: f64,
    /// Factor on rewards inside the learner.
    pub reward_scale: f64,
    /// Whether the learner's model filters its actions ([`crate::Method::filter_in_learner`]);
    /// without, the filter belongs to the environment and the objectives leave it out.
    pub filtered: bool,
}

impl<'a> World<'a> {
    /// The world `method`'s learner models: `env` and `filter`, the discount and reward scale of
    /// `training`, and the filter in the model when the method puts it there
    /// ([`crate::Method::filter_in_learner`]).
    pub fn new(
        env: &'a Env,
        filter: &'a SafetyFilter,
        training: &Training,
        method: crate::Method,
    ) -> Self {
        Self {
            env,
            filter,
            gamma: training.gamma,
            reward_scale: training.reward_scale,
            filtered: method.filter_in_learner(),
        }
    }

    /// The filter applied to `u` at `x` in the tasks `task` as the learner models it:
    /// `filter(u, kappa, x)` with each column's obstacles, or `u` itself when the filter belongs
    /// to the environment.
    fn rectify(
        &self,
        tape: &mut Tape,
        x: Var,
        task: Var,
        u: Var,
        kappa: &Bound<'_, Kappa>,
    ) -> (Var, usize) {
        if !self.filtered {
            return (u, 0);
        }
        let (u_r, outcomes) = self.filter.filter_on_tape_in(tape, x, Some(task), u, kappa);
        (u_r, outcomes.iter().filter(|o| o.relaxed).count())
    }
}

/// Records `J_H` averaged over the batch, for the actor and the class-K functions as bound on
/// `tape` (trainable, to differentiate `J_H` with respect to them; the critic enters frozen),
/// from the states `x0` (`n x B`) in their tasks `task` (`task_dim x B`: goal and obstacles,
/// see [`amcbf_envs::task_rows`]). Returns `J_H` (`1 x 1`) and the number of infeasible filter
/// solves along the rollout.
pub fn multi_step_objective(
    tape: &mut Tape,
    world: &World<'_>,
    actor: &Bound<'_, Actor>,
    kappa: &Bound<'_, Kappa>,
    critic: &Bound<'_, Critic>,
    x0: &Mat<f64>,
    task: &Mat<f64>,
    horizon: usize,
) -> (Var, usize) {
    let features = world.env.features();
    let g = tape.constant_from(task.as_ref());
    let mut x = tape.constant_from(x0.as_ref());
    let mut infeasible = 0;
    let mut terms = Vec::with_capacity(horizon + 1);
    let scenario = world.env.scenario();
    let training = &scenario.training;
    let b = x0.ncols();
    let mut alive = vec![1.0; b];
    let act = |tape: &mut Tape, x: Var, infeasible: &mut usize| {
        let o = observe_on_tape(tape, features, x, g);
        let u_rl = actor.model.forward(tape, &actor.vars, o);
        let (u_r, relaxed) = world.rectify(tape, x, g, u_rl, kappa);
        *infeasible += relaxed;
        (o, u_r)
    };
    for k in 0..horizon {
        let (_, u_r) = act(tape, x, &mut infeasible);
        x = step_on_tape(tape, world.env.car(), world.env.stepper(), x, u_r);
        let mut r = reward_on_tape(tape, features, x, g);
        if training.safety_weight > 0.0 && !features.barriers.is_empty() {
            let h = barrier_values_on_tape(tape, features, x, g);
            let depth = tape.neg(h);
            let violation = tape.relu(depth);
            let total = tape.sum_cols(violation);
            let cost = tape.scale(total, training.safety_weight);
            r = tape.sub(r, cost);
        }
        if training.rollout_masks {
            let (mask, crash_cost) = step_mask(world.env, tape.value(x), tape.value(g), &mut alive);
            let m = tape.constant(mask);
            r = tape.mul(r, m);
            let cost = tape.constant(crash_cost);
            r = tape.add(r, cost);
        }
        terms.push(tape.scale(r, world.reward_scale * world.gamma.powi(k as i32)));
    }
    let (o_h, u_h) = act(tape, x, &mut infeasible);
    let mut q = critic.model.forward(tape, &critic.vars, o_h, u_h);
    if training.rollout_masks {
        let m = tape.constant(Mat::from_fn(1, b, |_, j| alive[j]));
        q = tape.mul(q, m);
    }
    terms.push(tape.scale(q, world.gamma.powi(horizon as i32)));
    let total = terms
        .into_iter()
        .reduce(|a, b| tape.add(a, b))
        .expect("at least the critic term");
    (tape.mean(total), infeasible)
}

/// The masks of one rollout step: for each sample, the weight of its reward (1: alive before
/// the step) and its crash cost (`-crash_penalty` when the step ended in a collision, an arena
/// exit or a non-finite state, by [`Env::terminal_end_among`] in each sample's task); `alive`
/// becomes the samples still running after it.
fn step_mask(
    env: &Env,
    x: MatRef<'_, f64>,
    task: MatRef<'_, f64>,
    alive: &mut [f64],
) -> (Mat<f64>, Mat<f64>) {
    let penalty = env.scenario().reward.crash_penalty;
    let mask = Mat::from_fn(1, alive.len(), |_, j| alive[j]);
    let mut crash_cost = Mat::zeros(1, alive.len());
    let mut col = vec![0.0; x.nrows()];
    let mut rows = vec![0.0; task.nrows()];
    let mut obstacles = Vec::new();
    for j in 0..alive.len() {
        if alive[j] == 0.0 {
            continue;
        }
        for i in 0..x.nrows() {
            col[i] = x[(i, j)];
        }
        for i in 0..rows.len() {
            rows[i] = task[(i, j)];
        }
        obstacles_of(&rows, env.obstacles(), None, &mut obstacles);
        match env.terminal_end_among(&col, &rows[..GOAL_DIM], &obstacles) {
            Some(EpisodeEnd::Collision | EpisodeEnd::OutOfArena) => {
                crash_cost[(0, j)] = -penalty;
                alive[j] = 0.0;
            }
            Some(_) => alive[j] = 0.0,
            None => {}
        }
    }
    (mask, crash_cost)
}

/// The TD targets `y` (`1 x B`) of a minibatch, with the target networks and no recording:
/// `r + gamma (1 - done) min_i Q'_i(s', filter(mu'(s') + noise, kappa', s'))`, the minimum over
/// the given target critics (clipped double-Q with two), and `noise` (`3 x B`, already clipped;
/// target policy smoothing) added to the target action and projected onto the limits.
pub fn td_targets(
    tape: &mut Tape,
    world: &World<'_>,
    (actor_t, kappa_t): (&Actor, &Kappa),
    critics_t: &[&Critic],
    batch: &Minibatch,
    noise: Option<&Mat<f64>>,
) -> Mat<f64> {
    let (o1, u_r) = target_action(
        tape,
        world,
        actor_t,
        kappa_t,
        batch.x_next.as_ref(),
        batch.task.as_ref(),
        noise,
    );
    let mut qmin = vec![f64::INFINITY; batch.r.len()];
    fold_targets(tape, critics_t.iter().copied(), o1, u_r, &mut qmin);
    batch.td_values(&qmin, world.gamma, world.reward_scale)
}

/// [`td_targets`]' first half, on a cleared `tape`: the observations at the next states
/// `x1` (`n x B`) and the filtered, smoothed target action there.
fn target_action(
    tape: &mut Tape,
    world: &World<'_>,
    actor_t: &Actor,
    kappa_t: &Kappa,
    x1: MatRef<'_, f64>,
    task: MatRef<'_, f64>,
    noise: Option<&Mat<f64>>,
) -> (Var, Var) {
    let features = world.env.features();
    tape.clear();
    let (xv, gv) = (tape.constant_from(x1), tape.constant_from(task));
    let o1 = observe_on_tape(tape, features, xv, gv);
    let mut u = actor_t.forward_frozen(tape, o1);
    if let Some(n) = noise {
        let mut smoothed = tape.value(u).to_owned();
        let mut col = vec![0.0; smoothed.nrows()];
        for j in 0..smoothed.ncols() {
            for i in 0..col.len() {
                col[i] = smoothed[(i, j)] + n[(i, j)];
            }
            actor_t.limits().project(&mut col);
            for i in 0..col.len() {
                smoothed[(i, j)] = col[i];
            }
        }
        u = tape.constant(smoothed);
    }
    let kappa_t = Bound::frozen(kappa_t, tape);
    let (u_r, _) = world.rectify(tape, xv, gv, u, &kappa_t);
    (o1, u_r)
}

/// Folds the values `Q'_i(o1, u_r)` (`1 x B`) of the target critics `targets`, in order, into
/// the running minimum `qmin` (clipped double-Q).
fn fold_targets<'c>(
    tape: &mut Tape,
    targets: impl IntoIterator<Item = &'c Critic>,
    o1: Var,
    u_r: Var,
    qmin: &mut [f64],
) {
    for target in targets {
        let q = target.forward_frozen(tape, o1, u_r);
        fold_min(qmin, tape.value(q));
    }
}

/// `qmin[j] = min(qmin[j], q[0, j])`: one target critic's values (`1 x B`) into the running
/// minimum, critic by critic in order.
fn fold_min(qmin: &mut [f64], q: MatRef<'_, f64>) {
    for (j, m) in qmin.iter_mut().enumerate() {
        *m = m.min(q[(0, j)]);
    }
}

/// Records the inputs of the critic loss: the observations (`obs x B`) and the applied actions
/// (`3 x B`) of a minibatch, from its stacked states, tasks and actions, as constants shared by
/// every critic.
pub(crate) fn critic_inputs_from(
    tape: &mut Tape,
    features: &Features,
    x: MatRef<'_, f64>,
    task: MatRef<'_, f64>,
    u: MatRef<'_, f64>,
) -> (Var, Var) {
    let (xv, gv) = (tape.constant_from(x), tape.constant_from(task));
    let o = observe_on_tape(tape, features, xv, gv);
    (o, tape.constant_from(u))
}

/// Records the critic loss `mean((Q(o, u) - y)^2)` for critic variables `cv`, on the inputs of
/// `mean((q - y)^2)`, the critic loss, once the critic's values `q` are recorded.
pub(crate) fn td_loss(tape: &mut Tape, q: Var, y: Var) -> Var {
    let e = tape.sub(q, y);
    let e2 = tape.square(e);
    tape.mean(e2)
}

/// Whether every entry is finite: `|v| <= f64::MAX` is false exactly for infinities and NaN.
/// A loop without an early exit, over plain float compares, which vectorises on any x86-64.
pub(crate) fn all_finite(mats: &[Mat<f64>]) -> bool {
    mats.iter().all(|m| {
        (0..m.ncols()).all(|j| {
            m.col_as_slice(j)
                .iter()
                .fold(true, |ok, v| ok & (v.abs() <= f64::MAX))
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_finite_refuses_exactly_infinities_and_nan() {
        let finite = [
            0.0,
            -0.0,
            1.0,
            -3.5,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            5e-324,
        ];
        let ok = Mat::from_fn(3, 8, |i, j| finite[(i + j) % finite.len()]);
        assert!(all_finite(&[ok.clone(), Mat::zeros(0, 0)]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN] {
            let mut m = ok.clone();
            m[(2, 5)] = bad;
            assert!(!all_finite(&[ok.clone(), m]), "{bad}");
        }
    }
}
