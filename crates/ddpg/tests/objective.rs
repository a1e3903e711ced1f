//! The gradient of J_H with respect to actor and class-K weights against finite differences, on
//! a tiny network and batch, for H = 0 and H = 3, on both cars, with the filter acting (checked)
//! so that every class-K function's gradient is clearly non-zero (checked), and each function's
//! error measured against its own largest gradient, so that no gradient passes by being small.

use std::path::Path;

use amcbf_ddpg::{multi_step_objective, World};
use amcbf_envs::{
    barrier_values_on_tape, observe_on_tape, reward_on_tape, step_on_tape, ClassKInit, Env, Kappa,
    SafetyFilter, Scenario,
};
use amcbf_nets::{ActionLimits, Actor, Bound, Critic, Params};
use amcbf_tape::{check_gradients, Mat, Tape};
use rand::rngs::StdRng;
use rand::SeedableRng;

fn load(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml")),
    )
    .unwrap()
}

/// For each step `k <= horizon` of the rollout from `x0`, the columns where the filter moved the
/// actor's action (`|u_R - u_RL| > 1e-3` in some input).
fn acting_columns(
    env: &Env,
    filter: &SafetyFilter,
    actor: &Actor,
    kappa: &Kappa,
    x0: &Mat<f64>,
    goal: &Mat<f64>,
    horizon: usize,
) -> Vec<usize> {
    let mut tape = Tape::inference();
    let g = tape.constant(goal.clone());
    let mut x = tape.constant(x0.clone());
    let kappa = Bound::frozen(kappa, &mut tape);
    let mut acting = Vec::new();
    for _ in 0..=horizon {
        let o = observe_on_tape(&mut tape, env.features(), x, g);
        let u_rl = actor.forward_frozen(&mut tape, o);
        let (u_r, _) = filter.filter_on_tape(&mut tape, x, u_rl, &kappa);
        let (a, b) = (tape.value(u_rl), tape.value(u_r));
        acting.push(
            (0..a.ncols())
                .filter(|&j| (0..a.nrows()).any(|i| (a[(i, j)] - b[(i, j)]).abs() > 1e-3))
                .count(),
        );
        x = step_on_tape(&mut tape, env.car(), env.stepper(), x, u_r);
    }
    acting
}

fn check(name: &str, horizon: usize, x0: Mat<f64>) {
    let mut s = load(name);
    // Random (shallow) class-K functions keep the CBF and HOCBF rows active at these states; at
    // the gain-matched initialisation the second-order car's rows have slack under any input.
    s.class_k.init = ClassKInit::Random;
    let env = Env::new(&s);
    let filter = SafetyFilter::new(&s);
    let world = World {
        env: &env,
        filter: &filter,
        gamma: 0.99,
        reward_scale: 0.1,
        filtered: true,
    };
    let mut rng = StdRng::seed_from_u64(2);
    let limits = match s.system.limits.norm {
        Some(r) => ActionLimits::Ball { dim: 3, radius: r },
        None => ActionLimits::Box {
            lower: vec![-1.0; 3],
            upper: vec![1.0; 3],
        },
    };
    let mut actor = Actor::new(env.obs_dim(), &[6, 5], limits, &mut rng).unwrap();
    // Larger output weights, so that the actor's actions are far from zero.
    let last = actor.params().len() - 2;
    for p in &mut actor.params_mut()[last..] {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                p[(i, j)] = 0.8 * (((i * 3 + j * 5) % 7) as f64 / 7.0 - 0.3);
            }
        }
    }
    // And a forward push (the first input is the car-frame forward velocity or acceleration),
    // so that the cars, headed for the obstacle, drive into it.
    actor.params_mut()[last + 1][(0, 0)] = 1.5;
    let mut critic = Critic::new(env.obs_dim(), 3, &[6, 5], &mut rng).unwrap();
    // A critic that cares about the action, so that J_H's gradients are not tiny.
    for p in critic.params_mut() {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                p[(i, j)] *= 3.0;
            }
        }
    }
    let kappa = s.class_k_networks(&mut rng).unwrap();
    let goal = Mat::from_fn(3, x0.ncols(), |i, j| [2.0, 2.2, 0.785][i] - 0.1 * j as f64);
    let acting = acting_columns(&env, &filter, &actor, &kappa, &x0, &goal, horizon);
    assert!(
        acting.iter().sum::<usize>() > 0,
        "{name}, H = {horizon}: the filter never acts along the rollout: {acting:?}"
    );
    let na = actor.params().len();
    // Each class-K function's tensors among the inputs.
    let per_function: Vec<usize> = {
        let mut t = Tape::inference();
        let vars = kappa.bind_frozen(&mut t);
        kappa.split(&vars).iter().map(|v| v.len()).collect()
    };
    let mut inputs = actor.params().to_vec();
    inputs.extend(kappa.tensors().into_iter().cloned());
    let result = check_gradients(&inputs, 1e-6, |t, v| {
        let actor = Bound {
            model: &actor,
            vars: v[..na].to_vec(),
        };
        let kappa = Bound {
            model: &kappa,
            vars: v[na..].to_vec(),
        };
        let critic = Bound::frozen(&critic, t);
        let (j, _) = multi_step_objective(t, &world, &actor, &kappa, &critic, &x0, &goal, horizon);
        j
    });
    assert!(
        result.max_rel_error < 1e-5,
        "{name}, H = {horizon}: {result:?}"
    );
    let (actor_err, actor_largest) = result.scaled_error(0..na);
    eprintln!("{name}, H = {horizon}: acting {acting:?}; actor: scaled error {actor_err:.2e}, largest {actor_largest:.2e}");
    assert!(
        actor_largest > 1e-5 && actor_err < 1e-5,
        "{name}, H = {horizon}: actor {actor_err:e} of {actor_largest:e}"
    );
    let mut at = na;
    for (i, count) in per_function.into_iter().enumerate() {
        let (err, largest) = result.scaled_error(at..at + count);
        eprintln!("  class-K function {i}: scaled error {err:.2e}, largest {largest:.2e}");
        assert!(
            largest > 1e-6,
            "{name}, H = {horizon}: class-K function {i} has no gradient ({largest:e})"
        );
        assert!(
            err < 1e-4,
            "{name}, H = {horizon}: class-K function {i}: error {err:e} of its largest gradient {largest:e}"
        );
        at += count;
    }
}

#[test]
fn first_order_car_h0_and_h3() {
    // Near the obstacle (centre (0.5, 0.5), radius 0.7), heading for it.
    let x0 = Mat::from_fn(3, 2, |i, j| [[-0.05, -0.05, 0.8], [-0.2, 0.1, 0.5]][j][i]);
    check("optimality", 0, x0.clone());
    check("optimality", 3, x0);
}

#[test]
fn second_order_car_h0_and_h3() {
    // Near the obstacle (centre (0.5, 0.5), radius 0.6), moving towards it.
    let x0 = Mat::from_fn(6, 2, |i, j| {
        [
            [0.0, -0.05, 0.8, 0.3, 0.35, 0.0],
            [-0.1, 0.05, 0.7, 0.35, 0.25, 0.1],
        ][j][i]
    });
    check("feasibility", 0, x0.clone());
    check("feasibility", 3, x0);
}

/// The first-order car's world, a small actor pushed forward (its first output's bias set to
/// `push`, so that it drives at the obstacle) and a critic, drawn in that order from seed 2;
/// the generator comes back for whatever else a test draws.
struct Small {
    s: Scenario,
    env: Env,
    filter: SafetyFilter,
    actor: Actor,
    critic: Critic,
    rng: StdRng,
}

fn small(s: Scenario, push: f64) -> Small {
    let env = Env::new(&s);
    let filter = SafetyFilter::new(&s);
    let mut rng = StdRng::seed_from_u64(2);
    let limits = ActionLimits::Box {
        lower: vec![-1.0; 3],
        upper: vec![1.0; 3],
    };
    let mut actor = Actor::new(env.obs_dim(), &[6, 5], limits, &mut rng).unwrap();
    let last = actor.params().len() - 1;
    actor.params_mut()[last][(0, 0)] = push;
    let critic = Critic::new(env.obs_dim(), 3, &[6, 5], &mut rng).unwrap();
    Small {
        s,
        env,
        filter,
        actor,
        critic,
        rng,
    }
}

/// The learner's world for these tests: discount 0.9, reward scale 0.1, the filter in the
/// learner's model or (`filtered` false, as for `shielded`) in the environment.
fn world<'a>(env: &'a Env, filter: &'a SafetyFilter, filtered: bool) -> World<'a> {
    World {
        env,
        filter,
        gamma: 0.9,
        reward_scale: 0.1,
        filtered,
    }
}

/// With the filter in the environment (`shielded`), `J_0` is the critic of the actor's own
/// proposal, `mean Q(o, mu(o))`, even where the filter would act; with it in the learner, it is
/// the critic of the filtered action, which differs there.
#[test]
fn a_shielded_learner_leaves_the_filter_out_of_its_objective() {
    let mut s = load("optimality");
    s.class_k.init = ClassKInit::Random;
    let Small {
        s,
        env,
        filter,
        actor,
        critic,
        mut rng,
    } = small(s, 1.5);
    let kappa = s.class_k_networks(&mut rng).unwrap();
    let x0 = Mat::from_fn(3, 2, |i, j| [[-0.05, -0.05, 0.8], [-0.2, 0.1, 0.5]][j][i]);
    let goal = Mat::from_fn(3, 2, |i, j| [2.0, 2.2, 0.785][i] - 0.1 * j as f64);
    assert!(acting_columns(&env, &filter, &actor, &kappa, &x0, &goal, 0)[0] > 0);
    let j = |filtered: bool| {
        let world = world(&env, &filter, filtered);
        let mut t = Tape::inference();
        let (a, k, c) = (
            Bound::frozen(&actor, &mut t),
            Bound::frozen(&kappa, &mut t),
            Bound::frozen(&critic, &mut t),
        );
        let (j, _) = multi_step_objective(&mut t, &world, &a, &k, &c, &x0, &goal, 0);
        t.scalar(j)
    };
    let direct = {
        let mut t = Tape::inference();
        let (x, g) = (t.constant(x0.clone()), t.constant(goal.clone()));
        let o = observe_on_tape(&mut t, env.features(), x, g);
        let u = actor.forward_frozen(&mut t, o);
        let q = critic.forward_frozen(&mut t, o, u);
        let m = t.mean(q);
        t.scalar(m)
    };
    assert_eq!(j(false), direct);
    assert_ne!(j(true), direct);
}

/// `J_H`'s value, not only its gradient, against the terms composed by hand on a rollout the
/// filter does not stop (`shielded`: the filter is not in the learner's model): one sample
/// that stays clear for H = 1, `J = c (r_1 - w d_1) + gamma Q(o_1, mu(o_1))`, and one that
/// drives into the obstacle on its first step, where the rollout stops, `J = c (r_1 - w d_1 -
/// P)` (`c` the reward scale, `w` the safety weight, `d` the depth inside the obstacle, `P` the
/// crash penalty). Checks the discount and reward scale, the safety term, the masks and the
/// crash cost's sign.
#[test]
fn j_h_has_the_value_of_its_terms() {
    let Small {
        s,
        env,
        filter,
        actor,
        critic,
        ..
    } = small(load("optimality"), 3.0);
    let kappa = s.linear_class_k().unwrap();
    let world = world(&env, &filter, false);
    let (w, penalty) = (s.training.safety_weight, s.reward.crash_penalty);
    assert!(w > 0.0 && penalty > 0.0);
    // One start far from the obstacle (centre (0.5, 0.5), radius 0.7), one just outside it,
    // heading for its centre.
    let x0 = Mat::from_fn(3, 1, |i, _| [-0.9, -0.5, 0.0][i]);
    let crash = Mat::from_fn(3, 1, |i, _| [0.5 - 0.71 * 0.6, 0.5 - 0.71 * 0.8, 0.927][i]);
    let goal = Mat::from_fn(3, 1, |i, _| [2.0, 2.2, 0.785][i]);
    let value = |x0: &Mat<f64>, horizon: usize| {
        let mut t = Tape::inference();
        let (a, k, c) = (
            Bound::frozen(&actor, &mut t),
            Bound::frozen(&kappa, &mut t),
            Bound::frozen(&critic, &mut t),
        );
        let (j, _) = multi_step_objective(&mut t, &world, &a, &k, &c, x0, &goal, horizon);
        t.scalar(j)
    };
    // The terms, composed by hand: x_1, r_1, d_1 and the critic at x_1.
    let terms = |x0: &Mat<f64>| {
        let mut t = Tape::inference();
        let (x, g) = (t.constant(x0.clone()), t.constant(goal.clone()));
        let o = observe_on_tape(&mut t, env.features(), x, g);
        let u = actor.forward_frozen(&mut t, o);
        let x1 = step_on_tape(&mut t, env.car(), env.stepper(), x, u);
        let r1 = reward_on_tape(&mut t, env.features(), x1, g);
        let h1 = barrier_values_on_tape(&mut t, env.features(), x1, g);
        let depth: f64 = (0..t.value(h1).nrows())
            .map(|i| (-t.value(h1)[(i, 0)]).max(0.0))
            .sum();
        let o1 = observe_on_tape(&mut t, env.features(), x1, g);
        let u1 = actor.forward_frozen(&mut t, o1);
        let q1 = critic.forward_frozen(&mut t, o1, u1);
        let x1v: Vec<f64> = (0..3).map(|i| t.value(x1)[(i, 0)]).collect();
        (t.scalar(r1), depth, t.scalar(q1), x1v)
    };
    let (r1, d1, q1, x1) = terms(&x0);
    assert_eq!(env.terminal_end(&x1, &[2.0, 2.2, 0.785]), None);
    assert_eq!(d1, 0.0);
    let want = 0.1 * r1 + 0.9 * q1;
    assert!(
        (value(&x0, 1) - want).abs() < 1e-12,
        "{} vs {want}",
        value(&x0, 1)
    );
    // Two steps from the clear start: the second reward discounted, the critic at x_2.
    let (r2, d2, q2, x2) = terms(&Mat::from_fn(3, 1, |i, _| x1[i]));
    assert_eq!(env.terminal_end(&x2, &[2.0, 2.2, 0.785]), None);
    assert_eq!(d2, 0.0);
    let want = 0.1 * r1 + 0.1 * 0.9 * r2 + 0.9 * 0.9 * q2;
    let got = value(&x0, 2);
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    let (r1, d1, _, x1) = terms(&crash);
    assert_eq!(
        env.terminal_end(&x1, &[2.0, 2.2, 0.785]),
        Some(amcbf_envs::EpisodeEnd::Collision),
        "{x1:?}"
    );
    assert!(d1 > 0.0);
    let want = 0.1 * (r1 - w * d1 - penalty);
    for horizon in [1, 3] {
        let got = value(&crash, horizon);
        assert!((got - want).abs() < 1e-9, "H = {horizon}: {got} vs {want}");
    }
}

/// The gradient through the safety term and the crash masks, where they are not zero: a
/// `shielded` rollout from a state that drives into the obstacle on its first step (so the
/// barrier values' Jacobian carries the gradient of `-w d_1`), against finite differences.
#[test]
fn the_safety_term_differentiates_where_the_car_is_inside_the_obstacle() {
    let Small {
        s,
        env,
        filter,
        actor,
        critic,
        ..
    } = small(load("optimality"), 1.0);
    let kappa = s.linear_class_k().unwrap();
    let world = world(&env, &filter, false);
    let crash = Mat::from_fn(3, 1, |i, _| [0.5 - 0.71 * 0.6, 0.5 - 0.71 * 0.8, 0.927][i]);
    let goal = Mat::from_fn(3, 1, |i, _| [2.0, 2.2, 0.785][i]);
    let na = actor.params().len();
    let result = check_gradients(actor.params(), 1e-6, |t, v| {
        let a = Bound {
            model: &actor,
            vars: v[..na].to_vec(),
        };
        let (k, c) = (Bound::frozen(&kappa, t), Bound::frozen(&critic, t));
        let (j, _) = multi_step_objective(t, &world, &a, &k, &c, &crash, &goal, 1);
        j
    });
    let (err, largest) = result.scaled_error(0..na);
    eprintln!("safety term: scaled error {err:.2e}, largest {largest:.2e}");
    assert!(
        largest > 1e-3,
        "no gradient through the crash step: {largest:e}"
    );
    assert!(err < 1e-5, "{result:?}");
}

/// The count of relaxed (infeasible) filter solves that `multi_step_objective` returns: a start
/// at the obstacle's centre, where no action can raise the barrier (its gradient is zero there),
/// and one far from it, counted against the filter's own report at each state of the rollout.
#[test]
fn j_h_counts_the_infeasible_filter_solves_along_its_rollout() {
    let Small {
        s,
        env,
        mut filter,
        actor,
        critic,
        ..
    } = small(load("optimality"), 1.0);
    let kappa = s.linear_class_k().unwrap();
    let x0 = Mat::from_fn(3, 2, |i, j| [[0.5, 0.5, 0.3], [-0.9, -0.5, 0.0]][j][i]);
    let goal = Mat::from_fn(3, 2, |i, _| [2.0, 2.2, 0.785][i]);
    let count = |filter: &SafetyFilter, horizon: usize| {
        let world = world(&env, filter, true);
        let mut t = Tape::inference();
        let (a, k, c) = (
            Bound::frozen(&actor, &mut t),
            Bound::frozen(&kappa, &mut t),
            Bound::frozen(&critic, &mut t),
        );
        multi_step_objective(&mut t, &world, &a, &k, &c, &x0, &goal, horizon).1
    };
    // The filter's own report, state by state, along the same rollout.
    let mut reported = Vec::new();
    let mut x = x0.clone();
    for _ in 0..2 {
        let mut relaxed = 0;
        let mut next = x.clone();
        for j in 0..2 {
            let xj: Vec<f64> = (0..3).map(|i| x[(i, j)]).collect();
            let mut t = Tape::inference();
            let (xv, g) = (
                t.constant(Mat::from_fn(3, 1, |i, _| xj[i])),
                t.constant(Mat::from_fn(3, 1, |i, _| goal[(i, j)])),
            );
            let o = observe_on_tape(&mut t, env.features(), xv, g);
            let u_rl = actor.forward_frozen(&mut t, o);
            let u_rl: Vec<f64> = (0..3).map(|i| t.value(u_rl)[(i, 0)]).collect();
            let f = filter.filter(&xj, &u_rl, &kappa);
            relaxed += usize::from(f.infeasible);
            let u = t.constant(Mat::from_fn(3, 1, |i, _| f.u[i]));
            let x1 = step_on_tape(&mut t, env.car(), env.stepper(), xv, u);
            for i in 0..3 {
                next[(i, j)] = t.value(x1)[(i, 0)];
            }
        }
        reported.push(relaxed);
        x = next;
    }
    eprintln!("relaxed solves per step: {reported:?}");
    assert_eq!(reported[0], 1, "only the start at the centre is infeasible");
    assert_eq!(count(&filter, 0), reported[0]);
    assert_eq!(count(&filter, 1), reported[0] + reported[1]);
}
