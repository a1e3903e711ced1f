//! The discrete-time CBF function `kappa(z) = gamma(z) z / dt`: zero at zero and inside the
//! sector `(0, 1 / dt)` for every weight value, its derivative against finite differences, its
//! weight gradients, and its start at a linear gain.

use amcbf_nets::{ClassK, DiscreteClassK, Kappa, NetsError, Params};
use amcbf_tape::{check_gradients, Mat, Tape};
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const DT: f64 = 0.1;

/// A network with weights spread well beyond the initial range, signs included.
fn random_net(seed: u64) -> DiscreteClassK {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut f = DiscreteClassK::new(&[7, 7], DT, &mut rng).unwrap();
    for p in f.params_mut() {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                p[(i, j)] = rng.random_range(-3.0..3.0);
            }
        }
    }
    f
}

proptest! {
    #![proptest_config(ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(1),
        ..ProptestConfig::with_cases(64)
    })]

    #[test]
    fn zero_at_zero_and_inside_the_sector_for_any_weights(seed in any::<u64>(), z in -50.0f64..50.0) {
        let f = random_net(seed);
        let v = f.values(&[0.0, z]);
        prop_assert_eq!(v[0], 0.0);
        if z != 0.0 {
            let ratio = v[1] / z;
            // gamma in (0, 1); at |z| of tens its sigmoid can round to 0 or 1 only far out, so the
            // closed sector is what rounding allows.
            prop_assert!((0.0..=1.0 / DT).contains(&ratio), "kappa({z})/z = {ratio}");
        }
        let g = f.gamma(&[z]);
        prop_assert!((0.0..=1.0).contains(&g[0]), "gamma = {}", g[0]);
    }

    #[test]
    fn kappa_z_matches_finite_differences(seed in any::<u64>(), z in -5.0f64..5.0) {
        let f = random_net(seed);
        let mut tape = Tape::inference();
        let vars = f.bind(&mut tape);
        let zv = tape.constant(Mat::from_fn(1, 1, |_, _| z));
        let (k, kz) = f.eval_with_derivative(&mut tape, &vars, zv);
        let e = 1e-6;
        let v = f.values(&[z + e, z - e, z]);
        let fd = (v[0] - v[1]) / (2.0 * e);
        let an = tape.value(kz)[(0, 0)];
        prop_assert!((an - fd).abs() < 1e-6 * (1.0 + fd.abs()), "kappa' {an} vs {fd}");
        // kappa alone is the same bits as beside its derivative.
        prop_assert_eq!(tape.value(k)[(0, 0)].to_bits(), v[2].to_bits());
    }

    #[test]
    fn weight_gradients_of_kappa_and_kappa_z(seed in any::<u64>()) {
        let f = random_net(seed);
        let z = Mat::from_fn(1, 4, |_, j| -2.0 + 1.3 * j as f64);
        let w = [0.7, -0.2, 1.1, 0.4];
        let check = check_gradients(f.params(), 1e-5, |t, vars| {
            let zv = t.constant(z.clone());
            let (k, kz) = f.eval_with_derivative(t, vars, zv);
            let wk = t.constant(Mat::from_fn(1, 4, |_, j| w[j]));
            let a = t.mul(k, wk);
            let b = t.mul(kz, kz);
            let s = t.add(a, b);
            t.sum(s)
        });
        prop_assert!(check.max_rel_error < 1e-4, "{check:?}");
    }
}

/// Started at a gain, the function is that linear function (to rounding) with slope `gain`
/// everywhere; a gain at or beyond `1 / dt`, or not positive, is refused by name.
#[test]
fn a_started_function_is_the_linear_gain_and_the_limit_is_one_over_dt() {
    let mut rng = StdRng::seed_from_u64(3);
    let f = DiscreteClassK::new(&[7, 7], DT, &mut rng)
        .unwrap()
        .starting_at(5.0)
        .unwrap();
    let z: Vec<f64> = (-20..=20).map(|i| i as f64 * 0.25).collect();
    let k = Kappa::Discrete(vec![f]);
    let (v, d) = k.eval(0, &z);
    for ((z, v), d) in z.iter().zip(&v).zip(&d) {
        assert!(
            (v - 5.0 * z).abs() <= 1e-12 * (1.0 + z.abs()),
            "kappa({z}) = {v}"
        );
        assert!((d - 5.0).abs() <= 1e-12, "kappa'({z}) = {d}");
    }
    assert!(k.is_learned() && !k.tensors().is_empty());
    for bad in [10.0, 12.0, 0.0, -1.0, f64::NAN] {
        let err = DiscreteClassK::new(&[7], DT, &mut rng)
            .unwrap()
            .starting_at(bad)
            .unwrap_err();
        assert!(
            matches!(&err, NetsError::Config(m) if m.contains("(0, 1)")),
            "{bad}: {err}"
        );
    }
    assert!(DiscreteClassK::new(&[7], 0.0, &mut rng).is_err());
    assert!(DiscreteClassK::new(&[], DT, &mut rng).is_err());
}
