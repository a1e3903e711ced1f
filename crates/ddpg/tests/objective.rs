//! The gradient of J_H with respect to actor and class-K weights against finite differences, on
//! a tiny network and batch, for H = 0 and H = 3, on both cars.

use std::path::Path;

use amcbf_ddpg::{multi_step_objective, World};
use amcbf_envs::{Env, SafetyFilter, Scenario};
use amcbf_nets::{ActionLimits, Actor, Bound, Critic, Params};
use amcbf_tape::{check_gradients, Mat};
use rand::rngs::StdRng;
use rand::SeedableRng;

fn load(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml")),
    )
    .unwrap()
}

fn check(name: &str, horizon: usize, x0: Mat<f64>) {
    let s = load(name);
    let env = Env::new(&s);
    let filter = SafetyFilter::new(&s);
    let world = World {
        env: &env,
        filter: &filter,
        gamma: 0.99,
        reward_scale: 0.1,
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
    // Larger output weights, so that the actor's actions are far from zero and the filter acts.
    let last = actor.params().len() - 2;
    for p in &mut actor.params_mut()[last..] {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                p[(i, j)] = 0.8 * (((i * 3 + j * 5) % 7) as f64 / 7.0 - 0.3);
            }
        }
    }
    let critic = Critic::new(env.obs_dim(), 3, &[6, 5], &mut rng).unwrap();
    let kappa = s.class_k_networks(&mut rng).unwrap();
    let goal = Mat::from_fn(3, x0.ncols(), |i, j| [2.0, 2.2, 0.785][i] - 0.1 * j as f64);
    let na = actor.params().len();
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
}

#[test]
fn first_order_car_h0_and_h3() {
    let x0 = Mat::from_fn(3, 2, |i, j| [[-0.3, -0.35, 0.7], [-0.5, -0.1, 0.9]][j][i]);
    check("optimality", 0, x0.clone());
    check("optimality", 3, x0);
}

#[test]
fn second_order_car_h0_and_h3() {
    let x0 = Mat::from_fn(6, 2, |i, j| {
        [
            [-0.3, -0.3, 0.8, 0.5, 0.5, 0.0],
            [-0.4, -0.2, 0.7, 0.6, 0.4, 0.1],
        ][j][i]
    });
    check("feasibility", 0, x0.clone());
    check("feasibility", 3, x0);
}
