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
            let sol = QpLayer::new(settings).unwrap().solve(&p);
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
        let mut layer = QpLayer::new(settings_clarabel()).unwrap();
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
    })
    .unwrap();
    let mut clarabel = QpLayer::new(settings_clarabel()).unwrap();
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
    let mut fast = QpLayer::default();
    let mut clarabel = QpLayer::new(settings_clarabel()).unwrap();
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

/// A random infeasible filter instance in the relaxed fast path's scope: `Q = 2 I` (the default
/// relaxation's quadratic penalty, so the relaxed problem keeps `Q = c I`), a norm bound (with
/// a box in half of them) and some rows that no point of the ball satisfies.
fn infeasible_instance(rng: &mut StdRng) -> QpProblem {
    let n = rng.random_range(2..=3);
    let m = rng.random_range(1..=5);
    let r = rng.random_range(0.3..1.5);
    let q = (0..n).map(|_| rng.random_range(-6.0..6.0)).collect();
    let g = Mat::from_fn(m, n, |_, _| rng.random_range(-2.0..2.0));
    let h = (0..m)
        .map(|i| {
            let norm = (0..n).map(|j| g[(i, j)] * g[(i, j)]).sum::<f64>().sqrt();
            // Row 0 misses the ball; the others may or may not.
            let reach = if i == 0 { -1.0 } else { 1.0 };
            reach * norm * r * rng.random_range(1.05..2.0) * f64::from(i == 0)
                + rng.random_range(-0.5..1.0) * f64::from(i != 0)
        })
        .collect();
    let mut p = QpProblem::new(
        Mat::from_fn(n, n, |i, j| if i == j { 2.0 } else { 0.0 }),
        q,
        g,
        h,
    )
    .unwrap()
    .with_norm_bound(r)
    .unwrap();
    if rng.random_bool(0.5) {
        p = p.with_box(vec![-1.0; n], vec![1.0; n]).unwrap();
    }
    p
}

#[test]
fn relaxed_solves_with_a_norm_bound_take_the_fast_path_and_agree_with_clarabel() {
    use amcbf_qp::Relaxation;
    let mut rng = StdRng::seed_from_u64(20261222);
    let relax = Relaxation::default();
    let mut fast = QpLayer::default();
    let mut clarabel = QpLayer::new(settings_clarabel()).unwrap();
    let (mut worst_u, mut worst_dq, mut checked) = (0.0f64, 0.0f64, 0);
    for k in 0..3_000 {
        let p = infeasible_instance(&mut rng);
        assert_eq!(fast.solve(&p).status, QpStatus::Infeasible, "instance {k}");
        let (a, b) = (
            fast.solve_relaxed(&p, &relax),
            clarabel.solve_relaxed(&p, &relax),
        );
        assert_eq!(
            a.solved_by,
            SolvedBy::Fast,
            "instance {k}: fell back: {p:?}"
        );
        assert_eq!(
            (a.status, b.status),
            (QpStatus::Solved, QpStatus::Solved),
            "instance {k}"
        );
        let gap = |x: &[f64], y: &[f64]| {
            x.iter()
                .zip(y)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        };
        let d = gap(&a.u, &b.u).max(gap(&a.relax_slack, &b.relax_slack));
        worst_u = worst_u.max(d);
        assert!(
            d < 1e-7,
            "instance {k}: u or slack differ by {d}: fast {:?} {:?} mu {}, Clarabel {:?} {:?} mu {}: {p:?}",
            a.u, a.relax_slack, a.mu, b.u, b.relax_slack, b.mu
        );
        assert!(
            (a.mu - b.mu).abs() < 1e-6 * (1.0 + b.mu),
            "instance {k}: mu {} vs {}",
            a.mu,
            b.mu
        );
        // The gradient through the relaxed solution, where no row is weakly active.
        let weak = (0..a.lambda.len()).any(|i| a.lambda[i] < 1e-6 && a.slack[i] < 1e-6)
            || a.relax_slack.iter().any(|&s| s > 0.0 && s < 1e-6)
            || (a.mu < 1e-6 && a.norm_active);
        if weak {
            continue;
        }
        let w: Vec<f64> = (0..p.n()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (ga, gb) = (fast.backward(&p, &a, &w), clarabel.backward(&p, &b, &w));
        let dq = gap(&ga.q, &gb.q).max(gap(&ga.h, &gb.h));
        worst_dq = worst_dq.max(dq);
        assert!(
            dq < 1e-5,
            "instance {k}: dq/dh {:?} {:?} vs {:?} {:?}",
            ga.q,
            ga.h,
            gb.q,
            gb.h
        );
        checked += 1;
    }
    assert!(checked > 1_000, "only {checked} gradients compared");
    eprintln!("relaxed, norm-bounded: largest |fast - Clarabel| u/slack {worst_u:e}, dq/dh {worst_dq:e} ({checked} gradients)");
}

/// A random filter instance near the edge of feasibility: `Q = 2 I`, a box and/or a norm bound,
/// and rows whose right-hand sides put the polyhedron just inside or just outside the box or ball
/// (`edge` scales how far: 0 makes some rows meet the set at one point).
fn edge_instance(rng: &mut StdRng, edge: f64) -> QpProblem {
    let n = rng.random_range(2..=3);
    let m = rng.random_range(1..=5);
    let q = (0..n).map(|_| rng.random_range(-6.0..6.0)).collect();
    let g: Mat<f64> = Mat::from_fn(m, n, |_, _| rng.random_range(-2.0..2.0));
    let with_norm = rng.random_bool(0.5);
    let r = rng.random_range(0.3..1.5);
    // The least a . u over the set: the ball's -r ||a||, else the box [-1, 1]^n's -||a||_1.
    let h = (0..m)
        .map(|i| {
            let least = if with_norm {
                -r * (0..n).map(|j| g[(i, j)].powi(2)).sum::<f64>().sqrt()
            } else {
                -(0..n).map(|j| g[(i, j)].abs()).sum::<f64>()
            };
            least
                + edge * rng.random_range(-1.0..1.0)
                + rng.random_range(0.0..1.0) * f64::from(i > 0)
        })
        .collect();
    let p = QpProblem::new(
        Mat::from_fn(n, n, |i, j| if i == j { 2.0 } else { 0.0 }),
        q,
        g,
        h,
    )
    .unwrap();
    if with_norm {
        p.with_norm_bound(r).unwrap()
    } else {
        p.with_box(vec![-1.0; n], vec![1.0; n]).unwrap()
    }
}

#[test]
fn certified_infeasibility_verdicts_agree_with_clarabel_and_uncertain_ones_go_to_it() {
    let mut rng = StdRng::seed_from_u64(20261223);
    let mut auto = QpLayer::default();
    let mut clarabel = QpLayer::new(settings_clarabel()).unwrap();
    // Far from the edge every infeasible verdict is certified by its multipliers alone.
    let (mut infeasible, mut certified) = (0, 0);
    for k in 0..3_000 {
        let p = infeasible_instance(&mut rng);
        let a = auto.solve(&p);
        assert_eq!(a.status, QpStatus::Infeasible, "instance {k}");
        infeasible += 1;
        certified += usize::from(a.solved_by == SolvedBy::Fast);
    }
    assert_eq!(
        certified, infeasible,
        "every clearly infeasible verdict is certified"
    );
    // Near the edge: a certified verdict is always Clarabel's too, and those it cannot certify
    // are Clarabel's to decide.
    let (mut at_edge, mut by_clarabel, mut unsure) = (0, 0, 0);
    for &edge in &[1e-3, 1e-7, 1e-11, 0.0] {
        for k in 0..2_000 {
            let p = edge_instance(&mut rng, edge);
            let a = auto.solve(&p);
            let b = clarabel.solve(&p);
            if a.status == QpStatus::Infeasible && a.solved_by == SolvedBy::Fast {
                // Clarabel may stop short of a verdict this close (its iteration limit); it
                // must never find a point.
                assert!(
                    !b.status.has_solution(),
                    "edge {edge:e}, instance {k}: certified infeasible, Clarabel says {:?} at {:?}: {p:?}",
                    b.status,
                    b.u
                );
                unsure += usize::from(b.status != QpStatus::Infeasible);
                at_edge += 1;
            } else if a.solved_by == SolvedBy::Clarabel {
                by_clarabel += 1;
            }
        }
    }
    assert!(
        at_edge > 500,
        "only {at_edge} certified verdicts near the edge"
    );
    assert!(
        by_clarabel > 0,
        "no verdict near the edge was left to Clarabel"
    );
    eprintln!("certified near the edge: {at_edge} ({unsure} where Clarabel gave no verdict); left to Clarabel: {by_clarabel}");
}
