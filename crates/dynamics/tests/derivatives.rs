//! Step Jacobians, RK4 convergence and barrier terms against finite differences.

use amcbf_dynamics::{
    CircularBarrier, ControlAffine, DubinsFirstOrder, DubinsSecondOrder, Integrator, Stepper,
};
use proptest::prelude::*;

const EPS: f64 = 1e-6;

fn step_jacobians_match_fd<S: ControlAffine>(
    sys: &S,
    x: &[f64],
    u: &[f64],
    integrator: Integrator,
) {
    let (n, m) = (sys.state_dim(), sys.control_dim());
    let stepper = Stepper {
        dt: 0.1,
        integrator,
    };
    let mut next = vec![0.0; n];
    let mut jx = vec![0.0; n * n];
    let mut ju = vec![0.0; n * m];
    stepper.step_with_jacobians(sys, x, u, &mut next, &mut jx, &mut ju);
    let mut plain = vec![0.0; n];
    stepper.step(sys, x, u, &mut plain);
    assert_eq!(plain, next, "step and step_with_jacobians disagree");
    let (mut up, mut down) = (vec![0.0; n], vec![0.0; n]);
    for k in 0..n {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[k] += EPS;
        xm[k] -= EPS;
        stepper.step(sys, &xp, u, &mut up);
        stepper.step(sys, &xm, u, &mut down);
        for i in 0..n {
            let fd = (up[i] - down[i]) / (2.0 * EPS);
            assert!(
                (fd - jx[i * n + k]).abs() < 1e-7,
                "dx[{i}]/dx[{k}]: fd {fd} vs {}",
                jx[i * n + k]
            );
        }
    }
    for k in 0..m {
        let (mut upl, mut umi) = (u.to_vec(), u.to_vec());
        upl[k] += EPS;
        umi[k] -= EPS;
        stepper.step(sys, x, &upl, &mut up);
        stepper.step(sys, x, &umi, &mut down);
        for i in 0..n {
            let fd = (up[i] - down[i]) / (2.0 * EPS);
            assert!(
                (fd - ju[i * m + k]).abs() < 1e-7,
                "dx[{i}]/du[{k}]: fd {fd} vs {}",
                ju[i * m + k]
            );
        }
    }
}

/// A system that delegates the four required methods only, so it has the trait's default
/// `fields_with_jacobians`.
struct Plain<S>(S);

impl<S: ControlAffine> ControlAffine for Plain<S> {
    fn state_dim(&self) -> usize {
        self.0.state_dim()
    }
    fn control_dim(&self) -> usize {
        self.0.control_dim()
    }
    fn drift(&self, x: &[f64], f: &mut [f64]) {
        self.0.drift(x, f)
    }
    fn input_matrix(&self, x: &[f64], g: &mut [f64]) {
        self.0.input_matrix(x, g)
    }
    fn field_jacobian_x(&self, x: &[f64], u: &[f64], jac: &mut [f64]) {
        self.0.field_jacobian_x(x, u, jac)
    }
}

/// `fields_with_jacobians` of `sys` at `x`, as bit patterns.
fn fields_bits(sys: &dyn ControlAffine, x: &[f64]) -> Vec<u64> {
    let (n, m) = (sys.state_dim(), sys.control_dim());
    let (mut f, mut g, mut jf, mut jg) = (
        vec![f64::NAN; n],
        vec![f64::NAN; n * m],
        vec![f64::NAN; n * n],
        vec![f64::NAN; m * n * n],
    );
    sys.fields_with_jacobians(x, &mut f, &mut g, &mut jf, &mut jg);
    [f, g, jf, jg]
        .concat()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// `field_with_jacobians` of `sys` at `(x, u)`, as bit patterns.
fn field_bits(sys: &dyn ControlAffine, x: &[f64], u: &[f64]) -> Vec<u64> {
    let (n, m) = (sys.state_dim(), sys.control_dim());
    let (mut f, mut jac, mut g) = (
        vec![f64::NAN; n],
        vec![f64::NAN; n * n],
        vec![f64::NAN; n * m],
    );
    sys.field_with_jacobians(x, u, &mut f, &mut jac, &mut g);
    [f, jac, g].concat().iter().map(|v| v.to_bits()).collect()
}

fn vec_in(n: usize, lim: f64) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-lim..lim, n)
}

proptest! {
    #[test]
    fn the_cars_shared_fields_are_the_defaults_bit_for_bit(x in vec_in(6, 4.0)) {
        prop_assert_eq!(
            fields_bits(&DubinsFirstOrder, &x[..3]),
            fields_bits(&Plain(DubinsFirstOrder), &x[..3])
        );
        prop_assert_eq!(
            fields_bits(&DubinsSecondOrder, &x),
            fields_bits(&Plain(DubinsSecondOrder), &x)
        );
    }

    #[test]
    fn the_cars_stage_fields_are_the_defaults_bit_for_bit(x in vec_in(6, 4.0), u in vec_in(3, 2.0)) {
        prop_assert_eq!(
            field_bits(&DubinsFirstOrder, &x[..3], &u),
            field_bits(&Plain(DubinsFirstOrder), &x[..3], &u)
        );
        prop_assert_eq!(
            field_bits(&DubinsSecondOrder, &x, &u),
            field_bits(&Plain(DubinsSecondOrder), &x, &u)
        );
    }

    #[test]
    fn rd1_values_are_rd1s_bit_for_bit(x in vec_in(3, 3.0), c in vec_in(2, 1.0)) {
        let b = CircularBarrier { center: [c[0], c[1]], radius: 0.5 };
        let t = b.rd1(&DubinsFirstOrder, &x);
        let (h, lf_h, lg_h) = b.rd1_values(&DubinsFirstOrder, &x);
        prop_assert_eq!(h.to_bits(), t.h.to_bits());
        prop_assert_eq!(lf_h.to_bits(), t.lf_h.to_bits());
        prop_assert_eq!(lg_h.map(f64::to_bits), t.lg_h.map(f64::to_bits));
    }

    #[test]
    fn first_order_step_jacobians(x in vec_in(3, 3.0), u in vec_in(3, 2.0)) {
        step_jacobians_match_fd(&DubinsFirstOrder, &x, &u, Integrator::Rk4);
        step_jacobians_match_fd(&DubinsFirstOrder, &x, &u, Integrator::Euler);
    }

    #[test]
    fn second_order_step_jacobians(x in vec_in(6, 3.0), u in vec_in(3, 2.0)) {
        step_jacobians_match_fd(&DubinsSecondOrder, &x, &u, Integrator::Rk4);
        step_jacobians_match_fd(&DubinsSecondOrder, &x, &u, Integrator::Euler);
    }

    #[test]
    fn rd1_terms_match_flow(x in vec_in(3, 3.0), u in vec_in(3, 2.0), c in vec_in(2, 1.0)) {
        let sys = DubinsFirstOrder;
        let b = CircularBarrier { center: [c[0], c[1]], radius: 0.5 };
        let t = b.rd1(&sys, &x);
        // d/dt h(x(t)) = L_f h + L_g h u, by a central difference along the flow.
        let mut flow = [0.0; 3];
        sys.field(&x, &u, &mut flow);
        let xp: Vec<f64> = (0..3).map(|i| x[i] + EPS * flow[i]).collect();
        let xm: Vec<f64> = (0..3).map(|i| x[i] - EPS * flow[i]).collect();
        let hdot_fd = (b.h(&xp) - b.h(&xm)) / (2.0 * EPS);
        let hdot = t.lf_h + (0..3).map(|j| t.lg_h[j] * u[j]).sum::<f64>();
        prop_assert!((hdot_fd - hdot).abs() < 1e-6, "{hdot_fd} vs {hdot}");
        // Gradients of h, L_f h, L_g h in the state.
        for k in 0..3 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += EPS;
            xm[k] -= EPS;
            let (tp, tm) = (b.rd1(&sys, &xp), b.rd1(&sys, &xm));
            prop_assert!(((tp.h - tm.h) / (2.0 * EPS) - t.dh_dx[k]).abs() < 1e-6);
            prop_assert!(((tp.lf_h - tm.lf_h) / (2.0 * EPS) - t.dlf_h_dx[k]).abs() < 1e-6);
            for j in 0..3 {
                let fd = (tp.lg_h[j] - tm.lg_h[j]) / (2.0 * EPS);
                prop_assert!((fd - t.dlg_h_dx[j][k]).abs() < 1e-6, "dLgh[{j}]/dx[{k}]");
            }
        }
    }

    #[test]
    fn rd1_terms_of_second_order_car(x in vec_in(6, 3.0)) {
        // The generic rd1 on a relative-degree-2 system: L_g h = 0, L_f h = hdot.
        let b = CircularBarrier { center: [0.3, -0.2], radius: 0.5 };
        let t1 = b.rd1(&DubinsSecondOrder, &x);
        let t2 = b.rd2(&DubinsSecondOrder, &x);
        prop_assert!((t1.lf_h - t2.hdot).abs() < 1e-12);
        prop_assert!(t1.lg_h.iter().all(|v| v.abs() < 1e-12));
        for k in 0..6 {
            prop_assert!((t1.dlf_h_dx[k] - t2.dhdot_dx[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn rd2_terms_match_flow(x in vec_in(6, 3.0), u in vec_in(3, 2.0), c in vec_in(2, 1.0)) {
        let sys = DubinsSecondOrder;
        let b = CircularBarrier { center: [c[0], c[1]], radius: 0.5 };
        let t = b.rd2(&sys, &x);
        let mut flow = [0.0; 6];
        sys.field(&x, &u, &mut flow);
        let along = |s: f64| -> Vec<f64> { (0..6).map(|i| x[i] + s * flow[i]).collect() };
        let (tp, tm) = (b.rd2(&sys, &along(EPS)), b.rd2(&sys, &along(-EPS)));
        // hdot is d/dt h, and d/dt hdot = L_f^2 h + L_g L_f h u.
        prop_assert!(((tp.h - tm.h) / (2.0 * EPS) - t.hdot).abs() < 1e-6);
        let hddot = t.lf2_h + (0..3).map(|j| t.lg_lf_h[j] * u[j]).sum::<f64>();
        prop_assert!(((tp.hdot - tm.hdot) / (2.0 * EPS) - hddot).abs() < 1e-6);
        for k in 0..6 {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += EPS;
            xm[k] -= EPS;
            let (tp, tm) = (b.rd2(&sys, &xp), b.rd2(&sys, &xm));
            let fd = |a: f64, b: f64| (a - b) / (2.0 * EPS);
            prop_assert!((fd(tp.h, tm.h) - t.dh_dx[k]).abs() < 1e-6);
            prop_assert!((fd(tp.hdot, tm.hdot) - t.dhdot_dx[k]).abs() < 1e-6);
            prop_assert!((fd(tp.lf2_h, tm.lf2_h) - t.dlf2_h_dx[k]).abs() < 1e-6);
            for j in 0..3 {
                prop_assert!((fd(tp.lg_lf_h[j], tm.lg_lf_h[j]) - t.dlg_lf_h_dx[j][k]).abs() < 1e-6);
            }
        }
    }
}

/// Integrates to `t_end` with constant control and returns the error against a very fine RK4 run.
fn rk4_error(dt: f64) -> f64 {
    let sys = DubinsSecondOrder;
    let x0 = [0.1, -0.2, 0.3, 0.5, -0.4, 1.5];
    let u = [0.7, -0.3, 2.0];
    let integrate = |dt: f64| {
        let stepper = Stepper {
            dt,
            integrator: Integrator::Rk4,
        };
        let steps = (1.0 / dt).round() as usize;
        let mut x = x0;
        let mut next = [0.0; 6];
        for _ in 0..steps {
            stepper.step(&sys, &x, &u, &mut next);
            x = next;
        }
        x
    };
    let (coarse, fine) = (integrate(dt), integrate(1.0 / 4096.0));
    (0..6)
        .map(|i| (coarse[i] - fine[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn rk4_error_falls_sixteenfold_when_dt_halves() {
    for dt in [0.1, 0.05] {
        let ratio = rk4_error(dt) / rk4_error(dt / 2.0);
        assert!(
            (12.0..20.0).contains(&ratio),
            "dt {dt}: error ratio {ratio}"
        );
    }
}

#[test]
fn euler_is_first_order() {
    let sys = DubinsFirstOrder;
    let stepper = Stepper {
        dt: 0.5,
        integrator: Integrator::Euler,
    };
    let mut next = [0.0; 3];
    stepper.step(&sys, &[1.0, 2.0, 0.0], &[1.0, 0.0, 0.2], &mut next);
    assert_eq!(next, [1.5, 2.0, 0.1]);
}
