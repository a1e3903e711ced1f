//! Property tests over random feasible instances: KKT residuals, gradients against central
//! finite differences, and the fast path against Clarabel.

mod common;

use amcbf_qp::{Backend, QpLayer, QpProblem, QpSettings, QpStatus, SolvedBy};
use common::{kkt_residual, objective, random_feasible, settings_clarabel, Parts};
use faer::Mat;
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const EPS: f64 = 1e-6;

fn fd(layer: &mut QpLayer, parts: &Parts, w: &[f64], perturb: impl Fn(&mut Parts, f64)) -> f64 {
    let mut up = parts.clone();
    perturb(&mut up, EPS);
    let mut down = parts.clone();
    perturb(&mut down, -EPS);
    (objective(layer, &up, w) - objective(layer, &down, w)) / (2.0 * EPS)
}

fn close(analytic: f64, numeric: f64, what: &str) -> Result<(), TestCaseError> {
    let err = (analytic - numeric).abs() / (1.0 + numeric.abs());
    prop_assert!(
        err < 1e-5,
        "{what}: analytic {analytic} vs finite difference {numeric}"
    );
    Ok(())
}

proptest! {
    // A fixed seed: the same cases on every run (and in CI), like every other generator here.
    #![proptest_config(ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(3),
        ..ProptestConfig::with_cases(200)
    })]

    #[test]
    fn kkt_residuals_are_small(seed in any::<u64>(), n in 2usize..7, m in 0usize..6, with_box in any::<bool>(), with_norm in any::<bool>()) {
        let mut rng = StdRng::seed_from_u64(seed);
        let parts = random_feasible(&mut rng, n, m, with_box, with_norm);
        let p = parts.problem();
        for settings in [settings_clarabel(), QpSettings::default()] {
            let sol = QpLayer::new(settings).solve(&p);
            prop_assert_eq!(sol.status, QpStatus::Solved);
            let res = kkt_residual(&p, &sol);
            prop_assert!(res < 1e-7, "KKT residual {} ({:?})", res, sol.solved_by);
        }
    }

    #[test]
    fn gradients_match_finite_differences(seed in any::<u64>(), n in 2usize..7, m in 0usize..6, with_box in any::<bool>(), with_norm in any::<bool>()) {
        let mut rng = StdRng::seed_from_u64(seed);
        let parts = random_feasible(&mut rng, n, m, with_box, with_norm);
        let p = parts.problem();
        let mut layer = QpLayer::new(settings_clarabel());
        let sol = layer.solve(&p);
        prop_assert_eq!(sol.status, QpStatus::Solved);
        // Away from degenerate points: every row clearly active or clearly slack.
        let weak = (0..sol.lambda.len()).any(|i| sol.lambda[i] < 1e-4 && sol.slack[i] < 1e-4);
        let nu = sol.u.iter().map(|v| v * v).sum::<f64>().sqrt();
        let weak_norm = parts.r.is_some_and(|r| sol.mu < 1e-4 && r - nu < 1e-4);
        prop_assume!(!weak && !weak_norm);
        let w: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let g = layer.backward(&p, &sol, &w);
        for i in 0..n {
            close(g.q[i], fd(&mut layer, &parts, &w, |x, e| x.q[i] += e), "q")?;
            for j in 0..n {
                // Q stays symmetric: perturb (i, j) and (j, i) together.
                let numeric = fd(&mut layer, &parts, &w, |x, e| {
                    x.Q[(i, j)] += e;
                    if i != j { x.Q[(j, i)] += e; }
                });
                let analytic = if i == j { g.Q[(i, i)] } else { 2.0 * g.Q_sym[(i, j)] };
                close(analytic, numeric, "Q")?;
            }
        }
        for i in 0..m {
            close(g.h[i], fd(&mut layer, &parts, &w, |x, e| x.h[i] += e), "h")?;
            for j in 0..n {
                close(g.G[(i, j)], fd(&mut layer, &parts, &w, |x, e| x.G[(i, j)] += e), "G")?;
            }
        }
        if with_box {
            let (gl, gu) = (g.lower.clone().unwrap(), g.upper.clone().unwrap());
            for j in 0..n {
                close(gl[j], fd(&mut layer, &parts, &w, |x, e| x.bounds.as_mut().unwrap().0[j] += e), "lower")?;
                close(gu[j], fd(&mut layer, &parts, &w, |x, e| x.bounds.as_mut().unwrap().1[j] += e), "upper")?;
            }
        }
        if with_norm {
            let numeric = fd(&mut layer, &parts, &w, |x, e| *x.r.as_mut().unwrap() += e);
            close(g.norm_bound.unwrap(), numeric, "norm_bound")?;
        }
    }
}

/// A random CBF filter instance: `Q = c I`, a few rows through an interior point, box and/or norm.
fn filter_instance(rng: &mut StdRng) -> QpProblem {
    let n = rng.random_range(2..=6);
    let m = rng.random_range(0..=4);
    let c = rng.random_range(0.5..4.0);
    let u_f: Vec<f64> = (0..n).map(|_| rng.random_range(-0.4..0.4)).collect();
    let q = (0..n).map(|_| rng.random_range(-6.0..6.0)).collect();
    let g = Mat::from_fn(m, n, |_, _| rng.random_range(-2.0..2.0));
    let h = (0..m)
        .map(|i| (0..n).map(|j| g[(i, j)] * u_f[j]).sum::<f64>() + rng.random_range(0.01..1.0))
        .collect();
    let mut p = QpProblem::new(
        Mat::from_fn(n, n, |i, j| if i == j { c } else { 0.0 }),
        q,
        g,
        h,
    )
    .unwrap();
    let kind = rng.random_range(0..3);
    if kind != 1 {
        p = p.with_box(vec![-1.0; n], vec![1.0; n]).unwrap();
    }
    if kind != 0 {
        let nf = u_f.iter().map(|v| v * v).sum::<f64>().sqrt();
        p = p.with_norm_bound(nf + rng.random_range(0.05..1.5)).unwrap();
    }
    p
}

#[test]
fn fast_path_agrees_with_clarabel_on_10000_filter_instances() {
    let mut rng = StdRng::seed_from_u64(20261214);
    let mut fast = QpLayer::new(QpSettings {
        backend: Backend::Fast,
        ..QpSettings::default()
    });
    let mut clarabel = QpLayer::new(settings_clarabel());
    let mut worst = 0.0f64;
    for k in 0..10_000 {
        let p = filter_instance(&mut rng);
        let (a, b) = (fast.solve(&p), clarabel.solve(&p));
        assert_eq!(
            a.solved_by,
            SolvedBy::Fast,
            "instance {k}: fast path fell back"
        );
        assert_eq!(
            (a.status, b.status),
            (QpStatus::Solved, QpStatus::Solved),
            "instance {k}"
        );
        let d =
            a.u.iter()
                .zip(&b.u)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        worst = worst.max(d);
        assert!(
            d < 1e-7,
            "instance {k}: fast and Clarabel differ by {d} (KKT residuals {:e} fast, {:e} Clarabel, polished {}; mu {} vs {}, active {:?} vs {:?}): {p:?}",
            kkt_residual(&p, &a),
            kkt_residual(&p, &b),
            b.polished,
            a.mu,
            b.mu,
            a.active,
            b.active
        );
    }
    eprintln!("largest |u_fast - u_clarabel| over 10,000 instances: {worst:e}");
}

#[test]
fn fast_path_gradient_equals_clarabel_path_gradient() {
    let mut rng = StdRng::seed_from_u64(99);
    let mut fast = QpLayer::new(QpSettings::default());
    let mut clarabel = QpLayer::new(settings_clarabel());
    for _ in 0..500 {
        let p = filter_instance(&mut rng);
        let (a, b) = (fast.solve(&p), clarabel.solve(&p));
        let w: Vec<f64> = (0..p.n()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (ga, gb) = (fast.backward(&p, &a, &w), clarabel.backward(&p, &b, &w));
        let weak = (0..a.lambda.len()).any(|i| a.lambda[i] < 1e-6 && a.slack[i] < 1e-6);
        if weak {
            continue;
        }
        for j in 0..p.n() {
            assert!(
                (ga.q[j] - gb.q[j]).abs() < 1e-6,
                "dq {} vs {}",
                ga.q[j],
                gb.q[j]
            );
        }
    }
}
