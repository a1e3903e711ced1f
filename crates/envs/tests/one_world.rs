//! Training and execution see one world: the plain filter and the tape filter give the same
//! `u_R`, the tape's model step and reward equal `Env::step`, the body-frame observation's
//! Jacobian is exact, and one filtered RK4 step from a safe state near an obstacle stays safe
//! at the scenario's `dt` (the sampled system, not only the continuous-time condition).

mod common;

use std::path::Path;

use amcbf_envs::{
    observe_on_tape, reward_on_tape, step_on_tape, Env, EnvState, Frame, Kappa, SafetyFilter,
    Scenario,
};
use amcbf_tape::{check_gradients, Mat, Tape};
use common::scrambled_gate;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn load(name: &str) -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../scenarios/{name}.toml")),
    )
    .unwrap()
}

/// A random state near obstacle `k` (clearance in `[0, 0.5)`) of the scenario's car, with random
/// heading and (second-order car) velocities.
fn near_obstacle(s: &Scenario, k: usize, rng: &mut StdRng) -> Vec<f64> {
    let o = &s.obstacles[k];
    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let r = o.radius + rng.random_range(0.0..0.5);
    let mut x = vec![
        o.center[0] + r * a.cos(),
        o.center[1] + r * a.sin(),
        rng.random_range(-3.0..3.0),
    ];
    if s.system.kind == amcbf_envs::SystemKind::SecondOrder {
        x.extend((0..3).map(|_| rng.random_range(-0.5..0.5)));
    }
    x
}

fn random_u(s: &Scenario, rng: &mut StdRng) -> Vec<f64> {
    (0..s.control_dim())
        .map(|_| rng.random_range(-1.2..1.2))
        .collect()
}

fn kappas(s: &Scenario) -> Vec<(&'static str, Kappa)> {
    vec![
        ("linear", s.linear_class_k().unwrap()),
        (
            "network",
            s.class_k_networks(&mut StdRng::seed_from_u64(11)).unwrap(),
        ),
        (
            "contextual",
            scrambled_gate(s, &mut StdRng::seed_from_u64(12)),
        ),
    ]
}

#[test]
fn plain_and_tape_filters_agree() {
    for name in ["optimality", "stability", "feasibility"] {
        let s = load(name);
        let env = Env::new(&s);
        let n = env.features().state_dim();
        let mut rng = StdRng::seed_from_u64(5);
        for (label, kappa) in kappas(&s) {
            let mut plain = SafetyFilter::new(&s);
            let cols = 64;
            // Half near the obstacles, half near the arena's walls (the wall rows).
            let xs: Vec<Vec<f64>> = (0..cols)
                .map(|j| {
                    let mut x = near_obstacle(&s, j % s.obstacles.len(), &mut rng);
                    if j % 2 == 1 {
                        x[0] = s.arena.x[1] - rng.random_range(0.05..0.3);
                    }
                    x
                })
                .collect();
            let us: Vec<Vec<f64>> = (0..cols).map(|_| random_u(&s, &mut rng)).collect();
            let mut tape = Tape::inference();
            let xv = tape.constant(Mat::from_fn(n, cols, |i, j| xs[j][i]));
            let uv = tape.constant(Mat::from_fn(3, cols, |i, j| us[j][i]));
            let bound = amcbf_nets::Bound::frozen(&kappa, &mut tape);
            let (u, _) = plain.filter_on_tape(&mut tape, xv, uv, &bound);
            let mut worst = 0.0f64;
            for j in 0..cols {
                let f = plain.filter(&xs[j], &us[j], &kappa);
                for i in 0..3 {
                    worst = worst.max((f.u[i] - tape.value(u)[(i, j)]).abs());
                }
            }
            assert!(worst < 1e-12, "{name}/{label}: largest |du| = {worst:e}");
        }
    }
}

/// The filter, the model step, the observation and the reward on a tape that records (with the
/// state a leaf: every Jacobian is computed) and on one that does not (values only).
fn world_bits(s: &Scenario, mut tape: Tape, xs: &Mat<f64>, us: &Mat<f64>) -> Vec<u64> {
    let env = Env::new(s);
    let filter = SafetyFilter::new(s);
    let kappa = s.class_k_networks(&mut StdRng::seed_from_u64(3)).unwrap();
    let goal = Mat::from_fn(3, xs.ncols(), |i, j| [1.9, 2.0, 0.3][i] - 0.01 * j as f64);
    let (x, u, g) = (
        tape.leaf(xs.clone()),
        tape.leaf(us.clone()),
        tape.constant(goal),
    );
    let bound = amcbf_nets::Bound::frozen(&kappa, &mut tape);
    let (u_r, _) = filter.filter_on_tape(&mut tape, x, u, &bound);
    let x1 = step_on_tape(&mut tape, env.car(), env.stepper(), x, u_r);
    let o = observe_on_tape(&mut tape, env.features(), x1, g);
    let r = reward_on_tape(&mut tape, env.features(), x1, g);
    [u_r, x1, o, r]
        .iter()
        .flat_map(|v| {
            let m = tape.value(*v);
            (0..m.ncols())
                .flat_map(move |j| (0..m.nrows()).map(move |i| m[(i, j)].to_bits()))
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn values_without_jacobians_are_the_same_bits() {
    for name in ["optimality", "stability", "feasibility"] {
        let s = load(name);
        let n = Env::new(&s).features().state_dim();
        let mut rng = StdRng::seed_from_u64(17);
        let cols = 32;
        let xs: Vec<Vec<f64>> = (0..cols)
            .map(|j| near_obstacle(&s, j % s.obstacles.len(), &mut rng))
            .collect();
        let xs = Mat::from_fn(n, cols, |i, j| xs[j][i]);
        let us = Mat::from_fn(3, cols, |_, _| rng.random_range(-1.2..1.2));
        assert_eq!(
            world_bits(&s, Tape::new(), &xs, &us),
            world_bits(&s, Tape::inference(), &xs, &us),
            "{name}"
        );
    }
}

#[test]
fn the_model_step_equals_the_environment_step() {
    for name in ["optimality", "stability", "feasibility"] {
        let s = load(name);
        let mut env = Env::new(&s);
        let n = env.features().state_dim();
        let mut rng = StdRng::seed_from_u64(9);
        for _ in 0..50 {
            env.reset(rng.random());
            let mut x = env.state().x.clone();
            x[0] += rng.random_range(-0.3..0.3);
            x[1] += rng.random_range(-0.3..0.3);
            let state = EnvState {
                x: x.clone(),
                goal: env.state().goal.clone(),
                t: 0,
            };
            env.set_state(state.clone());
            let u = random_u(&s, &mut rng);
            let step = env.step(&u);
            let mut tape = Tape::inference();
            let xv = tape.constant(Mat::from_fn(n, 1, |i, _| x[i]));
            let uv = tape.constant(Mat::from_fn(3, 1, |i, _| u[i]));
            let gv = tape.constant(Mat::from_fn(3, 1, |i, _| state.goal[i]));
            let x1 = step_on_tape(&mut tape, env.car(), env.stepper(), xv, uv);
            let r = reward_on_tape(&mut tape, env.features(), x1, gv);
            let o = observe_on_tape(&mut tape, env.features(), x1, gv);
            for i in 0..n {
                assert_eq!(tape.value(x1)[(i, 0)], env.state().x[i], "{name}: x[{i}]");
            }
            for (i, v) in step.obs.iter().enumerate() {
                assert_eq!(tape.value(o)[(i, 0)], *v, "{name}: obs[{i}]");
            }
            if step.end.is_none() {
                assert_eq!(tape.scalar(r), step.reward, "{name}: reward");
            }
        }
    }
}

#[test]
fn body_frame_observation_jacobian_is_exact() {
    for name in ["stability", "feasibility"] {
        let s = load(name);
        assert_eq!(s.observation.frame, Frame::Body);
        let env = Env::new(&s);
        let n = env.features().state_dim();
        let x = Mat::from_fn(n, 3, |i, j| 0.3 * (i as f64 + 1.0) - 0.4 * j as f64 - 0.7);
        let goal = Mat::from_fn(3, 3, |i, j| [2.0, 2.1, 0.7][i] + 0.1 * j as f64);
        let check = check_gradients(&[x], 1e-6, |t, v| {
            let g = t.constant(goal.clone());
            let o = observe_on_tape(t, env.features(), v[0], g);
            let w = t.constant(Mat::from_fn(env.obs_dim(), 3, |i, j| {
                1.0 + 0.1 * i as f64 - 0.3 * j as f64
            }));
            let p = t.mul(o, w);
            t.sum(p)
        });
        assert!(check.max_rel_error < 1e-6, "{name}: {check:?}");
    }
}

/// One filtered RK4 step from each of many safe states near every obstacle, with random `u_RL`,
/// keeps every barrier non-negative: the sampled closed loop is safe at the scenario's `dt`.
pub fn assert_one_step_safe(s: &Scenario, kappa: &Kappa, label: &str) {
    let mut env = Env::new(s);
    let mut filter = SafetyFilter::new(s);
    let mut rng = StdRng::seed_from_u64(21);
    let mut worst = f64::INFINITY;
    for k in 0..s.obstacles.len() {
        // Safe start states with a feasible filter are tested; among them, those where the
        // filter changed the action are the ones that say something.
        let (mut tested, mut acted) = (0, 0);
        for _ in 0..400 {
            let x = near_obstacle(s, k, &mut rng);
            let u_rl = random_u(s, &mut rng);
            env.set_state(EnvState {
                x: x.clone(),
                goal: vec![10.0, 10.0, 0.0],
                t: 0,
            });
            if env.min_barrier() < 0.0 {
                continue;
            }
            let f = filter.filter(&x, &u_rl, kappa);
            if f.infeasible {
                continue;
            }
            tested += 1;
            acted += usize::from(f.u.iter().zip(&u_rl).any(|(a, b)| (a - b).abs() > 1e-6));
            env.step(&f.u);
            worst = worst.min(env.min_barrier());
        }
        eprintln!(
            "{}/{label}, obstacle {k}: {tested} tested, filter acted in {acted}",
            s.name
        );
        assert!(
            tested >= 100 && acted >= 20,
            "{}/{label}, obstacle {k}: only {tested} of 400 states tested, the filter acted in {acted}",
            s.name
        );
    }
    assert!(
        worst >= -1e-9,
        "{}/{label}: a filtered step reached h = {worst:e}",
        s.name
    );
}

#[test]
fn one_filtered_step_keeps_safe_states_safe() {
    for name in ["optimality", "stability"] {
        let s = load(name);
        for (label, kappa) in kappas(&s) {
            assert_one_step_safe(&s, &kappa, label);
        }
    }
}

/// The egocentric observation's Jacobian (goal, relative heading, the range readings of the
/// walls, velocities, obstacles) against finite differences, on all three scenarios, at states
/// spread over the arena (some rays clipped, some not).
#[test]
fn egocentric_observation_jacobian_is_exact() {
    for name in ["optimality", "stability", "feasibility"] {
        let mut s = load(name);
        s.observation.frame = Frame::Egocentric;
        let env = Env::new(&s);
        let n = env.features().state_dim();
        let cols = 12;
        let x = Mat::from_fn(n, cols, |i, j| match i {
            0 => -2.7 + 0.55 * j as f64,
            1 => 3.6 - 0.5 * j as f64,
            2 => 0.37 + 0.91 * j as f64,
            _ => 0.2 * (i as f64) - 0.1 * j as f64,
        });
        let goal = Mat::from_fn(3, cols, |i, j| [2.0, 2.1, 0.7][i] + 0.1 * j as f64);
        let readings = (0..cols).flat_map(|j| {
            let xj: Vec<f64> = (0..n).map(|i| x[(i, j)]).collect();
            let gj: Vec<f64> = (0..3).map(|i| goal[(i, j)]).collect();
            let mut o = vec![0.0; env.obs_dim()];
            env.features().observe(&xj, &gj, &mut o, None);
            o[4..4 + amcbf_envs::RAYS].to_vec()
        });
        let (clipped, seen): (Vec<f64>, Vec<f64>) = readings.partition(|r| *r >= 1.0);
        assert!(
            !clipped.is_empty() && !seen.is_empty(),
            "{name}: both kinds of ray"
        );
        let check = check_gradients(&[x], 1e-6, |t, v| {
            let g = t.constant(goal.clone());
            let o = observe_on_tape(t, env.features(), v[0], g);
            let w = t.constant(Mat::from_fn(env.obs_dim(), cols, |i, j| {
                1.0 + 0.1 * i as f64 - 0.3 * j as f64
            }));
            let p = t.mul(o, w);
            t.sum(p)
        });
        assert!(check.max_rel_error < 1e-6, "{name}: {check:?}");
    }
}

/// Rotating a state together with its task about the arena's centre by a quarter, half and
/// three-quarter turn (the square arena maps onto itself), and translating both with the arena,
/// leaves the egocentric observation unchanged to 1e-12; the body frame, which sees the heading
/// and the arena-centred position, changes. So are the obstacles' CBF right-hand sides under the
/// contextual functions of `amcbf-ctx` (their context, the approach speed, is a scalar of the car
/// relative to the obstacle; the action is in the car's frame on the first-order car).
#[test]
fn the_egocentric_observation_is_the_same_for_congruent_tasks() {
    for name in ["optimality", "stability", "feasibility"] {
        let mut s = load(name);
        let centre = [
            0.5 * (s.arena.x[0] + s.arena.x[1]),
            0.5 * (s.arena.y[0] + s.arena.y[1]),
        ];
        assert_eq!(
            s.arena.x[1] - s.arena.x[0],
            s.arena.y[1] - s.arena.y[0],
            "{name}: square"
        );
        let mut rng = StdRng::seed_from_u64(31);
        for frame in [Frame::Egocentric, Frame::Body] {
            s.observation.frame = frame;
            let mut largest: f64 = 0.0;
            let mut rows_largest: f64 = 0.0;
            for quarter in 1..4 {
                let psi = quarter as f64 * std::f64::consts::FRAC_PI_2;
                let shift = [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
                let (sp, cp) = psi.sin_cos();
                let map = |p: [f64; 2]| {
                    let (dx, dy) = (p[0] - centre[0], p[1] - centre[1]);
                    [
                        centre[0] + cp * dx - sp * dy + shift[0],
                        centre[1] + sp * dx + cp * dy + shift[1],
                    ]
                };
                let mut moved = s.clone();
                for o in &mut moved.obstacles {
                    o.center = map(o.center);
                }
                // The arena's image: the same square, translated.
                moved.arena.x = [s.arena.x[0] + shift[0], s.arena.x[1] + shift[0]];
                moved.arena.y = [s.arena.y[0] + shift[1], s.arena.y[1] + shift[1]];
                let (a, b) = (Env::new(&s), Env::new(&moved));
                let (fa, fb) = (SafetyFilter::new(&s), SafetyFilter::new(&moved));
                let kappa = scrambled_gate(&s, &mut StdRng::seed_from_u64(13));
                for k in 0..50 {
                    let mut x = near_obstacle(&s, k % s.obstacles.len(), &mut rng);
                    let goal = [rng.random_range(1.5..2.5), rng.random_range(1.5..2.5), 0.7];
                    let p = map([x[0], x[1]]);
                    let g = map([goal[0], goal[1]]);
                    let mut y = x.clone();
                    (y[0], y[1], y[2]) = (p[0], p[1], x[2] + psi);
                    if x.len() == 6 {
                        (y[3], y[4]) = (cp * x[3] - sp * x[4], sp * x[3] + cp * x[4]);
                    }
                    x[2] = amcbf_envs::wrap_angle(x[2]);
                    let (mut oa, mut ob) = (vec![0.0; a.obs_dim()], vec![0.0; b.obs_dim()]);
                    a.features().observe(&x, &goal, &mut oa, None);
                    b.features()
                        .observe(&y, &[g[0], g[1], goal[2] + psi], &mut ob, None);
                    for (u, v) in oa.iter().zip(&ob) {
                        largest = largest.max((u - v).abs());
                    }
                    if frame == Frame::Egocentric {
                        let u = random_u(&s, &mut rng);
                        let (ra, rb) = (fa.rows(&x, &u, &kappa), fb.rows(&y, &u, &kappa));
                        for o in 0..s.obstacles.len() {
                            let (ha, hb) = (ra.h[o], rb.h[o]);
                            rows_largest = rows_largest.max((ha - hb).abs() / (1.0 + ha.abs()));
                        }
                    }
                }
            }
            match frame {
                Frame::Egocentric => {
                    assert!(largest < 1e-12, "{name}: {largest:e}");
                    assert!(rows_largest < 1e-12, "{name}: CBF rows {rows_largest:e}");
                }
                _ => assert!(
                    largest > 0.1,
                    "{name}: the body frame sees the world ({largest})"
                ),
            }
        }
    }
}

/// `EpisodeEnd::name` is the name files write (serde's), for every end.
#[test]
fn every_end_is_named_as_files_write_it() {
    for end in amcbf_envs::EpisodeEnd::ALL {
        let written = toml::Value::try_from(end).expect("a unit variant serialises");
        assert_eq!(written.as_str(), Some(end.name()), "{end:?}");
    }
}
