use serde::{Deserialize, Serialize};

use crate::system::{ControlAffine, MAX_CONTROL_DIM, MAX_STATE_DIM};

const NN: usize = MAX_STATE_DIM * MAX_STATE_DIM;
const NM: usize = MAX_STATE_DIM * MAX_CONTROL_DIM;

/// The integration rule of one discrete step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Integrator {
    /// Classic fourth-order Runge-Kutta (the default).
    #[default]
    Rk4,
    /// Explicit Euler, `x + dt F(x, u)`.
    Euler,
}

/// One discrete step `x_{k+1} = step(x_k, u_k)` of a [`ControlAffine`] system with the control held
/// constant over `dt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stepper {
    /// Step length in seconds.
    pub dt: f64,
    /// Integration rule.
    pub integrator: Integrator,
}

/// `out = a * b` for row-major `a` (r x k) and `b` (k x c).
fn matmul(a: &[f64], b: &[f64], r: usize, k: usize, c: usize, out: &mut [f64]) {
    for i in 0..r {
        for j in 0..c {
            out[i * c + j] = (0..k).map(|l| a[i * k + l] * b[l * c + j]).sum();
        }
    }
}

/// One RK4 stage: its slope `k = F(x_s, u)` at the stage point `x_s = x + w * k_prev` and its
/// sensitivities `dk/dx = A (I + w dk_prev/dx)` and `dk/du = A w dk_prev/du + B`, with
/// `A = J_F(x_s, u)` and `B = g(x_s)` evaluated together with `k`.
fn stage<S: ControlAffine + ?Sized, const NN: usize, const NM: usize>(
    system: &S,
    (x_s, u): (&[f64], &[f64]),
    w: f64,
    dk_prev: Option<(&[f64], &[f64])>,
    [k, dk_dx, dk_du]: [&mut [f64]; 3],
) {
    let (n, m) = (system.state_dim(), system.control_dim());
    let mut a = [0.0; NN];
    let mut b = [0.0; NM];
    system.field_with_jacobians(x_s, u, k, &mut a[..n * n], &mut b[..n * m]);
    match dk_prev {
        None => {
            dk_dx[..n * n].copy_from_slice(&a[..n * n]);
            dk_du[..n * m].copy_from_slice(&b[..n * m]);
        }
        Some((prev_x, prev_u)) => {
            let mut m_x = [0.0; NN];
            for i in 0..n * n {
                m_x[i] = w * prev_x[i];
            }
            for i in 0..n {
                m_x[i * n + i] += 1.0;
            }
            matmul(&a[..n * n], &m_x[..n * n], n, n, n, dk_dx);
            matmul(&a[..n * n], prev_u, n, n, m, dk_du);
            for i in 0..n * m {
                dk_du[i] = w * dk_du[i] + b[i];
            }
        }
    }
}

/// `x + h/6 (k1 + 2 k2 + 2 k3 + k4)`: one expression, so both step functions agree to the bit.
fn rk4_combine(x: &[f64], k: &[[f64; MAX_STATE_DIM]; 4], h: f64, out: &mut [f64]) {
    for (i, xi) in x.iter().enumerate() {
        out[i] = xi + h / 6.0 * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
    }
}

impl Stepper {
    /// Writes `x_{k+1}` into `x_next`.
    pub fn step<S: ControlAffine + ?Sized>(
        &self,
        system: &S,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) {
        let n = system.state_dim();
        let h = self.dt;
        match self.integrator {
            Integrator::Euler => {
                system.field(x, u, x_next);
                for i in 0..n {
                    x_next[i] = x[i] + h * x_next[i];
                }
            }
            Integrator::Rk4 => {
                let mut k = [[0.0; MAX_STATE_DIM]; 4];
                let mut xs = [0.0; MAX_STATE_DIM];
                system.field(x, u, &mut k[0][..n]);
                for (s, w) in [(1, 0.5 * h), (2, 0.5 * h), (3, h)] {
                    for i in 0..n {
                        xs[i] = x[i] + w * k[s - 1][i];
                    }
                    system.field(&xs[..n], u, &mut k[s][..n]);
                }
                rk4_combine(&x[..n], &k, h, x_next);
            }
        }
    }

    /// Writes `x_{k+1}` into `x_next` and the step's Jacobians, row-major, into `jac_x`
    /// (`n x n`, `d x_{k+1} / d x_k`) and `jac_u` (`n x m`, `d x_{k+1} / d u_k`).
    pub fn step_with_jacobians<S: ControlAffine + ?Sized>(
        &self,
        system: &S,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        jac_x: &mut [f64],
        jac_u: &mut [f64],
    ) {
        let (n, m) = (system.state_dim(), system.control_dim());
        assert!(
            n <= MAX_STATE_DIM && m <= MAX_CONTROL_DIM,
            "Stepper handles n <= {MAX_STATE_DIM} and m <= {MAX_CONTROL_DIM}, got n = {n}, m = {m}"
        );
        let h = self.dt;
        match self.integrator {
            Integrator::Euler => {
                self.step(system, x, u, x_next);
                system.field_jacobian_x(x, u, &mut jac_x[..n * n]);
                system.input_matrix(x, &mut jac_u[..n * m]);
                for v in jac_x[..n * n].iter_mut().chain(jac_u[..n * m].iter_mut()) {
                    *v *= h;
                }
                for i in 0..n {
                    jac_x[i * n + i] += 1.0;
                }
            }
            // Work arrays of the system's own size where it is a car's: zeroing the largest
            // ones for every step cost more than the arithmetic.
            Integrator::Rk4 => match (n, m) {
                (3, 3) => rk4_with_jacobians::<S, 9, 9>(system, h, (x, u), x_next, (jac_x, jac_u)),
                (6, 3) => {
                    rk4_with_jacobians::<S, 36, 18>(system, h, (x, u), x_next, (jac_x, jac_u))
                }
                _ => rk4_with_jacobians::<S, NN, NM>(system, h, (x, u), x_next, (jac_x, jac_u)),
            },
        }
    }
}

/// One RK4 step with its Jacobians (see [`Stepper::step_with_jacobians`]), with work arrays of
/// `NN >= n n` and `NM >= n m` entries.
fn rk4_with_jacobians<S: ControlAffine + ?Sized, const NN: usize, const NM: usize>(
    system: &S,
    h: f64,
    (x, u): (&[f64], &[f64]),
    x_next: &mut [f64],
    (jac_x, jac_u): (&mut [f64], &mut [f64]),
) {
    let (n, m) = (system.state_dim(), system.control_dim());
    let mut k = [[0.0; MAX_STATE_DIM]; 4];
    let mut dk_dx = [[0.0; NN]; 4];
    let mut dk_du = [[0.0; NM]; 4];
    let mut xs = [0.0; MAX_STATE_DIM];
    let first = [&mut k[0][..n], &mut dk_dx[0][..], &mut dk_du[0][..]];
    stage::<S, NN, NM>(system, (x, u), 0.0, None, first);
    for (s, w) in [(1, 0.5 * h), (2, 0.5 * h), (3, h)] {
        for i in 0..n {
            xs[i] = x[i] + w * k[s - 1][i];
        }
        let (px, nx) = dk_dx.split_at_mut(s);
        let (pu, nu) = dk_du.split_at_mut(s);
        stage::<S, NN, NM>(
            system,
            (&xs[..n], u),
            w,
            Some((&px[s - 1][..n * n], &pu[s - 1][..n * m])),
            [&mut k[s][..n], &mut nx[0][..n * n], &mut nu[0][..n * m]],
        );
    }
    let c = [h / 6.0, h / 3.0, h / 3.0, h / 6.0];
    rk4_combine(&x[..n], &k, h, x_next);
    for i in 0..n * n {
        jac_x[i] = (0..4).map(|s| c[s] * dk_dx[s][i]).sum::<f64>();
    }
    for i in 0..n {
        jac_x[i * n + i] += 1.0;
    }
    for i in 0..n * m {
        jac_u[i] = (0..4).map(|s| c[s] * dk_du[s][i]).sum::<f64>();
    }
}
