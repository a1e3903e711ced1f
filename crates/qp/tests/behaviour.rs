//! Infeasibility and relaxation, input validation and batches (the tape operation is in
//! `tape_op.rs`).

mod common;

use amcbf_qp::{
    Backend, BatchLayer, Par, ProblemError, QpLayer, QpProblem, QpSettings, QpStatus, RelaxRows,
    Relaxation, RelaxationError,
};
use common::random_feasible;
use faer::Mat;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn eye(n: usize, c: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { c } else { 0.0 })
}

/// `u_0 >= 2` inside the box `[-1, 1]^2`: infeasible.
fn infeasible() -> QpProblem {
    QpProblem::filter(
        &[0.5, 0.2],
        Mat::from_fn(1, 2, |_, j| if j == 0 { -1.0 } else { 0.0 }),
        vec![-2.0],
    )
    .unwrap()
    .with_box(vec![-1.0; 2], vec![1.0; 2])
    .unwrap()
}

#[test]
fn infeasible_is_a_status_and_the_relaxed_solve_has_positive_slack() {
    for backend in [Backend::Auto, Backend::Clarabel, Backend::Fast] {
        let mut layer = QpLayer::new(QpSettings {
            backend,
            ..QpSettings::default()
        })
        .unwrap();
        let p = infeasible();
        assert_eq!(layer.solve(&p).status, QpStatus::Infeasible, "{backend:?}");
        let r = layer.solve_relaxed(&p, &Relaxation::default());
        assert_eq!(r.status, QpStatus::Solved);
        assert!(r.relax_slack[0] > 0.9, "slack {:?}", r.relax_slack);
        assert!((r.u[0] - 1.0).abs() < 1e-9, "the box stays hard: {:?}", r.u);
        let o = layer.solve_or_relax(&p, &Relaxation::default());
        assert!(o.is_relaxed());
    }
    // Infeasible through the norm bound as well.
    let p = QpProblem::filter(
        &[0.0, 0.0],
        Mat::from_fn(1, 2, |_, j| if j == 0 { -1.0 } else { 0.0 }),
        vec![-2.0],
    )
    .unwrap()
    .with_norm_bound(1.0)
    .unwrap();
    let mut layer = QpLayer::default();
    assert_eq!(layer.solve(&p).status, QpStatus::Infeasible);
    let r = layer.solve_relaxed(&p, &Relaxation::default());
    assert!(r.relax_slack[0] > 0.9);
}

#[test]
fn relaxed_solve_is_differentiable() {
    // Gradient of w^T u* of the relaxed problem with respect to h and u_rl, by finite differences.
    let relax = Relaxation::new(RelaxRows::All, 1.0, 2.0).unwrap();
    let build = |u_rl: &[f64], h: f64| {
        QpProblem::filter(
            u_rl,
            Mat::from_fn(1, 2, |_, j| if j == 0 { -1.0 } else { -0.5 }),
            vec![h],
        )
        .unwrap()
        .with_box(vec![-1.0; 2], vec![1.0; 2])
        .unwrap()
    };
    let mut layer = QpLayer::default();
    let w = [0.7, -0.4];
    let value = |layer: &mut QpLayer, u_rl: &[f64], h: f64| {
        let s = layer.solve_relaxed(&build(u_rl, h), &relax);
        s.u[0] * w[0] + s.u[1] * w[1]
    };
    let (u_rl, h) = ([0.3, 0.9], -2.0);
    let p = build(&u_rl, h);
    let sol = layer.solve_relaxed(&p, &relax);
    assert!(sol.relax_slack[0] > 0.0);
    let g = layer.backward(&p, &sol, &w);
    let e = 1e-6;
    let fd_h = (value(&mut layer, &u_rl, h + e) - value(&mut layer, &u_rl, h - e)) / (2.0 * e);
    assert!((g.h[0] - fd_h).abs() < 1e-6, "dh {} vs {}", g.h[0], fd_h);
    for j in 0..2 {
        let (mut up, mut dn) = (u_rl, u_rl);
        up[j] += e;
        dn[j] -= e;
        // q = -2 u_rl, so dL/du_rl = -2 dL/dq.
        let fd = (value(&mut layer, &up, h) - value(&mut layer, &dn, h)) / (2.0 * e);
        assert!(
            (-2.0 * g.q[j] - fd).abs() < 1e-6,
            "du_rl[{j}] {} vs {fd}",
            -2.0 * g.q[j]
        );
    }
}

#[test]
fn each_invalid_input_has_its_typed_error() {
    let q = vec![0.0; 2];
    let g = Mat::zeros(0, 2);
    assert_eq!(
        QpProblem::new(Mat::zeros(0, 0), vec![], Mat::zeros(0, 0), vec![]).unwrap_err(),
        ProblemError::Empty
    );
    assert!(matches!(
        QpProblem::new(Mat::zeros(2, 3), q.clone(), g.clone(), vec![]),
        Err(ProblemError::Shape { part: "Q", .. })
    ));
    assert!(matches!(
        QpProblem::new(eye(2, 1.0), vec![0.0; 3], g.clone(), vec![]),
        Err(ProblemError::Shape { part: "q", .. })
    ));
    assert!(matches!(
        QpProblem::new(eye(2, 1.0), q.clone(), Mat::zeros(1, 3), vec![0.0]),
        Err(ProblemError::Shape { part: "G", .. })
    ));
    assert!(matches!(
        QpProblem::new(eye(2, 1.0), q.clone(), Mat::zeros(1, 2), vec![]),
        Err(ProblemError::Shape { part: "h", .. })
    ));
    assert!(matches!(
        QpProblem::new(eye(2, 1.0), vec![f64::NAN, 0.0], g.clone(), vec![]),
        Err(ProblemError::NonFinite { part: "q", .. })
    ));
    let mut bad_q = eye(2, 1.0);
    bad_q[(0, 1)] = f64::INFINITY;
    assert!(matches!(
        QpProblem::new(bad_q, q.clone(), g.clone(), vec![]),
        Err(ProblemError::NonFinite { part: "Q", .. })
    ));
    assert!(matches!(
        QpProblem::new(
            eye(2, 1.0),
            q.clone(),
            Mat::from_fn(1, 2, |_, _| f64::NAN),
            vec![0.0]
        ),
        Err(ProblemError::NonFinite { part: "G", .. })
    ));
    assert!(matches!(
        QpProblem::new(
            eye(2, 1.0),
            q.clone(),
            Mat::zeros(1, 2),
            vec![f64::NEG_INFINITY]
        ),
        Err(ProblemError::NonFinite { part: "h", .. })
    ));
    let mut asym = eye(2, 1.0);
    asym[(0, 1)] = 0.5;
    assert!(matches!(
        QpProblem::new(asym, q.clone(), g.clone(), vec![]),
        Err(ProblemError::NotSymmetric { i: 0, j: 1, .. })
    ));
    assert_eq!(
        QpProblem::new(eye(2, -1.0), q.clone(), g.clone(), vec![]).unwrap_err(),
        ProblemError::NotPositiveDefinite
    );
    let ok = QpProblem::new(eye(2, 1.0), q.clone(), g.clone(), vec![]).unwrap();
    assert!(matches!(
        ok.clone().with_box(vec![1.0, 0.0], vec![0.0, 1.0]),
        Err(ProblemError::BoundsCrossed { index: 0, .. })
    ));
    assert!(matches!(
        ok.clone().with_box(vec![0.0], vec![1.0, 1.0]),
        Err(ProblemError::Shape { part: "lower", .. })
    ));
    assert!(matches!(
        ok.clone().with_box(vec![0.0; 2], vec![f64::NAN, 1.0]),
        Err(ProblemError::NonFinite { part: "upper", .. })
    ));
    for r in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            ok.clone().with_norm_bound(r),
            Err(ProblemError::NormBound(_))
        ));
    }
    let half = QpProblem::from_parts(
        eye(2, 1.0),
        q.clone(),
        g.clone(),
        vec![],
        Some(vec![0.0; 2]),
        None,
        None,
    );
    assert_eq!(half.unwrap_err(), ProblemError::HalfBox { given: "lower" });
    // A relaxation is checked once, when made.
    assert_eq!(
        Relaxation::new(RelaxRows::All, 1e3, 0.0),
        Err(RelaxationError {
            name: "quadratic_penalty",
            need: "positive and finite",
            value: 0.0,
        })
    );
    let nan = Relaxation::new(RelaxRows::All, f64::NAN, 2.0).unwrap_err();
    assert_eq!(
        (nan.name, nan.need),
        ("linear_penalty", "non-negative and finite")
    );
    assert!(Relaxation::new(RelaxRows::Only(vec![0]), 0.0, 1.0).is_ok());
    // Read from a file, the same checks, with the key named.
    let err = serde_json::from_str::<Relaxation>(r#"{"quadratic_penalty": -1.0}"#).unwrap_err();
    assert!(err.to_string().contains("quadratic_penalty"), "{err}");
    let read: Relaxation = serde_json::from_str(r#"{"linear_penalty": 5.0}"#).unwrap();
    assert_eq!(read, Relaxation::new(RelaxRows::All, 5.0, 2.0).unwrap());
    // Messages name the part.
    let msg = QpProblem::new(eye(2, 1.0), q, Mat::zeros(1, 2), vec![])
        .unwrap_err()
        .to_string();
    assert!(msg.contains('h') && msg.contains("1x1"), "{msg}");
}

#[test]
fn batch_results_are_identical_on_one_and_two_threads() {
    let mut rng = StdRng::seed_from_u64(3);
    let problems: Vec<QpProblem> = (0..64)
        .map(|k| random_feasible(&mut rng, 3, 1 + k % 3, k % 2 == 0, k % 3 == 0).problem())
        .collect();
    let grads: Vec<Vec<f64>> = (0..64)
        .map(|_| (0..3).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    for backend in [Backend::Auto, Backend::Clarabel] {
        let settings = QpSettings {
            backend,
            ..QpSettings::default()
        };
        let one = BatchLayer::new(settings.clone(), Par::Serial).unwrap();
        let two = BatchLayer::new(settings, Par::threads(2)).unwrap();
        let (s1, s2) = (one.solve(&problems, None), two.solve(&problems, None));
        // Solve twice on the two-thread layer too: reuse must not change results.
        let s2b = two.solve(&problems, None);
        let (g1, g2) = (
            one.backward(&problems, &s1, &grads),
            two.backward(&problems, &s2, &grads),
        );
        for k in 0..64 {
            assert_eq!(s1[k].u, s2[k].u, "instance {k}");
            assert_eq!(s2[k].u, s2b[k].u, "instance {k} (second solve)");
            assert_eq!(g1[k], g2[k], "instance {k}");
        }
    }
}

/// On both sides of `PARALLEL_MIN_WORK_US` (small batches run on the calling thread, large ones
/// on the pool), every thread count gives the same bits.
#[test]
fn batches_below_and_above_the_parallel_threshold_agree_on_every_thread_count() {
    let mut rng = StdRng::seed_from_u64(4);
    for (backend, sizes) in [(Backend::Auto, [8, 1024]), (Backend::Clarabel, [4, 64])] {
        let settings = QpSettings {
            backend,
            ..QpSettings::default()
        };
        let layers: Vec<BatchLayer> = [1, 2, 3]
            .into_iter()
            .map(|t| BatchLayer::new(settings.clone(), Par::threads(t)).unwrap())
            .collect();
        for n in sizes {
            let problems: Vec<QpProblem> = (0..n)
                .map(|k| random_feasible(&mut rng, 3, 1 + k % 3, k % 2 == 0, k % 3 == 0).problem())
                .collect();
            let grads: Vec<Vec<f64>> = (0..n)
                .map(|_| (0..3).map(|_| rng.random_range(-1.0..1.0)).collect())
                .collect();
            let results: Vec<_> = layers
                .iter()
                .map(|l| {
                    let s = l.solve(&problems, None);
                    let g = l.backward(&problems, &s, &grads);
                    let u: Vec<Vec<u64>> = s
                        .iter()
                        .map(|s| s.u.iter().map(|v| v.to_bits()).collect())
                        .collect();
                    (u, g)
                })
                .collect();
            for (t, r) in results.iter().enumerate().skip(1) {
                assert!(
                    r.0 == results[0].0,
                    "{backend:?}, {n} problems, {} threads: u*",
                    t + 1
                );
                assert!(
                    r.1 == results[0].1,
                    "{backend:?}, {n} problems, {} threads: gradients",
                    t + 1
                );
            }
        }
    }
}

/// `u_rl = (1, 0.5)` filtered by `u_0 <= 0` (active: `u* = (0, 0.5)`).
fn one_active_row() -> QpProblem {
    QpProblem::filter(
        &[1.0, 0.5],
        Mat::from_fn(1, 2, |_, j| if j == 0 { 1.0 } else { 0.0 }),
        vec![0.0],
    )
    .unwrap()
}

#[test]
fn a_non_finite_upstream_gradient_or_an_unsolved_instance_gives_a_zero_gradient() {
    let mut layer = QpLayer::default();
    let p = one_active_row();
    let sol = layer.solve(&p);
    assert_eq!(sol.status, QpStatus::Solved);
    // With a finite upstream gradient the active row carries one.
    let g = layer.backward(&p, &sol, &[1.0, 1.0]);
    assert!(g.h[0].abs() > 0.1 && g.q[1].abs() > 0.1, "{g:?}");
    let is_zero = |g: &amcbf_qp::QpGradient| {
        g.q.iter().chain(&g.h).all(|&x| x == 0.0)
            && (0..2).all(|j| g.G[(0, j)] == 0.0 && (0..2).all(|i| g.Q[(i, j)] == 0.0))
    };
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let g = layer.backward(&p, &sol, &[1.0, bad]);
        assert!(is_zero(&g), "grad_u with {bad}: {g:?}");
    }
    // An infeasible instance solved without relaxation has no point to differentiate at.
    let p = infeasible();
    let sol = layer.solve(&p);
    assert_eq!(sol.status, QpStatus::Infeasible);
    let g = layer.backward(&p, &sol, &[1.0, 1.0]);
    assert!(is_zero(&g), "{g:?}");
    assert!(g
        .lower
        .unwrap()
        .iter()
        .chain(&g.upper.unwrap())
        .all(|&x| x == 0.0));
}

#[test]
fn dependent_active_rows_give_the_gradient_of_one_row() {
    // The row `u_0 <= 0` twice: both are active, the KKT matrix is singular, and the backward
    // pass solves it regularised. The gradient with respect to q equals that of the single row,
    // and the two rows share the single row's dL/dh between them. Clarabel (an interior-point
    // method) splits the multiplier between the two rows; the active-set backend would put it
    // on one.
    let mut layer = QpLayer::new(QpSettings {
        backend: Backend::Clarabel,
        ..QpSettings::default()
    })
    .unwrap();
    let single = one_active_row();
    let double = QpProblem::filter(
        &[1.0, 0.5],
        Mat::from_fn(2, 2, |_, j| if j == 0 { 1.0 } else { 0.0 }),
        vec![0.0, 0.0],
    )
    .unwrap();
    let w = [0.8, -0.3];
    let s1 = layer.solve(&single);
    let s2 = layer.solve(&double);
    assert!(
        s2.lambda.iter().all(|&l| l > 1e-3),
        "both rows active: {:?}",
        s2.lambda
    );
    let g1 = layer.backward(&single, &s1, &w);
    let g2 = layer.backward(&double, &s2, &w);
    assert!(g1.h[0].abs() > 0.1, "{g1:?}");
    for j in 0..2 {
        assert!(
            (g1.q[j] - g2.q[j]).abs() < 1e-6,
            "dq {:?} vs {:?}",
            g1.q,
            g2.q
        );
    }
    assert!(
        (g2.h[0] + g2.h[1] - g1.h[0]).abs() < 1e-6,
        "dh {:?} vs {:?}",
        g2.h,
        g1.h
    );
}

/// `BatchLayer::solve_into` and `BatchLayer::backward_into` give what `solve` and `backward`
/// give, bit for bit, on a batch of one shape with a box and a norm bound (fast path and
/// Clarabel, one and two threads, over an earlier batch's solutions), an infeasible instance
/// among them (zero gradient) and a relaxed one.
#[test]
fn flat_batch_gradients_match_the_per_instance_ones_bit_for_bit() {
    let mut rng = StdRng::seed_from_u64(5);
    let (n, m, len) = (3, 2, 300);
    let mut parts: Vec<_> = (0..len)
        .map(|_| random_feasible(&mut rng, n, m, true, true))
        .collect();
    // Q = 2 I for half of them (the fast path), and one instance made infeasible: row 0 asks
    // for more than the box allows.
    for p in parts.iter_mut().step_by(2) {
        p.Q = eye(n, 2.0);
    }
    parts[7].G = Mat::from_fn(m, n, |i, j| if i == 0 && j == 0 { -1.0 } else { 0.0 });
    parts[7].h = vec![-5.0, 1.0];
    let problems: Vec<QpProblem> = parts.iter().map(|p| p.problem()).collect();
    let grads_u: Vec<f64> = (0..len * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let per_instance: Vec<Vec<f64>> = grads_u.chunks(n).map(<[f64]>::to_vec).collect();
    let relax = Relaxation::new(RelaxRows::All, 10.0, 1.0).unwrap();
    for (backend, threads, relaxed) in [
        (Backend::Auto, 1, None),
        (Backend::Auto, 2, Some(&relax)),
        (Backend::Clarabel, 2, None),
    ] {
        let settings = QpSettings {
            backend,
            ..QpSettings::default()
        };
        let layer = BatchLayer::new(settings, Par::threads(threads)).unwrap();
        let solutions = layer.solve(&problems, relaxed);
        // Over the solutions of another batch (shorter, then longer): written over whole.
        let mut reused = layer.solve(&problems[..5], None);
        layer.solve_into(&problems, relaxed, &mut reused);
        assert_eq!(reused.len(), len);
        let grads = layer.backward(&problems, &solutions, &per_instance);
        let (mut dq, mut dg, mut dh) = (
            vec![1.0; len * n],
            vec![1.0; len * m * n],
            vec![1.0; len * m],
        );
        let (mut dl, mut du, mut dr) = (vec![1.0; len * n], vec![1.0; len * n], vec![1.0; len]);
        layer.backward_into(
            &problems,
            &reused,
            &grads_u,
            amcbf_qp::BatchGradients {
                q: &mut dq,
                G: &mut dg,
                h: &mut dh,
                lower: Some(&mut dl),
                upper: Some(&mut du),
                norm_bound: Some(&mut dr),
            },
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for k in 0..len {
            let (s, g) = (&solutions[k], &grads[k]);
            let at = format!("{backend:?}, {threads} threads, instance {k}");
            assert_eq!(bits(&s.u), bits(&reused[k].u), "{at}: u");
            assert_eq!(s.status, reused[k].status, "{at}: status");
            assert_eq!(bits(&g.q), bits(&dq[k * n..(k + 1) * n]), "{at}: q");
            let g_rows: Vec<f64> = (0..m)
                .flat_map(|i| (0..n).map(move |j| (i, j)))
                .map(|(i, j)| g.G[(i, j)])
                .collect();
            assert_eq!(
                bits(&g_rows),
                bits(&dg[k * m * n..(k + 1) * m * n]),
                "{at}: G"
            );
            assert_eq!(bits(&g.h), bits(&dh[k * m..(k + 1) * m]), "{at}: h");
            assert_eq!(
                bits(g.lower.as_ref().unwrap()),
                bits(&dl[k * n..(k + 1) * n]),
                "{at}: lower"
            );
            assert_eq!(
                bits(g.upper.as_ref().unwrap()),
                bits(&du[k * n..(k + 1) * n]),
                "{at}: upper"
            );
            assert_eq!(
                g.norm_bound.unwrap().to_bits(),
                dr[k].to_bits(),
                "{at}: norm bound"
            );
        }
        let infeasible = &reused[7];
        match relaxed {
            None => {
                assert!(!infeasible.status.has_solution());
                assert!(dq[7 * n..8 * n].iter().all(|v| *v == 0.0), "zero gradient");
            }
            Some(_) => assert!(infeasible.is_relaxed(), "instance 7 solved relaxed"),
        }
        assert!(dq.iter().any(|v| *v != 0.0) && dr.iter().any(|v| *v != 0.0));
    }
}

/// `QpProblem::set_parts` makes the problem `from_parts` builds from the same parts, over a
/// problem of another shape; on bad parts it names them and leaves the problem unchanged.
#[test]
fn set_parts_refills_a_problem_and_leaves_it_unchanged_on_bad_parts() {
    let mut rng = StdRng::seed_from_u64(6);
    let small = random_feasible(&mut rng, 2, 1, false, false);
    let big = random_feasible(&mut rng, 4, 3, true, true);
    let mut p = small.problem();
    let (l, u) = big.bounds.clone().unwrap();
    p.set_parts(
        big.Q.as_ref(),
        &big.q,
        big.G.as_ref(),
        &big.h,
        Some(&l),
        Some(&u),
        big.r,
    )
    .unwrap();
    let want = big.problem();
    assert_eq!(
        (p.Q(), p.q(), p.G(), p.h()),
        (want.Q(), want.q(), want.G(), want.h())
    );
    assert_eq!(
        (p.bounds(), p.norm_bound()),
        (want.bounds(), want.norm_bound())
    );
    // And back to the small one: the box and the norm bound go.
    p.set_parts(
        small.Q.as_ref(),
        &small.q,
        small.G.as_ref(),
        &small.h,
        None,
        None,
        None,
    )
    .unwrap();
    assert_eq!(
        (p.n(), p.m(), p.bounds(), p.norm_bound()),
        (2, 1, None, None)
    );
    let before = p.clone();
    let mut bad_q = small.Q.clone();
    bad_q[(0, 0)] = -3.0;
    let nan_q = [f64::NAN, 0.0];
    let crossed = ([1.0, 0.0], [0.0, 1.0]);
    let cases: [(Result<(), ProblemError>, &str); 5] = [
        (
            p.clone().set_parts(
                bad_q.as_ref(),
                &small.q,
                small.G.as_ref(),
                &small.h,
                None,
                None,
                None,
            ),
            "positive definite",
        ),
        (
            p.clone().set_parts(
                small.Q.as_ref(),
                &nan_q,
                small.G.as_ref(),
                &small.h,
                None,
                None,
                None,
            ),
            "q",
        ),
        (
            p.clone().set_parts(
                small.Q.as_ref(),
                &small.q,
                small.G.as_ref(),
                &[0.0, 1.0],
                None,
                None,
                None,
            ),
            "h",
        ),
        (
            p.clone().set_parts(
                small.Q.as_ref(),
                &small.q,
                small.G.as_ref(),
                &small.h,
                Some(&crossed.0),
                Some(&crossed.1),
                None,
            ),
            "lower",
        ),
        (
            p.clone().set_parts(
                small.Q.as_ref(),
                &small.q,
                small.G.as_ref(),
                &small.h,
                Some(&[0.0, 0.0]),
                None,
                None,
            ),
            "lower",
        ),
    ];
    for (result, names) in cases {
        let e = result.expect_err(names).to_string();
        assert!(e.contains(names), "{e:?} should name {names}");
    }
    for (q, r) in [(&nan_q[..], None), (&small.q[..], Some(-1.0))] {
        let mut after = p.clone();
        assert!(after
            .set_parts(
                small.Q.as_ref(),
                q,
                small.G.as_ref(),
                &small.h,
                None,
                None,
                r
            )
            .is_err());
        assert_eq!(
            (after.q(), after.norm_bound()),
            (before.q(), before.norm_bound()),
            "unchanged"
        );
    }
    // A Q that is not positive definite is refused even when the rest is the problem's own.
    assert!(p
        .set_parts(
            bad_q.as_ref(),
            &small.q,
            small.G.as_ref(),
            &small.h,
            None,
            None,
            None
        )
        .is_err());
    assert_eq!(p.Q(), before.Q());
}

/// Settings out of range are refused once, when the layer is built, naming the setting and its
/// value; the defaults pass.
#[test]
fn bad_settings_are_refused_when_the_layer_is_built_naming_the_setting() {
    assert!(QpSettings::default().check().is_ok());
    for (settings, words) in [
        (
            QpSettings {
                max_iter: 0,
                ..QpSettings::default()
            },
            "QP setting max_iter = 0",
        ),
        (
            QpSettings {
                tolerance: f64::NAN,
                ..QpSettings::default()
            },
            "QP setting tolerance = NaN",
        ),
        (
            QpSettings {
                tolerance: -1e-9,
                ..QpSettings::default()
            },
            "tolerance = -0.000000001: must be finite in (0, 1)",
        ),
        (
            QpSettings {
                active_tol: 2.0,
                ..QpSettings::default()
            },
            "QP setting active_tol = 2",
        ),
    ] {
        let e = QpLayer::new(settings.clone()).err().expect("refused");
        assert!(e.to_string().contains(words), "{e}");
        let e = BatchLayer::new(settings.clone(), Par::threads(2))
            .err()
            .expect("refused");
        assert!(e.to_string().contains(words), "{e}");
        assert!(BatchLayer::serial(settings).is_err());
    }
}
