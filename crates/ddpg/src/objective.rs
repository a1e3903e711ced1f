//! The two losses of an update, recorded on the tape.
//!
//! * Critic: `(y - Q(s, u_R))^2` with `y = r + gamma (1 - done) Q'(s', filter(mu'(s'), kappa', s'))`.
//! * Actor and class-K: the H-step objective
//!   `J_H = sum_{k<H} gamma^k R(s_k, u_R,k) + gamma^H Q(s_H, u_R,H)`,
//!   `u_R,k = filter(mu(o_k), kappa, s_k)`, `s_{k+1} = step(s_k, u_R,k)`, differentiated end to end
//!   through actor, class-K, QP layer, dynamics and reward. `R(s_k, u_k)` is the reward of the
//!   state reached, as in the environment; terminations inside the rollout are not modelled (the
//!   filter keeps the model rollout safe and the horizon is short).

use std::sync::Arc;

use amcbf_envs::{observe_on_tape, reward_on_tape, step_on_tape, Env, Kappa, SafetyFilter};
use amcbf_nets::{Actor, Critic};
use amcbf_qp::BatchLayer;
use amcbf_tape::{Mat, Tape, Var};

use crate::replay::Transition;

/// What the objectives need from the world: the environment's model (car, step, observation and
/// reward), the safety filter and the batched QP layer.
pub struct World<'a> {
    /// The environment (for its model; its episode state is not touched).
    pub env: &'a Env,
    /// The safety filter.
    pub filter: &'a SafetyFilter,
    /// The batched QP layer.
    pub batch: &'a Arc<BatchLayer>,
    /// Discount.
    pub gamma: f64,
    /// Factor on rewards inside the learner.
    pub reward_scale: f64,
}

/// States (`n x B`) and goals (`3 x B`) of a minibatch.
pub fn stack_states(batch: &[&Transition], next: bool) -> (Mat<f64>, Mat<f64>) {
    let n = batch[0].x.len();
    let x = Mat::from_fn(n, batch.len(), |i, j| {
        if next {
            batch[j].x_next[i]
        } else {
            batch[j].x[i]
        }
    });
    let g = Mat::from_fn(3, batch.len(), |i, j| batch[j].goal[i]);
    (x, g)
}

/// Records `J_H` averaged over the batch, for actor variables `av` and class-K variables `kv`
/// (the critic enters frozen as `cv`). Returns `J_H` (`1 x 1`) and the number of infeasible
/// filter solves along the rollout.
#[allow(clippy::too_many_arguments)]
pub fn multi_step_objective(
    tape: &mut Tape,
    world: &World<'_>,
    actor: &Actor,
    av: &[Var],
    kappa: &Kappa,
    kv: &[Vec<Var>],
    critic: &Critic,
    cv: &[Var],
    x0: &Mat<f64>,
    goal: &Mat<f64>,
    horizon: usize,
) -> (Var, usize) {
    let features = world.env.features();
    let g = tape.constant(goal.clone());
    let mut x = tape.constant(x0.clone());
    let mut infeasible = 0;
    let mut terms = Vec::with_capacity(horizon + 1);
    let act = |tape: &mut Tape, x: Var, infeasible: &mut usize| {
        let o = observe_on_tape(tape, features, x, g);
        let u_rl = actor.forward(tape, av, o);
        let (u_r, outcomes) =
            world
                .filter
                .filter_on_tape(tape, world.batch, features, x, u_rl, kappa, kv);
        *infeasible += outcomes.iter().filter(|o| o.relaxed).count();
        (o, u_r)
    };
    for k in 0..horizon {
        let (_, u_r) = act(tape, x, &mut infeasible);
        x = step_on_tape(tape, world.env.car(), world.env.stepper(), x, u_r);
        let r = reward_on_tape(tape, features, x, g);
        terms.push(tape.scale(r, world.reward_scale * world.gamma.powi(k as i32)));
    }
    let (o_h, u_h) = act(tape, x, &mut infeasible);
    let q = critic.forward(tape, cv, o_h, u_h);
    terms.push(tape.scale(q, world.gamma.powi(horizon as i32)));
    let total = terms
        .into_iter()
        .reduce(|a, b| tape.add(a, b))
        .expect("at least the critic term");
    (tape.mean(total), infeasible)
}

/// The TD targets `y` (`1 x B`) of a minibatch, with the target networks and no recording.
pub fn td_targets(
    world: &World<'_>,
    actor_t: &Actor,
    kappa_t: &Kappa,
    critic_t: &Critic,
    batch: &[&Transition],
) -> Mat<f64> {
    let features = world.env.features();
    let (x1, goal) = stack_states(batch, true);
    let mut tape = Tape::inference();
    let (xv, gv) = (tape.constant(x1), tape.constant(goal));
    let o1 = observe_on_tape(&mut tape, features, xv, gv);
    let av = actor_t.bind_frozen(&mut tape);
    let u = actor_t.forward(&mut tape, &av, o1);
    let kv = kappa_t.bind(&mut tape);
    let (u_r, _) =
        world
            .filter
            .filter_on_tape(&mut tape, world.batch, features, xv, u, kappa_t, &kv);
    let cv = critic_t.bind_frozen(&mut tape);
    let q = critic_t.forward(&mut tape, &cv, o1, u_r);
    let qv = tape.value(q);
    Mat::from_fn(1, batch.len(), |_, j| {
        let t = batch[j];
        let bootstrap = if t.done {
            0.0
        } else {
            world.gamma * qv[(0, j)]
        };
        world.reward_scale * t.r + bootstrap
    })
}

/// Records the critic loss `mean((Q(s, u_R) - y)^2)` for critic variables `cv`.
pub fn critic_loss(
    tape: &mut Tape,
    world: &World<'_>,
    critic: &Critic,
    cv: &[Var],
    batch: &[&Transition],
    y: &Mat<f64>,
) -> Var {
    let (x, goal) = stack_states(batch, false);
    let u = Mat::from_fn(3, batch.len(), |i, j| batch[j].u_r[i]);
    let (xv, gv) = (tape.constant(x), tape.constant(goal));
    let o = observe_on_tape(tape, world.env.features(), xv, gv);
    let uv = tape.constant(u);
    let q = critic.forward(tape, cv, o, uv);
    let yv = tape.constant(y.clone());
    let e = tape.sub(q, yv);
    let e2 = tape.square(e);
    tape.mean(e2)
}
