use crate::system::{add_input, unit_control_jacobians};
use crate::ControlAffine;

/// The planar rotation about z, `R(theta)`, as a row-major 3x3 matrix (last row and column identity).
pub fn rotation(theta: f64) -> [[f64; 3]; 3] {
    rotation_and_derivative(theta).0
}

/// `dR/dtheta`, row-major.
pub fn rotation_derivative(theta: f64) -> [[f64; 3]; 3] {
    rotation_and_derivative(theta).1
}

/// `R(theta)` and `dR/dtheta` from one `sincos`.
pub fn rotation_and_derivative(theta: f64) -> ([[f64; 3]; 3], [[f64; 3]; 3]) {
    let (s, c) = theta.sin_cos();
    (
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        [[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]],
    )
}

/// Row `i` of `dR/dtheta` times `u`.
fn turned(dr: &[[f64; 3]; 3], u: &[f64], i: usize) -> f64 {
    dr[i][0] * u[0] + dr[i][1] * u[1] + dr[i][2] * u[2]
}

/// A Dubins car's `J_F(x, u)` given `dR/dtheta` at `x`'s heading.
type JacobianWith = fn(&[[f64; 3]; 3], &[f64], &mut [f64]);

/// The part of both shared evaluations below: the drift into `f` and `g` (its controlled rows
/// `first..first + 3` are `R(theta)`, the rest zero) from one `sincos`; returns `dR/dtheta`.
fn drift_and_input<S: ControlAffine>(
    car: &S,
    first: usize,
    x: &[f64],
    f: &mut [f64],
    g: &mut [f64],
) -> [[f64; 3]; 3] {
    let (n, m) = (car.state_dim(), car.control_dim());
    let (r, dr) = rotation_and_derivative(x[2]);
    car.drift(x, f);
    g[..n * m].fill(0.0);
    for i in 0..3 {
        g[(first + i) * m..(first + i) * m + 3].copy_from_slice(&r[i]);
    }
    dr
}

/// The Dubins cars' [`ControlAffine::fields_with_jacobians`] from one `sincos`; `jacobian` is
/// the car's `J_F(x, u)` from `dR/dtheta`, the same expressions as its `field_jacobian_x`.
fn dubins_fields<S: ControlAffine>(
    car: &S,
    first: usize,
    jacobian: JacobianWith,
    x: &[f64],
    [f, g, jf, jg]: [&mut [f64]; 4],
) {
    let (n, m) = (car.state_dim(), car.control_dim());
    let dr = drift_and_input(car, first, x, f, g);
    unit_control_jacobians(n, m, |u, jac| jacobian(&dr, u, jac), jf, jg);
}

/// The Dubins cars' [`ControlAffine::field_with_jacobians`] from one `sincos`: the field as
/// the default `field` sums it, and `jacobian` the car's `J_F(x, u)`.
fn dubins_field<S: ControlAffine>(
    car: &S,
    first: usize,
    jacobian: JacobianWith,
    (x, u): (&[f64], &[f64]),
    [field, jac, g]: [&mut [f64]; 3],
) {
    let (n, m) = (car.state_dim(), car.control_dim());
    let dr = drift_and_input(car, first, x, field, g);
    add_input(n, m, g, u, field);
    jacobian(&dr, u, jac);
}

/// First-order Dubins car (paper eq. 10): `x = (p_x, p_y, theta)`, `u = (v_x, v_y, omega)` in the
/// car's frame; `f = 0`, `g = R(theta)`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DubinsFirstOrder;

impl ControlAffine for DubinsFirstOrder {
    fn state_dim(&self) -> usize {
        3
    }
    fn control_dim(&self) -> usize {
        3
    }
    fn drift(&self, _x: &[f64], f: &mut [f64]) {
        f[..3].fill(0.0);
    }
    fn input_matrix(&self, x: &[f64], g: &mut [f64]) {
        let r = rotation(x[2]);
        for i in 0..3 {
            g[i * 3..i * 3 + 3].copy_from_slice(&r[i]);
        }
    }
    fn field_jacobian_x(&self, x: &[f64], u: &[f64], jac: &mut [f64]) {
        Self::jacobian_with(&rotation_derivative(x[2]), u, jac);
    }
    fn fields_with_jacobians(
        &self,
        x: &[f64],
        f: &mut [f64],
        g: &mut [f64],
        jf: &mut [f64],
        jg: &mut [f64],
    ) {
        dubins_fields(self, 0, Self::jacobian_with, x, [f, g, jf, jg]);
    }
    fn field_with_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        field: &mut [f64],
        jac: &mut [f64],
        g: &mut [f64],
    ) {
        dubins_field(self, 0, Self::jacobian_with, (x, u), [field, jac, g]);
    }
}

impl DubinsFirstOrder {
    fn jacobian_with(dr: &[[f64; 3]; 3], u: &[f64], jac: &mut [f64]) {
        jac[..9].fill(0.0);
        for i in 0..3 {
            jac[i * 3 + 2] = turned(dr, u, i);
        }
    }
}

/// Second-order Dubins car (paper eq. 12): `x = (p_x, p_y, theta, pdot_x, pdot_y, thetadot)`,
/// `u = (u_x, u_y, tau)`; `f = (pdot_x, pdot_y, thetadot, 0, 0, 0)`, `g = [0; R(theta)]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DubinsSecondOrder;

impl ControlAffine for DubinsSecondOrder {
    fn state_dim(&self) -> usize {
        6
    }
    fn control_dim(&self) -> usize {
        3
    }
    fn drift(&self, x: &[f64], f: &mut [f64]) {
        f[..3].copy_from_slice(&x[3..6]);
        f[3..6].fill(0.0);
    }
    fn input_matrix(&self, x: &[f64], g: &mut [f64]) {
        g[..18].fill(0.0);
        let r = rotation(x[2]);
        for i in 0..3 {
            g[(i + 3) * 3..(i + 3) * 3 + 3].copy_from_slice(&r[i]);
        }
    }
    fn field_jacobian_x(&self, x: &[f64], u: &[f64], jac: &mut [f64]) {
        Self::jacobian_with(&rotation_derivative(x[2]), u, jac);
    }
    fn fields_with_jacobians(
        &self,
        x: &[f64],
        f: &mut [f64],
        g: &mut [f64],
        jf: &mut [f64],
        jg: &mut [f64],
    ) {
        dubins_fields(self, 3, Self::jacobian_with, x, [f, g, jf, jg]);
    }
    fn field_with_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        field: &mut [f64],
        jac: &mut [f64],
        g: &mut [f64],
    ) {
        dubins_field(self, 3, Self::jacobian_with, (x, u), [field, jac, g]);
    }
}

impl DubinsSecondOrder {
    fn jacobian_with(dr: &[[f64; 3]; 3], u: &[f64], jac: &mut [f64]) {
        jac[..36].fill(0.0);
        for i in 0..3 {
            jac[i * 6 + i + 3] = 1.0;
        }
        for i in 0..3 {
            jac[(i + 3) * 6 + 2] = turned(dr, u, i);
        }
    }
}
