//! The contextual class-K function of `amcbf-ctx`, `kappa(z; c) = g(c) k(z)`: on a grid of
//! contexts and for gates and networks far from their start, strictly increasing in `z`, zero at
//! `z = 0` and within the slope bound for every context; its start at the linear gain for every
//! context; the gate's weight gradients against finite differences.

use amcbf_nets::{ContextGate, Kappa, NetsError, NetworkSpec, Params};
use amcbf_tape::{check_gradients, Mat};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const BOUND: f64 = 5.0;

fn spec(gains: &[f64]) -> NetworkSpec<'_> {
    NetworkSpec {
        hidden: &[7, 7],
        eps: 1e-3,
        max_slope: Some(BOUND),
        start_gains: Some(gains),
    }
}

/// A contextual set of two functions whose every weight (networks and gate) is redrawn in
/// `[-3, 3]`, signs included.
fn scrambled(seed: u64) -> Kappa {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut k = Kappa::contextual(2, &spec(&[1.0, 1.0]), 0.75, &mut rng).unwrap();
    for p in k.tensors_mut() {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                p[(i, j)] = rng.random_range(-3.0..3.0);
            }
        }
    }
    k
}

#[test]
fn increasing_in_h_zero_at_zero_and_bounded_on_a_grid_of_contexts() {
    let z: Vec<f64> = (-40..=40).map(|i| i as f64 * 0.1).collect();
    let contexts: Vec<f64> = (-12..=12).map(|i| i as f64 * 0.5).collect();
    for seed in 0..8 {
        let k = scrambled(seed);
        let last = k.len() - 1;
        let gate = k.gate().expect("a contextual set has a gate").clone();
        let mut spread = (f64::INFINITY, 0.0f64);
        for &c in &contexts {
            let g = gate.values(&[c])[0];
            assert!(g > 0.0 && g < 1.0, "seed {seed}: g({c}) = {g}");
            spread = (spread.0.min(g), spread.1.max(g));
            let v = k.value_in(last, &z, &vec![c; z.len()]);
            let at_zero = k.value_in(last, &[0.0], &[c])[0];
            assert_eq!(at_zero, 0.0, "seed {seed}: kappa(0; {c}) = {at_zero}");
            for w in v.windows(2).zip(z.windows(2)) {
                let ((a, b), (za, zb)) = ((w.0[0], w.0[1]), (w.1[0], w.1[1]));
                assert!(
                    b > a,
                    "seed {seed}, c = {c}: kappa({zb}) = {b} <= kappa({za}) = {a}"
                );
                let slope = (b - a) / (zb - za);
                assert!(
                    slope <= BOUND * (1.0 + 1e-12),
                    "seed {seed}, c = {c}: slope {slope}"
                );
            }
        }
        // The context matters: a scrambled gate is not constant over the grid.
        assert!(spread.1 - spread.0 > 1e-3, "seed {seed}: gate {spread:?}");
        // The inner function (alpha_1 of a HOCBF) takes no context.
        let inner = k.value(0, &z);
        assert_eq!(inner, k.value_in(0, &z, &vec![3.0; z.len()]));
    }
}

#[test]
fn starts_at_the_linear_gains_for_every_context() {
    let mut rng = StdRng::seed_from_u64(4);
    let k = Kappa::contextual(2, &spec(&[2.0, 3.0]), 0.75, &mut rng).unwrap();
    let z = [-1e-7, 1e-7];
    for c in [-4.0, 0.0, 0.3, 9.0] {
        for (i, gain) in [(0, 2.0), (1, 3.0)] {
            let v = k.value_in(i, &z, &[c, c]);
            let slope = (v[1] - v[0]) / 2e-7;
            assert!((slope - gain).abs() < 1e-6, "kappa_{i}'(0; {c}) = {slope}");
        }
    }
    assert!(k.is_learned());
    // A gain the gate's start lifts above the bound is refused by name.
    let err = Kappa::contextual(1, &spec(&[4.0]), 0.75, &mut rng).unwrap_err();
    assert!(
        matches!(&err, NetsError::Config(m) if m.contains("max_slope")),
        "{err}"
    );
    for bad in [0.0, 1.0, -0.5, f64::NAN] {
        let err = ContextGate::new(&[4], bad, &mut rng).unwrap_err();
        assert!(
            matches!(&err, NetsError::Config(m) if m.contains("(0, 1)")),
            "{bad}: {err}"
        );
    }
}

#[test]
fn gate_gradients_match_finite_differences() {
    let k = scrambled(11);
    let gate = k.gate().unwrap().clone();
    let c = Mat::from_fn(1, 5, |_, j| -2.0 + 1.1 * j as f64);
    let w = [0.7, -0.2, 1.1, 0.4, -0.9];
    let check = check_gradients(gate.params(), 1e-6, |t, vars| {
        let cv = t.constant(c.clone());
        let g = gate.on_tape(t, vars, cv);
        let wg = t.constant(Mat::from_fn(1, 5, |_, j| w[j]));
        let s = t.mul(g, wg);
        t.sum(s)
    });
    assert!(check.max_rel_error < 1e-5, "{check:?}");
}
