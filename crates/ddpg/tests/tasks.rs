//! A batch that mixes two tasks gives, column by column, what each task gives alone: the
//! observations, the filtered actions, the TD targets, and `J_H` with its gradients with
//! respect to the actor and the class-K functions (the update reads each transition's own task),
//! on the first- and the second-order car.

use std::path::Path;

use amcbf_ddpg::{
    multi_step_objective, td_targets, Minibatch, ReplayBuffer, Scored, Transition, World,
};
use amcbf_envs::{observe_on_tape, ClassKInit, Env, Kappa, Obstacle, SafetyFilter, Scenario};
use amcbf_nets::{ActionLimits, Actor, Bound, Critic};
use amcbf_tape::{Mat, Tape};
use rand::rngs::StdRng;
use rand::SeedableRng;

/// Two tasks of one scenario: task A is the scenario's own obstacle, task B another obstacle
/// and goal; two states per task, close to its obstacle and headed for it.
struct Case {
    scenario: &'static str,
    obstacles: [[f64; 3]; 2],
    goals: [[f64; 3]; 2],
    states: [[&'static [f64]; 2]; 2],
}

const FIRST_ORDER: Case = Case {
    scenario: "optimality",
    obstacles: [[0.5, 0.5, 0.7], [1.5, -0.5, 0.9]],
    goals: [[2.0, 2.2, 0.785], [-1.0, 2.0, 2.0]],
    states: [
        [&[-0.05, -0.05, 0.8], &[-0.2, 0.1, 0.5]],
        [&[0.45, -0.6, 0.0], &[0.5, -0.3, -0.2]],
    ],
};

const SECOND_ORDER: Case = Case {
    scenario: "feasibility",
    obstacles: [[0.5, 0.5, 0.6], [1.5, -0.5, 0.7]],
    goals: [[2.0, 2.2, 0.785], [-1.0, 2.0, 2.0]],
    states: [
        [
            &[0.0, -0.05, 0.8, 0.3, 0.35, 0.0],
            &[-0.1, 0.05, 0.7, 0.35, 0.25, 0.1],
        ],
        [
            &[0.6, -0.6, 0.0, 0.4, 0.0, 0.0],
            &[0.7, -0.3, -0.3, 0.35, -0.1, 0.0],
        ],
    ],
};

fn scenario(case: &Case, task: Option<usize>) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../../scenarios/{}.toml", case.scenario));
    let mut s = Scenario::load(&path).unwrap();
    // Random (shallow) class-K functions keep the CBF rows active at these states.
    s.class_k.init = ClassKInit::Random;
    if let Some(k) = task {
        let [cx, cy, r] = case.obstacles[k];
        s.obstacles = vec![Obstacle {
            center: [cx, cy],
            radius: r,
        }];
    }
    s
}

struct Nets {
    actor: Actor,
    critic: Critic,
    kappa: Kappa,
}

fn nets(s: &Scenario, obs_dim: usize) -> Nets {
    let mut rng = StdRng::seed_from_u64(4);
    let limits = match s.system.limits.norm {
        Some(radius) => ActionLimits::Ball { dim: 3, radius },
        None => ActionLimits::Box {
            lower: vec![-1.0; 3],
            upper: vec![1.0; 3],
        },
    };
    let mut actor = Actor::new(obs_dim, &[6, 5], limits, &mut rng).unwrap();
    // A forward push, so that the cars drive at their obstacles and the filter acts.
    let last = actor.params().len() - 1;
    actor.params_mut()[last][(0, 0)] = 1.5;
    let critic = Critic::new(obs_dim, 3, &[6, 5], &mut rng).unwrap();
    let kappa = s.class_k_networks(&mut rng).unwrap();
    Nets {
        actor,
        critic,
        kappa,
    }
}

/// The states (`3 x B`) and tasks of the columns `cols` (task index, state index); the tasks as
/// full rows (goal and obstacle) or, with `goal_only`, the goals alone.
fn batch(case: &Case, cols: &[(usize, usize)], goal_only: bool) -> (Mat<f64>, Mat<f64>) {
    let n = case.states[0][0].len();
    let x = Mat::from_fn(n, cols.len(), |i, j| case.states[cols[j].0][cols[j].1][i]);
    let rows = if goal_only { 3 } else { 6 };
    let task = Mat::from_fn(rows, cols.len(), |i, j| {
        let k = cols[j].0;
        if i < 3 {
            case.goals[k][i]
        } else {
            case.obstacles[k][i - 3]
        }
    });
    (x, task)
}

/// What one pass gives: observations and filtered actions at the first states, `J_H` over
/// `H = 2` and its gradients (actor, then class-K), and the TD targets.
struct Pass {
    obs: Mat<f64>,
    u_r: Mat<f64>,
    j: f64,
    grads: Vec<Mat<f64>>,
    targets: Mat<f64>,
}

fn pass(s: &Scenario, n: &Nets, x: &Mat<f64>, task: &Mat<f64>) -> Pass {
    let env = Env::new(s);
    let filter = SafetyFilter::new(s);
    let world = World {
        env: &env,
        filter: &filter,
        gamma: 0.99,
        reward_scale: 0.1,
        filtered: true,
    };
    let mut tape = Tape::new();
    let (xv, tv) = (tape.constant(x.clone()), tape.constant(task.clone()));
    let o = observe_on_tape(&mut tape, env.features(), xv, tv);
    let u_rl = n.actor.forward_frozen(&mut tape, o);
    let kf = Bound::frozen(&n.kappa, &mut tape);
    let obstacles = (task.nrows() > 3).then_some(tv);
    let (u_r, _) = filter.filter_on_tape_in(&mut tape, xv, obstacles, u_rl, &kf);
    let (obs, u_r) = (tape.value(o).to_owned(), tape.value(u_r).to_owned());

    tape.clear();
    let actor = Bound::trainable(&n.actor, &mut tape);
    let kappa = Bound::trainable(&n.kappa, &mut tape);
    let critic = Bound::frozen(&n.critic, &mut tape);
    let (j, _) = multi_step_objective(&mut tape, &world, &actor, &kappa, &critic, x, task, 2);
    let g = tape.backward(j);
    let mut grads = actor.grads(&g);
    grads.extend(kappa.grads(&g));
    let j = tape.value(j)[(0, 0)];

    // Transitions from these states: the next state is the state itself (what matters is that
    // both passes see the same one), with each column's task.
    let mut replay = ReplayBuffer::new(x.ncols());
    for t in (0..x.ncols()).map(|c| Transition {
        x: (0..x.nrows()).map(|i| x[(i, c)]).collect(),
        goal: (0..3).map(|i| task[(i, c)]).collect(),
        obstacles: (3..task.nrows()).map(|i| task[(i, c)]).collect(),
        u_rl: vec![0.1, 0.0, 0.0],
        u_r: vec![0.1, 0.0, 0.0],
        r: -1.0,
        x_next: (0..x.nrows()).map(|i| x[(i, c)]).collect(),
        done: false,
    }) {
        replay.push(t);
    }
    let batch = Minibatch::all_of(&replay, Scored::Applied);
    let mut t = Tape::new();
    let targets = td_targets(
        &mut t,
        &world,
        (&n.actor, &n.kappa),
        &[&n.critic],
        &batch,
        None,
    );
    Pass {
        obs,
        u_r,
        j,
        grads,
        targets,
    }
}

fn max_diff(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    assert_eq!((a.nrows(), a.ncols()), (b.nrows(), b.ncols()));
    let mut m: f64 = 0.0;
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            m = m.max((a[(i, j)] - b[(i, j)]).abs());
        }
    }
    m
}

/// Columns `from..from + count` of `m`.
fn cols(m: &Mat<f64>, from: usize, count: usize) -> Mat<f64> {
    Mat::from_fn(m.nrows(), count, |i, j| m[(i, from + j)])
}

#[test]
fn a_batch_of_two_tasks_gives_what_each_task_gives_alone_first_order_car() {
    check(&FIRST_ORDER);
}

#[test]
fn a_batch_of_two_tasks_gives_what_each_task_gives_alone_second_order_car() {
    check(&SECOND_ORDER);
}

fn check(case: &Case) {
    let name = case.scenario;
    let mixed_cols = [(0, 0), (1, 0), (0, 1), (1, 1)];
    let s = scenario(case, None);
    let obs_dim = Env::new(&s).obs_dim();
    let n = nets(&s, obs_dim);
    let (x, task) = batch(case, &mixed_cols, false);
    let mixed = pass(&s, &n, &x, &task);
    let mut alone = Vec::new();
    for k in 0..2 {
        // Task k alone: a scenario whose own obstacle is task k's, the goals alone as rows.
        let (xk, tk) = batch(case, &[(k, 0), (k, 1)], true);
        alone.push(pass(&scenario(case, Some(k)), &n, &xk, &tk));
    }
    // Column c of the mixed batch is column c / 2 of task c % 2 alone.
    for (c, &(k, i)) in mixed_cols.iter().enumerate() {
        let a = &alone[k];
        for (what, m, o) in [
            ("observation", &mixed.obs, &a.obs),
            ("filtered action", &mixed.u_r, &a.u_r),
            ("TD target", &mixed.targets, &a.targets),
        ] {
            let d = max_diff(&cols(m, c, 1), &cols(o, i, 1));
            assert!(
                d <= 1e-12,
                "{name}: column {c} (task {k}): {what} differs by {d:e}"
            );
        }
    }
    // The filter acts in a column of each task, so the obstacle each column sees matters.
    let (x0, t0) = batch(case, &mixed_cols, false);
    let free = {
        let mut t = Tape::inference();
        let (xv, tv) = (t.constant(x0.clone()), t.constant(t0.clone()));
        let o = observe_on_tape(&mut t, Env::new(&s).features(), xv, tv);
        let u = n.actor.forward_frozen(&mut t, o);
        t.value(u).to_owned()
    };
    let acts = |c: usize| (0..3).any(|i| (free[(i, c)] - mixed.u_r[(i, c)]).abs() > 1e-3);
    assert!(
        acts(0) || acts(2),
        "{name}: the filter does not act in task A"
    );
    assert!(
        acts(1) || acts(3),
        "{name}: the filter does not act in task B"
    );
    // J_H is the mean over columns: the mixed batch's is the mean of the two tasks' (two
    // columns each), and so are its gradients.
    let j = 0.5 * (alone[0].j + alone[1].j);
    assert!(
        (mixed.j - j).abs() <= 1e-12,
        "{name}: J_H {} against {j}",
        mixed.j
    );
    for (p, g) in mixed.grads.iter().enumerate() {
        let mean = Mat::from_fn(g.nrows(), g.ncols(), |i, jj| {
            0.5 * (alone[0].grads[p][(i, jj)] + alone[1].grads[p][(i, jj)])
        });
        let d = max_diff(g, &mean);
        assert!(
            d <= 1e-12,
            "{name}: gradient of tensor {p} differs by {d:e}"
        );
    }
    let largest = mixed
        .grads
        .iter()
        .flat_map(|g| {
            (0..g.ncols()).flat_map(move |j| (0..g.nrows()).map(move |i| g[(i, j)].abs()))
        })
        .fold(0.0, f64::max);
    assert!(largest > 1e-6, "{name}: J_H has no gradient ({largest:e})");
    // And the task rows are read: the mixed batch with task A's obstacle in every column
    // filters task B's columns differently.
    let (xa, mut ta) = batch(case, &mixed_cols, false);
    for c in [1, 3] {
        for i in 3..6 {
            ta[(i, c)] = case.obstacles[0][i - 3];
        }
    }
    let wrong = pass(&s, &n, &xa, &ta);
    let b_cols = |m: &Mat<f64>| Mat::from_fn(m.nrows(), 2, |i, j| m[(i, 1 + 2 * j)]);
    assert!(
        max_diff(&b_cols(&wrong.targets), &b_cols(&mixed.targets)) > 1e-9
            || max_diff(&b_cols(&wrong.u_r), &b_cols(&mixed.u_r)) > 1e-3,
        "{name}: task B's columns do not see their own obstacle"
    );
}
