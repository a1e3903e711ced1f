//! The safety filter on the tape against finite differences through the whole filter (barrier
//! terms, class-K functions, QP layer), with respect to the state, u_RL and the class-K weights,
//! for both cars; and a two-step rollout through dynamics, observation and reward.

mod common;

use std::path::Path;

use amcbf_envs::{observe_on_tape, reward_on_tape, step_on_tape, Env, SafetyFilter, Scenario};
use amcbf_nets::{Bound, Params};
use amcbf_qp::QpStatus;
use amcbf_tape::{check_gradients, Mat, Tape};
use common::scrambled_gate;
use rand::rngs::StdRng;
use rand::SeedableRng;

fn load(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml")),
    )
    .unwrap()
}

fn check_filter(name: &str, x: Mat<f64>, u_rl: Mat<f64>) {
    check_filter_with(name, x.clone(), u_rl.clone(), false);
    check_filter_with(name, x, u_rl, true);
}

/// [`check_filter`] with class-K networks, or (`contextual`) with the contextual functions of
/// `amcbf-ctx` and their gate's weights redrawn, so that the approach speed (a function of
/// `x` and, on the first-order car, of `u_RL`) enters every gradient.
fn check_filter_with(name: &str, x: Mat<f64>, u_rl: Mat<f64>, contextual: bool) {
    let mut s = load(name);
    if s.system.kind == amcbf_envs::SystemKind::SecondOrder {
        // Random (shallow) class-K functions keep the HOCBF rows active at these states; at
        // the gain-matched initialisation (5, 5) they are not.
        s.class_k.init = amcbf_envs::ClassKInit::Random;
    }
    let filter = SafetyFilter::new(&s);
    let mut rng = StdRng::seed_from_u64(4);
    let kappa = if contextual {
        scrambled_gate(&s, &mut rng)
    } else {
        s.class_k_networks(&mut rng).unwrap()
    };
    let mut inputs = vec![x.clone(), u_rl.clone()];
    inputs.extend(kappa.tensors().into_iter().cloned());
    // The filter must be active (otherwise u_R = u_RL and the test says little).
    let mut tape = Tape::inference();
    let (xv, uv) = (tape.constant(x.clone()), tape.constant(u_rl.clone()));
    let bound = Bound::frozen(&kappa, &mut tape);
    let (u, outcomes) = filter.filter_on_tape(&mut tape, xv, uv, &bound);
    assert!(
        outcomes
            .iter()
            .all(|o| o.status == QpStatus::Solved && !o.relaxed),
        "{outcomes:?}"
    );
    let moved = (0..u_rl.ncols())
        .all(|b| (0..3).any(|i| (tape.value(u)[(i, b)] - u_rl[(i, b)]).abs() > 1e-3));
    assert!(moved, "the filter should be active in every column");
    let check = check_gradients(&inputs, 1e-6, |t, v| {
        let kappa = Bound {
            model: &kappa,
            vars: v[2..].to_vec(),
        };
        let (u, _) = filter.filter_on_tape(t, v[0], v[1], &kappa);
        let w = t.constant(Mat::from_fn(3, u_rl.ncols(), |i, j| {
            1.0 + 0.3 * i as f64 - 0.2 * j as f64
        }));
        let s = t.sin(u);
        let p = t.mul(s, w);
        t.sum(p)
    });
    assert!(
        check.max_abs_error < 1e-5,
        "{name} (contextual: {contextual}): {check:?}"
    );
}

#[test]
fn first_order_filter_gradients() {
    // Near the obstacle at (0.5, 0.5), r = 0.7, heading towards it.
    let x = Mat::from_fn(3, 3, |i, j| {
        [[-0.35, -0.3, 0.7], [-0.2, -0.4, 0.9], [-0.4, -0.1, 0.5]][j][i]
    });
    let u_rl = Mat::from_fn(3, 3, |i, j| {
        [[0.9, 0.1, 0.2], [0.8, -0.2, 0.0], [0.95, 0.3, -0.1]][j][i]
    });
    check_filter("optimality", x, u_rl);
}

#[test]
fn second_order_filter_gradients() {
    // Moving towards the obstacle at (0.5, 0.5), r = 0.6, with ||u|| <= 1.
    let x = Mat::from_fn(6, 2, |i, j| {
        [
            [-0.3, -0.25, 0.8, 0.6, 0.6, 0.1],
            [-0.2, -0.4, 0.6, 0.5, 0.7, -0.2],
        ][j][i]
    });
    let u_rl = Mat::from_fn(3, 2, |i, j| [[0.6, 0.1, 0.1], [0.5, -0.1, 0.2]][j][i]);
    check_filter("feasibility", x, u_rl);
}

#[test]
fn rollout_through_dynamics_observation_and_reward() {
    for name in ["optimality", "feasibility"] {
        let s = load(name);
        let env = Env::new(&s);
        let n = env.features().state_dim();
        let x = Mat::from_fn(n, 2, |i, j| 0.1 * (i as f64 + 1.0) - 0.3 * j as f64 - 1.0);
        let u = Mat::from_fn(3, 2, |i, j| 0.2 * i as f64 - 0.1 * j as f64 + 0.1);
        let goal = Mat::from_fn(3, 2, |i, j| [2.0, 2.1, 0.7][i] + 0.1 * j as f64);
        let check = check_gradients(&[x, u], 1e-6, |t, v| {
            let g = t.constant(goal.clone());
            let x1 = step_on_tape(t, env.car(), env.stepper(), v[0], v[1]);
            let x2 = step_on_tape(t, env.car(), env.stepper(), x1, v[1]);
            let o = observe_on_tape(t, env.features(), x2, g);
            let r = reward_on_tape(t, env.features(), x2, g);
            let so = t.sum(o);
            let sr = t.sum(r);
            t.add(so, sr)
        });
        assert!(check.max_rel_error < 1e-6, "{name}: {check:?}");
    }
}

#[test]
fn first_order_wall_rows_gradients() {
    // Near the arena's right side (x = 4, its wall row 0.05 inside), driving out of it.
    let x = Mat::from_fn(3, 2, |i, j| [[3.9, 0.2, 0.3], [3.88, -0.5, -0.4]][j][i]);
    let u_rl = Mat::from_fn(3, 2, |i, j| [[1.0, 0.2, 0.1], [0.9, -0.3, 0.2]][j][i]);
    // The walls take no context: the class-K networks alone.
    check_filter_with("optimality", x, u_rl, false);
}

#[test]
fn second_order_wall_rows_gradients() {
    // Near the arena's top (y = 4), moving up, with ||u|| <= 1.
    let x = Mat::from_fn(6, 2, |i, j| {
        [
            [0.5, 3.85, 1.2, 0.05, 0.3, 0.1],
            [-0.4, 3.8, 1.5, -0.05, 0.35, -0.1],
        ][j][i]
    });
    let u_rl = Mat::from_fn(3, 2, |i, j| [[0.6, 0.5, 0.1], [0.5, 0.6, 0.2]][j][i]);
    // The walls take no context: the class-K networks alone.
    check_filter_with("feasibility", x, u_rl, false);
}
