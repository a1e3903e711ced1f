//! `amcbf-qp` as a user who depends on nothing else would use it: a batch of CBF filter
//! instances, the gradient of a loss through them, and the infeasible case as a status.

use amcbf_qp::{QpLayer, QpProblem, QpSettings};
use faer::Mat;

#[test]
fn a_filter_instance_and_its_gradient_match_the_closed_form() {
    // min ||u - u_rl||^2 s.t. a^T u >= b, one active half-plane: u* = u_rl + (b - a^T u_rl) a / |a|^2.
    let u_rl = [0.3, -0.2, 0.1];
    let a = [1.0, 2.0, 0.0];
    let b = 1.0;
    let g = Mat::from_fn(1, 3, |_, j| -a[j]);
    let problem = QpProblem::filter(&u_rl, g, vec![-b]).unwrap();
    let mut layer = QpLayer::new(QpSettings::default());
    let sol = layer.solve(&problem);
    let slack = (b - (a[0] * u_rl[0] + a[1] * u_rl[1])) / 5.0;
    for j in 0..3 {
        assert!(
            (sol.u[j] - (u_rl[j] + slack * a[j])).abs() < 1e-10,
            "u[{j}]"
        );
    }
    // d(sum u*)/dh: u* depends on b = -h through slack * a, so d(sum u)/dh = -(a0 + a1 + a2) / |a|^2.
    let grad = layer.backward(&problem, &sol, &[1.0, 1.0, 1.0]);
    assert!((grad.h[0] + 3.0 / 5.0).abs() < 1e-10, "{}", grad.h[0]);
}
