use serde::{Deserialize, Serialize};

use crate::dubins::rotation_and_derivative;
use crate::system::{ControlAffine, MAX_CONTROL_DIM, MAX_STATE_DIM};
use crate::DubinsSecondOrder;

/// A circular obstacle with centre `c` and radius `r`: `h(x) = ||p - c||^2 - r^2`, where the
/// position `p` is the first two state coordinates. The safe set is `h >= 0`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CircularBarrier {
    /// Centre `c` of the obstacle.
    pub center: [f64; 2],
    /// Radius `r > 0`.
    pub radius: f64,
}

/// Terms of the relative-degree-1 CBF row `L_f h + L_g h u >= -kappa(h)`, each with its gradient
/// in the state (row-major where a matrix).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rd1Terms {
    /// `h(x)`.
    pub h: f64,
    /// `dh/dx`.
    pub dh_dx: [f64; MAX_STATE_DIM],
    /// `L_f h = dh/dx f(x)`.
    pub lf_h: f64,
    /// `d(L_f h)/dx`.
    pub dlf_h_dx: [f64; MAX_STATE_DIM],
    /// `L_g h = dh/dx g(x)` (one entry per control).
    pub lg_h: [f64; MAX_CONTROL_DIM],
    /// `d(L_g h)_j / dx_k` at `[j][k]`.
    pub dlg_h_dx: [[f64; MAX_STATE_DIM]; MAX_CONTROL_DIM],
}

/// Terms of the HOCBF row of the second-order car (paper eq. 3 with `psi_1 = hdot + alpha_1(h)`):
/// `lf2_h + lg_lf_h u + alpha_1'(h) hdot + alpha_2(hdot + alpha_1(h)) >= 0`, each with its gradient
/// in the state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rd2Terms {
    /// `h(x)`.
    pub h: f64,
    /// `dh/dx`.
    pub dh_dx: [f64; 6],
    /// `hdot = 2 (p - c)^T pdot`.
    pub hdot: f64,
    /// `d(hdot)/dx`.
    pub dhdot_dx: [f64; 6],
    /// `L_f^2 h = 2 ||pdot||^2`.
    pub lf2_h: f64,
    /// `d(L_f^2 h)/dx`.
    pub dlf2_h_dx: [f64; 6],
    /// `L_g L_f h = 2 (p - c)^T [R(theta)]_xy`, the coefficient of `u`.
    pub lg_lf_h: [f64; 3],
    /// `d(L_g L_f h)_j / dx_k` at `[j][k]`.
    pub dlg_lf_h_dx: [[f64; 6]; 3],
}

impl CircularBarrier {
    /// `h = ||p - c||^2 - r^2` at position `p`.
    pub fn h(&self, p: &[f64]) -> f64 {
        let (dx, dy) = (p[0] - self.center[0], p[1] - self.center[1]);
        dx * dx + dy * dy - self.radius * self.radius
    }

    /// Terms of the relative-degree-1 row for any system whose position is `x[0..2]`.
    pub fn rd1<S: ControlAffine + ?Sized>(&self, system: &S, x: &[f64]) -> Rd1Terms {
        // Work arrays of the system's own size where it is a car's: zeroing the largest ones
        // for every call cost more than the arithmetic.
        match (system.state_dim(), system.control_dim()) {
            (3, 3) => self.rd1_in::<S, 9, 27>(system, x),
            (6, 3) => self.rd1_in::<S, 36, 108>(system, x),
            _ => self.rd1_in::<S, { MAX_STATE_DIM * MAX_STATE_DIM }, { MAX_CONTROL_DIM * MAX_STATE_DIM * MAX_STATE_DIM }>(system, x),
        }
    }

    /// [`CircularBarrier::rd1`] with work arrays of `NN >= n n` and `MNN >= m n n` entries.
    fn rd1_in<S: ControlAffine + ?Sized, const NN: usize, const MNN: usize>(
        &self,
        system: &S,
        x: &[f64],
    ) -> Rd1Terms {
        let (n, m) = (system.state_dim(), system.control_dim());
        let dh_dx = self.position_gradient(x);
        // f, g, the drift's Jacobian and each column's Jacobian d(g e_j)/dx = J_F(x, e_j) - J_f.
        let mut f = [0.0; MAX_STATE_DIM];
        let mut g = [0.0; MAX_STATE_DIM * MAX_CONTROL_DIM];
        let mut jf = [0.0; NN];
        let mut jg = [0.0; MNN];
        system.fields_with_jacobians(
            x,
            &mut f[..n],
            &mut g[..n * m],
            &mut jf[..n * n],
            &mut jg[..m * n * n],
        );
        let (lf_h, lg_h) = Self::lie_derivatives(&dh_dx, &f, &g, n, m);
        // d(L_f h)/dx = hess(h) f + J_f^T grad(h), hess(h) = 2 I on the position block.
        let mut dlf_h_dx = [0.0; MAX_STATE_DIM];
        for k in 0..n {
            let hess_f = if k < 2 { 2.0 * f[k] } else { 0.0 };
            dlf_h_dx[k] = hess_f + (0..n).map(|i| jf[i * n + k] * dh_dx[i]).sum::<f64>();
        }
        let mut dlg_h_dx = [[0.0; MAX_STATE_DIM]; MAX_CONTROL_DIM];
        for j in 0..m {
            let jge = &jg[j * n * n..(j + 1) * n * n];
            for k in 0..n {
                let hess_g = if k < 2 { 2.0 * g[k * m + j] } else { 0.0 };
                dlg_h_dx[j][k] = hess_g + (0..n).map(|i| dh_dx[i] * jge[i * n + k]).sum::<f64>();
            }
        }
        Rd1Terms {
            h: self.h(x),
            dh_dx,
            lf_h,
            dlf_h_dx,
            lg_h,
            dlg_h_dx,
        }
    }

    /// The values of [`CircularBarrier::rd1`] alone, `(h, L_f h, L_g h)`, without their
    /// gradients: the same numbers, at a fraction of the work.
    pub fn rd1_values<S: ControlAffine + ?Sized>(
        &self,
        system: &S,
        x: &[f64],
    ) -> (f64, f64, [f64; MAX_CONTROL_DIM]) {
        let (n, m) = (system.state_dim(), system.control_dim());
        let dh_dx = self.position_gradient(x);
        let mut f = [0.0; MAX_STATE_DIM];
        let mut g = [0.0; MAX_STATE_DIM * MAX_CONTROL_DIM];
        system.drift(x, &mut f[..n]);
        system.input_matrix(x, &mut g[..n * m]);
        let (lf_h, lg_h) = Self::lie_derivatives(&dh_dx, &f, &g, n, m);
        (self.h(x), lf_h, lg_h)
    }

    /// `dh/dx`: `2 (p - c)` on the position, zero elsewhere.
    fn position_gradient(&self, x: &[f64]) -> [f64; MAX_STATE_DIM] {
        let mut dh_dx = [0.0; MAX_STATE_DIM];
        dh_dx[0] = 2.0 * (x[0] - self.center[0]);
        dh_dx[1] = 2.0 * (x[1] - self.center[1]);
        dh_dx
    }

    /// `L_f h = dh/dx f` and `L_g h = dh/dx g` (row-major `g`, `n x m`).
    fn lie_derivatives(
        dh_dx: &[f64; MAX_STATE_DIM],
        f: &[f64],
        g: &[f64],
        n: usize,
        m: usize,
    ) -> (f64, [f64; MAX_CONTROL_DIM]) {
        let lf_h = (0..n).map(|i| dh_dx[i] * f[i]).sum();
        let mut lg_h = [0.0; MAX_CONTROL_DIM];
        for j in 0..m {
            lg_h[j] = (0..n).map(|i| dh_dx[i] * g[i * m + j]).sum();
        }
        (lf_h, lg_h)
    }

    /// Terms of the HOCBF row for the second-order Dubins car (state
    /// `(p_x, p_y, theta, pdot_x, pdot_y, thetadot)`).
    pub fn rd2(&self, _car: &DubinsSecondOrder, x: &[f64]) -> Rd2Terms {
        let d = [x[0] - self.center[0], x[1] - self.center[1]];
        let v = [x[3], x[4]];
        let (r, dr) = rotation_and_derivative(x[2]);
        let mut lg_lf_h = [0.0; 3];
        let mut dlg_lf_h_dx = [[0.0; 6]; 3];
        for j in 0..3 {
            lg_lf_h[j] = 2.0 * (d[0] * r[0][j] + d[1] * r[1][j]);
            dlg_lf_h_dx[j][0] = 2.0 * r[0][j];
            dlg_lf_h_dx[j][1] = 2.0 * r[1][j];
            dlg_lf_h_dx[j][2] = 2.0 * (d[0] * dr[0][j] + d[1] * dr[1][j]);
        }
        Rd2Terms {
            h: self.h(x),
            dh_dx: [2.0 * d[0], 2.0 * d[1], 0.0, 0.0, 0.0, 0.0],
            hdot: 2.0 * (d[0] * v[0] + d[1] * v[1]),
            dhdot_dx: [2.0 * v[0], 2.0 * v[1], 0.0, 2.0 * d[0], 2.0 * d[1], 0.0],
            lf2_h: 2.0 * (v[0] * v[0] + v[1] * v[1]),
            dlf2_h_dx: [0.0, 0.0, 0.0, 4.0 * v[0], 4.0 * v[1], 0.0],
            lg_lf_h,
            dlg_lf_h_dx,
        }
    }
}
