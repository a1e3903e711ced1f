//! Class-K by construction, derivatives against finite differences, actor limits, Adam, Polyak
//! and checkpoints.

use amcbf_nets::{
    load_params, polyak, save_params, with_all_lent, with_lent, write_atomic, ActionLimits, Actor,
    Adam, Checkpoint, ClassK, ClassKNet, Critic, Kappa, Lend, LinearClassK, MonotoneActivation,
    NetsError, Params,
};
use amcbf_tape::{check_gradients, Mat, Tape};
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn random_net(seed: u64, activation: MonotoneActivation) -> ClassKNet {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut net = ClassKNet::new(&[7, 7], activation, 1e-3, &mut rng).unwrap();
    // Spread the weights well beyond the initial range, signs included. The network uses the
    // weights' absolute values, whose kink at 0 a central difference of step 1e-5 straddles when
    // a weight lies within 1e-5 of it (a drawn weight of 6.6e-6 made a gradient check fail), so
    // every magnitude is at least 0.05.
    for p in net.params_mut() {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                let magnitude = rng.random_range(0.05..3.0);
                p[(i, j)] = if rng.random_bool(0.5) {
                    magnitude
                } else {
                    -magnitude
                };
            }
        }
    }
    net
}

fn activation(k: u8) -> MonotoneActivation {
    [
        MonotoneActivation::Softplus,
        MonotoneActivation::Tanh,
        MonotoneActivation::Sigmoid,
    ][k as usize % 3]
}

proptest! {
    // A fixed seed: the same cases on every run (and in CI), like every other generator here.
    #![proptest_config(ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(1),
        ..ProptestConfig::with_cases(64)
    })]

    #[test]
    fn class_k_value_alone_is_the_same_bits(seed in any::<u64>(), act in 0u8..3, bound in any::<bool>()) {
        let mut net = random_net(seed, activation(act));
        if bound {
            net = net.with_max_slope(5.0).unwrap();
        }
        let z: Vec<f64> = (0..9).map(|j| -4.0 + j as f64).collect();
        let mut tape = Tape::new();
        let vars = net.bind(&mut tape);
        let zv = tape.constant(Mat::from_fn(1, z.len(), |_, j| z[j]));
        let (both, _) = net.eval_with_derivative(&mut tape, &vars, zv);
        let alone = net.eval(&mut tape, &vars, zv);
        for j in 0..z.len() {
            prop_assert_eq!(tape.value(both)[(0, j)].to_bits(), tape.value(alone)[(0, j)].to_bits());
        }
        let linear = Kappa::linear(&[1.7]).unwrap();
        prop_assert_eq!(linear.value(0, &z), linear.eval(0, &z).0);
    }

    #[test]
    fn class_k_is_increasing_and_zero_at_zero(seed in any::<u64>(), act in 0u8..3, a in -50.0f64..50.0, b in -50.0f64..50.0) {
        prop_assume!((a - b).abs() > 1e-6);
        let (z1, z2) = (a.min(b), a.max(b));
        let net = random_net(seed, activation(act));
        let v = net.values(&[z1, 0.0, z2]);
        prop_assert!(v[0] < v[2], "kappa({z1}) = {} >= kappa({z2}) = {}", v[0], v[2]);
        prop_assert!(v[1].abs() <= 1e-15, "kappa(0) = {}", v[1]);
    }

    #[test]
    fn a_slope_bound_holds_everywhere_and_stays_differentiable(seed in any::<u64>(), act in 0u8..3, limit in 0.5f64..20.0) {
        let net = random_net(seed, activation(act)).with_max_slope(limit).unwrap();
        let z: Vec<f64> = (0..200).map(|k| -10.0 + 0.1 * k as f64).collect();
        let mut tape = Tape::inference();
        let vars = net.bind(&mut tape);
        let zv = tape.constant(Mat::from_fn(1, z.len(), |_, j| z[j]));
        let (k, kz) = net.eval_with_derivative(&mut tape, &vars, zv);
        for j in 0..z.len() {
            let d = tape.value(kz)[(0, j)];
            prop_assert!(d > 0.0 && d <= limit * (1.0 + 1e-12), "kappa'({}) = {d} (bound {limit})", z[j]);
            if j > 0 {
                prop_assert!(tape.value(k)[(0, j)] > tape.value(k)[(0, j - 1)]);
            }
        }
        let zc = Mat::from_fn(1, 3, |_, j| -1.0 + 1.1 * j as f64);
        let check = check_gradients(net.params(), 1e-5, |t, vars| {
            let zv = t.constant(zc.clone());
            let (k, kz) = net.eval_with_derivative(t, vars, zv);
            let b = t.mul(kz, kz);
            let s = t.add(k, b);
            t.sum(s)
        });
        prop_assert!(check.max_rel_error < 1e-4, "{check:?}");
    }

    #[test]
    fn kappa_z_matches_finite_differences(seed in any::<u64>(), act in 0u8..3, z in -5.0f64..5.0) {
        let net = random_net(seed, activation(act));
        let mut tape = Tape::inference();
        let vars = net.bind(&mut tape);
        let zv = tape.constant(Mat::from_fn(1, 1, |_, _| z));
        let (_, kz) = net.eval_with_derivative(&mut tape, &vars, zv);
        let e = 1e-6;
        let v = net.values(&[z + e, z - e]);
        let fd = (v[0] - v[1]) / (2.0 * e);
        let an = tape.value(kz)[(0, 0)];
        prop_assert!((an - fd).abs() < 1e-6 * (1.0 + fd.abs()), "kappa' {an} vs {fd}");
    }

    #[test]
    fn weight_gradients_of_kappa_and_kappa_z(seed in any::<u64>(), act in 0u8..3) {
        let net = random_net(seed, activation(act));
        let z = Mat::from_fn(1, 4, |_, j| -2.0 + 1.3 * j as f64);
        let w = [0.7, -0.2, 1.1, 0.4];
        // Weights up to |3| through two layers make values of a few hundred: a central difference
        // of step 1e-5 is then good to about 1e-6 relative; real errors are of order one.
        let check = check_gradients(net.params(), 1e-5, |t, vars| {
            let zv = t.constant(z.clone());
            let (k, kz) = net.eval_with_derivative(t, vars, zv);
            let wk = t.constant(Mat::from_fn(1, 4, |_, j| w[j]));
            let a = t.mul(k, wk);
            let b = t.mul(kz, kz);
            let s = t.add(a, b);
            t.sum(s)
        });
        prop_assert!(check.max_rel_error < 1e-4, "{check:?}");
    }

    #[test]
    fn actor_respects_limits_for_any_observation(seed in any::<u64>(), scale in prop::sample::select(vec![1.0, 1e6, 1e300, f64::INFINITY, f64::NAN])) {
        let mut rng = StdRng::seed_from_u64(seed);
        let boxed = Actor::new(5, &[16, 8], ActionLimits::Box { lower: vec![-1.0, -0.5, -2.0], upper: vec![1.0, 0.5, 2.0] }, &mut rng).unwrap();
        let ball = Actor::new(5, &[16, 8], ActionLimits::Ball { dim: 3, radius: 2.5 }, &mut rng).unwrap();
        // Large weights too, so that the squashing saturates.
        let mut ball = ball;
        for p in ball.params_mut() { for j in 0..p.ncols() { for i in 0..p.nrows() { p[(i, j)] *= 100.0; } } }
        let obs: Vec<f64> = (0..5).map(|_| rng.random_range(-1.0..1.0) * scale).collect();
        let u = boxed.act(&obs);
        let (lo, hi) = ([-1.0, -0.5, -2.0], [1.0, 0.5, 2.0]);
        for i in 0..3 {
            prop_assert!(u[i].is_finite() && u[i] >= lo[i] && u[i] <= hi[i], "box action {u:?} for {obs:?}");
        }
        let v = ball.act(&obs);
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        prop_assert!(v.iter().all(|x| x.is_finite()) && norm <= 2.5, "ball action {v:?} (norm {norm}) for {obs:?}");
    }
}

#[test]
fn a_matched_network_starts_at_the_linear_gain() {
    for (gain, limit) in [
        (1.0, Some(5.0)),
        (5.0, Some(10.0)),
        (0.3, None),
        (3.0, None),
    ] {
        for seed in 0..20 {
            let mut rng = StdRng::seed_from_u64(seed);
            let mut net =
                ClassKNet::new(&[7, 7], MonotoneActivation::Softplus, 1e-3, &mut rng).unwrap();
            if let Some(l) = limit {
                net = net.with_max_slope(l).unwrap();
            }
            let net = net.match_slope_at_zero(gain).unwrap();
            assert!(
                (net.slope_at_zero() - gain).abs() < 1e-9,
                "seed {seed}: kappa'(0) = {} for gain {gain}",
                net.slope_at_zero()
            );
            assert_eq!(net.values(&[0.0])[0], 0.0);
        }
    }
    let net = ClassKNet::new(
        &[7],
        MonotoneActivation::Softplus,
        1e-3,
        &mut StdRng::seed_from_u64(1),
    )
    .unwrap()
    .with_max_slope(2.0)
    .unwrap();
    assert!(net.clone().match_slope_at_zero(2.0).is_err());
    assert!(net.match_slope_at_zero(-1.0).is_err());
}

#[test]
fn linear_class_k_and_its_derivative() {
    let k = LinearClassK::new(2.5).unwrap();
    assert_eq!(k.values(&[-1.0, 0.0, 2.0]), vec![-2.5, 0.0, 5.0]);
    assert!(k.tensors().is_empty());
    assert!(LinearClassK::new(0.0).is_err() && LinearClassK::new(f64::NAN).is_err());
    assert!(matches!(
        ClassKNet::new(
            &[],
            MonotoneActivation::Softplus,
            1e-3,
            &mut StdRng::seed_from_u64(0)
        ),
        Err(NetsError::Config(_))
    ));
}

#[test]
fn actor_and_critic_gradients() {
    let mut rng = StdRng::seed_from_u64(5);
    let actor = Actor::new(
        4,
        &[6, 5],
        ActionLimits::Ball {
            dim: 2,
            radius: 1.5,
        },
        &mut rng,
    )
    .unwrap();
    let critic = Critic::new(4, 2, &[6, 5], &mut rng).unwrap();
    let obs = Mat::from_fn(4, 3, |i, j| (i as f64 - j as f64) * 0.3);
    let mut params = actor.params().to_vec();
    params.extend_from_slice(critic.params());
    let na = actor.params().len();
    let check = check_gradients(&params, 1e-6, |t, vars| {
        let o = t.constant(obs.clone());
        let u = actor.forward(t, &vars[..na], o);
        let q = critic.forward(t, &vars[na..], o, u);
        t.sum(q)
    });
    assert!(check.max_rel_error < 1e-5, "{check:?}");
}

#[test]
fn frozen_forward_gives_the_bits_of_bound_frozen_parameters_and_their_input_gradient() {
    let mut rng = StdRng::seed_from_u64(8);
    let limits = ActionLimits::Box {
        lower: vec![-1.0, -2.0],
        upper: vec![1.0, 0.5],
    };
    let actor = Actor::new(4, &[16, 9], limits, &mut rng).unwrap();
    let critic = Critic::new(4, 2, &[16, 9], &mut rng).unwrap();
    let obs = Mat::from_fn(4, 7, |i, j| (i as f64 * 0.7 - j as f64 * 0.4).sin() * 3.0);
    let bits = |m: amcbf_tape::MatRef<'_, f64>| -> Vec<u64> {
        (0..m.ncols())
            .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)].to_bits()))
            .collect()
    };
    // Bound as constants (the reference), then unbound, on an inference and a recording tape.
    let mut reference = Tape::inference();
    let (av, cv) = (
        actor.bind_frozen(&mut reference),
        critic.bind_frozen(&mut reference),
    );
    let o = reference.constant(obs.clone());
    let u = actor.forward(&mut reference, &av, o);
    let q = critic.forward(&mut reference, &cv, o, u);
    for mut tape in [Tape::inference(), Tape::new()] {
        let o = tape.constant(obs.clone());
        let u_frozen = actor.forward_frozen(&mut tape, o);
        let q_frozen = critic.forward_frozen(&mut tape, o, u_frozen);
        assert_eq!(bits(tape.value(u_frozen)), bits(reference.value(u)));
        assert_eq!(bits(tape.value(q_frozen)), bits(reference.value(q)));
    }
    // With a gradient through the frozen critic to its action input: the bound one's.
    let grad_of_action = |frozen: bool| {
        let mut tape = Tape::new();
        let o = tape.constant(obs.clone());
        let u = tape.leaf(Mat::from_fn(2, 7, |i, j| 0.1 * (i + j) as f64 - 0.3));
        let q = if frozen {
            critic.forward_frozen(&mut tape, o, u)
        } else {
            let cv = critic.bind_frozen(&mut tape);
            critic.forward(&mut tape, &cv, o, u)
        };
        let total = tape.sum(q);
        let grads = tape.backward(total);
        bits(grads.wrt(u).as_ref())
    };
    assert_eq!(grad_of_action(true), grad_of_action(false));
}

#[test]
fn lent_parameters_give_the_bound_ones_bits_and_come_back_unchanged() {
    let mut rng = StdRng::seed_from_u64(9);
    let mut critic = Critic::new(4, 2, &[16, 9], &mut rng).unwrap();
    let original = critic.clone();
    let obs = Mat::from_fn(4, 7, |i, j| (i as f64 * 0.3 - j as f64 * 0.2).cos());
    let act = Mat::from_fn(2, 7, |i, j| 0.1 * (i + 2 * j) as f64 - 0.4);
    let bits = |m: amcbf_tape::MatRef<'_, f64>| -> Vec<u64> {
        (0..m.ncols())
            .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)].to_bits()))
            .collect()
    };
    // Value and every parameter's gradient, bound (copied) or lent (moved).
    let run = |tape: &mut Tape, critic: &Critic, vars: &[amcbf_tape::Var]| {
        let (o, a) = (tape.constant(obs.clone()), tape.constant(act.clone()));
        let q = critic.forward(tape, vars, o, a);
        let total = tape.sum(q);
        let grads = tape.backward(total);
        let mut out = vec![bits(tape.value(q))];
        out.extend(vars.iter().map(|v| bits(grads.wrt(*v).as_ref())));
        out
    };
    let mut tape = Tape::new();
    let vars = original.bind(&mut tape);
    let bound = run(&mut tape, &original, &vars);
    let mut tape = Tape::new();
    let lent = with_lent(&mut tape, &mut critic, Lend::Trained, |tape, c| {
        run(tape, c.model, &c.vars)
    });
    assert_eq!(lent, bound);
    assert_eq!(critic, original);
    // Frozen: the same value, and the parameters come back as well.
    let mut tape = Tape::new();
    let value = with_lent(&mut tape, &mut critic, Lend::Frozen, |tape, c| {
        let (o, a) = (tape.constant(obs.clone()), tape.constant(act.clone()));
        let q = c.model.forward(tape, &c.vars, o, a);
        bits(tape.value(q))
    });
    assert_eq!(value, bound[0]);
    assert_eq!(critic, original);
    // Several at once, each back in its place.
    let mut pair = vec![critic.clone(), original.clone()];
    let mut tape = Tape::new();
    with_all_lent(&mut tape, &mut pair, Lend::Trained, |tape, cs| {
        assert_eq!(cs.len(), 2);
        assert_eq!(run(tape, cs[1].model, &cs[1].vars), bound);
    });
    assert_eq!(pair, vec![original.clone(), original]);
}

#[test]
fn adam_reaches_the_minimum_of_a_convex_quadratic() {
    // f(x) = sum_i a_i (x_i - c_i)^2.
    let a = [1.0, 10.0, 0.1];
    let c = [3.0, -2.0, 0.5];
    let mut x = vec![Mat::zeros(3, 1)];
    let mut adam = Adam::new(0.05);
    for _ in 0..5000 {
        let g = Mat::from_fn(3, 1, |i, _| 2.0 * a[i] * (x[0][(i, 0)] - c[i]));
        adam.step(&mut x, &[g]);
    }
    for i in 0..3 {
        assert!((x[0][(i, 0)] - c[i]).abs() < 1e-3, "x = {:?}", x[0]);
    }
    assert_eq!(adam.steps(), 5000);
    // Clipping bounds the first step to lr in every coordinate regardless of the gradient.
    let mut y = vec![Mat::zeros(1, 1)];
    let mut clipped = Adam::new(0.1).with_clip_norm(1.0);
    clipped.step(&mut y, &[Mat::from_fn(1, 1, |_, _| 1e12)]);
    assert!((y[0][(0, 0)] + 0.1).abs() < 1e-6);
}

#[test]
fn adam_with_f32_state_is_the_textbook_update_in_f32_bit_for_bit() {
    // The same update with the moments and the step in f32: every moment an f32 value, and the
    // parameter moved by exactly the f32 step, through both bias corrections reaching 1 in f32.
    let (lr, b1, b2, eps): (f32, f32, f32, f32) = (0.01, 0.9, 0.999, 1e-8);
    let mut rng = StdRng::seed_from_u64(5);
    let mut x = vec![Mat::from_fn(7, 3, |_, _| rng.random_range(-1.0..1.0))];
    let mut reference = x[0].clone();
    let (mut m, mut v) = (Mat::<f32>::zeros(7, 3), Mat::<f32>::zeros(7, 3));
    let mut adam = Adam::new(f64::from(lr)).with_f32_state();
    for t in 1..=20_000 {
        let g = Mat::from_fn(7, 3, |i, j| (t as f64 * 0.37 + (i * 3 + j) as f64).sin());
        adam.step(&mut x, std::slice::from_ref(&g));
        let c1 = (1.0 - 0.9f64.powi(t)) as f32;
        let c2 = (1.0 - 0.999f64.powi(t)) as f32;
        for j in 0..3 {
            for i in 0..7 {
                let gi = 1.0f32 * g[(i, j)] as f32;
                m[(i, j)] = b1 * m[(i, j)] + (1.0 - b1) * gi;
                v[(i, j)] = b2 * v[(i, j)] + (1.0 - b2) * gi * gi;
                let step = lr * (m[(i, j)] / c1) / ((v[(i, j)] / c2).sqrt() + eps);
                reference[(i, j)] -= f64::from(step);
            }
        }
        if matches!(t, 1 | 200 | 20_000) {
            assert_eq!(x[0], reference, "step {t}");
            let (moments, _) = adam.moments();
            let exact = moments[0].data.iter().all(|v| f64::from(*v as f32) == *v);
            assert!(exact, "the first moments are f32 values at step {t}");
        }
    }
    assert_eq!(
        (1.0 - 0.999f64.powi(20_000)) as f32,
        1.0,
        "the second correction reached 1"
    );
}

#[test]
fn adam_is_the_textbook_update_bit_for_bit_through_its_bias_corrections() {
    // Written out as Kingma and Ba give it, every step dividing by both bias corrections; the
    // optimiser skips a division once its correction is exactly 1, which must not change a bit,
    // and runs its loops at the CPU's vector width (columns of 7: full vectors and a tail).
    let (lr, b1, b2, eps): (f64, f64, f64, f64) = (0.01, 0.9, 0.999, 1e-8);
    let mut rng = StdRng::seed_from_u64(4);
    let mut x = vec![Mat::from_fn(7, 3, |_, _| rng.random_range(-1.0..1.0))];
    let mut reference = x[0].clone();
    let (mut m, mut v) = (Mat::<f64>::zeros(7, 3), Mat::<f64>::zeros(7, 3));
    let mut adam = Adam::new(lr);
    for t in 1..=40_000 {
        let g = Mat::from_fn(7, 3, |i, j| (t as f64 * 0.37 + (i * 3 + j) as f64).sin());
        adam.step(&mut x, std::slice::from_ref(&g));
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        for j in 0..3 {
            for i in 0..7 {
                let gi = 1.0 * g[(i, j)];
                m[(i, j)] = b1 * m[(i, j)] + (1.0 - b1) * gi;
                v[(i, j)] = b2 * v[(i, j)] + (1.0 - b2) * gi * gi;
                reference[(i, j)] -= lr * (m[(i, j)] / c1) / ((v[(i, j)] / c2).sqrt() + eps);
            }
        }
        if matches!(t, 1 | 400 | 40_000) {
            assert_eq!(x[0], reference, "step {t}");
        }
    }
    assert_eq!(
        1.0 - b2.powi(40_000),
        1.0,
        "the second correction reached 1"
    );
}

#[test]
fn polyak_with_tau_one_copies_exactly() {
    let mut rng = StdRng::seed_from_u64(3);
    let src = Critic::new(4, 2, &[5], &mut rng).unwrap();
    let mut dst = Critic::new(4, 2, &[5], &mut rng).unwrap();
    polyak(&mut dst, &src, 1.0);
    assert_eq!(dst, src);
    let mut half = Critic::new(4, 2, &[5], &mut rng).unwrap();
    let before = half.clone();
    polyak(&mut half, &src, 0.5);
    let (h, b, s) = (half.tensors()[0], before.tensors()[0], src.tensors()[0]);
    assert_eq!(h[(1, 2)], 0.5 * s[(1, 2)] + 0.5 * b[(1, 2)]);
}

#[test]
fn checkpoints_round_trip_bit_exactly_and_refuse_bad_files() {
    let dir = std::env::temp_dir().join(format!("amcbf-nets-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = StdRng::seed_from_u64(9);
    let net = ClassKNet::paper(&mut rng);
    let path = dir.join("k.json");
    save_params(&path, "class_k", net.params()).unwrap();
    let mut other = ClassKNet::paper(&mut rng);
    assert_ne!(other.params(), net.params());
    load_params(&path, "class_k", other.params_mut()).unwrap();
    assert_eq!(other.params(), net.params(), "bit-exact round trip");

    let before = other.params().to_vec();
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let good: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut wrong_version = good.clone();
    wrong_version["format_version"] = 99.into();
    let p = write("v.json", &wrong_version.to_string());
    assert!(matches!(
        load_params(&p, "class_k", other.params_mut()),
        Err(NetsError::Version { found: 99, .. })
    ));
    let mut wrong_shape = good.clone();
    wrong_shape["params"][0]["rows"] = 8.into();
    let p = write("s.json", &wrong_shape.to_string());
    let err = load_params(&p, "class_k", other.params_mut()).unwrap_err();
    assert!(matches!(err, NetsError::Shape { index: 0, .. }), "{err}");
    assert!(err.to_string().contains("params[0]"));
    let p = write(
        "nan.json",
        &good.to_string().replacen("\"data\":[", "\"data\":[NaN,", 1),
    );
    assert!(matches!(
        load_params(&p, "class_k", other.params_mut()),
        Err(NetsError::Parse { .. })
    ));
    let mut ck: Checkpoint = serde_json::from_value(good.clone()).unwrap();
    ck.params[2].data[3] = f64::NAN;
    assert!(matches!(
        ck.restore(&p, "class_k", other.params_mut()),
        Err(NetsError::NonFinite {
            index: 2,
            entry: 3,
            ..
        })
    ));
    assert!(matches!(
        load_params(&path, "actor", other.params_mut()),
        Err(NetsError::Kind { .. })
    ));
    let mut fewer = good;
    fewer["params"].as_array_mut().unwrap().pop();
    let p = write("c.json", &fewer.to_string());
    assert!(matches!(
        load_params(&p, "class_k", other.params_mut()),
        Err(NetsError::Count {
            found: 5,
            expected: 6,
            ..
        })
    ));
    assert!(matches!(
        load_params(&dir.join("missing.json"), "class_k", other.params_mut()),
        Err(NetsError::Io { .. })
    ));
    assert_eq!(
        other.params(),
        before.as_slice(),
        "a refused file changes nothing"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn writers_of_one_file_at_once_all_succeed_and_leave_one_whole_file() {
    let dir = std::env::temp_dir().join(format!("amcbf-nets-atomic-{}", std::process::id()));
    let path = dir.join("shared.txt");
    let texts: Vec<Vec<u8>> = (0..8u8).map(|i| vec![b'a' + i; 1 << 16]).collect();
    std::thread::scope(|s| {
        for text in &texts {
            let path = &path;
            s.spawn(move || {
                for _ in 0..20 {
                    write_atomic(path, text).expect("every writer succeeds");
                }
            });
        }
    });
    let last = std::fs::read(&path).unwrap();
    assert!(texts.contains(&last), "the file is one writer's whole text");
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
    assert_eq!(left.len(), 1, "no temporary file is left: {left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_plain_class_k_path_gives_the_tapes_bits() {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut rng = StdRng::seed_from_u64(31);
    for (seed, hidden, limit) in [
        (0, vec![7, 7], Some(5.0)),
        (1, vec![7, 7], Some(10.0)),
        (2, vec![7, 7], None),
        (3, vec![4], Some(2.0)),
        (4, vec![5, 3, 6], Some(20.0)),
        (5, vec![16, 16], None),
    ] {
        let mut net = ClassKNet::new(
            &hidden,
            MonotoneActivation::Softplus,
            1e-3,
            &mut StdRng::seed_from_u64(seed),
        )
        .unwrap();
        if let Some(l) = limit {
            net = net.with_max_slope(l).unwrap();
        }
        // Weights spread beyond their initial range, so the slope bound binds in some nets.
        for p in net.params_mut() {
            for j in 0..p.ncols() {
                for i in 0..p.nrows() {
                    p[(i, j)] *= rng.random_range(0.2..4.0);
                }
            }
        }
        for len in [1, 2, 3, 7] {
            let mut z: Vec<f64> = (0..len).map(|_| rng.random_range(-3.0..8.0)).collect();
            z[0] = if len == 1 { 0.0 } else { 1e-9 };
            let mut tape = Tape::inference();
            let vars = net.bind(&mut tape);
            let zv = tape.constant(Mat::from_fn(1, len, |_, j| z[j]));
            let (k, d) = net.eval_with_derivative(&mut tape, &vars, zv);
            let row = |v| {
                (0..len)
                    .map(|j| tape.value(v)[(0, j)])
                    .collect::<Vec<f64>>()
            };
            let (plain_k, plain_d) = net.plain(&z, true).expect("softplus has a plain path");
            assert_eq!(bits(&plain_k), bits(&row(k)), "seed {seed}, z {z:?}");
            assert_eq!(
                bits(&plain_d.unwrap()),
                bits(&row(d)),
                "seed {seed}, z {z:?}"
            );
            assert_eq!(net.plain(&z, false).unwrap().1, None);
            // Through the kappa set, as the plain filter calls it.
            let kappa = Kappa::Network(vec![net.clone()]);
            assert_eq!(bits(&kappa.value(0, &z)), bits(&row(k)));
            let (ek, ed) = kappa.eval(0, &z);
            assert_eq!((bits(&ek), bits(&ed)), (bits(&row(k)), bits(&row(d))));
        }
    }
    // Other activations stay on the tape.
    let tanh = ClassKNet::new(
        &[7, 7],
        MonotoneActivation::Tanh,
        1e-3,
        &mut StdRng::seed_from_u64(9),
    )
    .unwrap();
    assert!(tanh.plain(&[0.5], true).is_none());
}
