//! `amcbf-qp` as a user who depends on nothing else would use it: a batch of CBF filter
//! instances on a `BatchLayer`, the gradient of a loss through them, and an infeasible instance
//! as a status (and its relaxed solve).

use amcbf_qp::{BatchLayer, Par, QpLayer, QpProblem, QpSettings, QpStatus, Relaxation};
use faer::Mat;

/// `min ||u - u_rl||^2 s.t. a^T u >= b`: the problem and, with the half-plane active, its
/// closed-form solution `u* = u_rl + (b - a^T u_rl) a / |a|^2`.
fn half_plane(u_rl: [f64; 3], a: [f64; 3], b: f64) -> (QpProblem, [f64; 3]) {
    let g = Mat::from_fn(1, 3, |_, j| -a[j]);
    let problem = QpProblem::filter(&u_rl, g, vec![-b]).unwrap();
    let norm2: f64 = a.iter().map(|v| v * v).sum();
    let gap = b - a.iter().zip(&u_rl).map(|(x, y)| x * y).sum::<f64>();
    let step = gap.max(0.0) / norm2;
    (problem, [0, 1, 2].map(|j| u_rl[j] + step * a[j]))
}

#[test]
fn a_batch_of_filter_instances_and_its_gradient_match_the_closed_form() {
    let instances: Vec<([f64; 3], [f64; 3], f64)> = (0..64)
        .map(|k| {
            let t = k as f64 / 64.0;
            (
                [0.3 - t, -0.2 + 0.5 * t, 0.1],
                [1.0, 2.0 - t, 0.5 * t],
                // Every other instance active: its half-plane cuts off u_rl.
                if k % 2 == 0 { 1.0 } else { -5.0 },
            )
        })
        .collect();
    let (problems, expected): (Vec<QpProblem>, Vec<[f64; 3]>) = instances
        .iter()
        .map(|&(u, a, b)| half_plane(u, a, b))
        .unzip();
    let batch = BatchLayer::new(QpSettings::default(), Par::threads(2)).unwrap();
    let solutions = batch.solve(&problems, None);
    assert_eq!(solutions.len(), 64);
    let grads_u = vec![vec![1.0, 1.0, 1.0]; 64];
    let grads = batch.backward(&problems, &solutions, &grads_u);
    for (k, ((sol, want), g)) in solutions.iter().zip(&expected).zip(&grads).enumerate() {
        assert_eq!(sol.status, QpStatus::Solved, "instance {k}");
        for j in 0..3 {
            assert!((sol.u[j] - want[j]).abs() < 1e-10, "instance {k}: u[{j}]");
        }
        // d(sum u*)/dh: u* depends on b = -h through (b - a^T u_rl) a / |a|^2 when active, so
        // d(sum u)/dh = -(a0 + a1 + a2) / |a|^2; inactive, u* = u_rl does not depend on h.
        let a = instances[k].1;
        let active = k % 2 == 0;
        let want_h = if active {
            -a.iter().sum::<f64>() / a.iter().map(|v| v * v).sum::<f64>()
        } else {
            0.0
        };
        assert!(
            (g.h[0] - want_h).abs() < 1e-9,
            "instance {k}: dh {} vs {want_h}",
            g.h[0]
        );
        // d(sum u*)/dq with Q = 2 I and q = -2 u_rl: inactive, u* = -q / 2, so -1/2 each.
        if !active {
            for j in 0..3 {
                assert!(
                    (g.q[j] + 0.5).abs() < 1e-9,
                    "instance {k}: dq[{j}] {}",
                    g.q[j]
                );
            }
        }
    }
    // The same batch on one thread, instance by instance, gives the same bits.
    let mut layer = QpLayer::default();
    for (p, sol) in problems.iter().zip(&solutions) {
        assert_eq!(layer.solve(p).u, sol.u);
    }
}

#[test]
fn an_infeasible_instance_is_a_status_and_can_be_relaxed() {
    // u_1 >= 1 and u_1 <= -1 cannot both hold.
    let g = Mat::from_fn(2, 3, |i, j| match (i, j) {
        (0, 0) => -1.0,
        (1, 0) => 1.0,
        _ => 0.0,
    });
    let problem = QpProblem::filter(&[0.0, 0.5, 0.0], g, vec![-1.0, -1.0]).unwrap();
    let batch = BatchLayer::default();
    let hard = batch.solve(std::slice::from_ref(&problem), None);
    assert_eq!(hard[0].status, QpStatus::Infeasible);
    let relaxed = batch.solve(std::slice::from_ref(&problem), Some(&Relaxation::default()));
    assert!(relaxed[0].is_relaxed());
    assert_eq!(relaxed[0].status, QpStatus::Solved);
    // The rows share the violation; the untouched inputs keep u_rl.
    assert!(relaxed[0].u[0].abs() < 1e-6, "{:?}", relaxed[0].u);
    assert!((relaxed[0].u[1] - 0.5).abs() < 1e-9, "{:?}", relaxed[0].u);
}
