//! The arena's walls as barriers of the safety filter (ours; the paper has no walls): one
//! half-plane barrier `h = s (p_i - b) - inset` per side, with the scenario's fixed linear gains,
//! so that the filter keeps the car inside the arena as it keeps it off the obstacles.
//!
//! The terms have the layout of the obstacles' barrier terms, with their state gradients: first
//! order `[h, L_f h, L_g h (3)]`, second order `[h, hdot, L_f^2 h, L_g L_f h (3)]`. The
//! second-order car's position derivative is its velocity state (`pdot_i = x_{3+i}`), so
//! `hdot = s x_{3+i}`, `L_f^2 h = s f_{3+i}(x)` and `L_g L_f h = s g_{3+i}(x)`. For both Dubins
//! cars the controlled rows of `g` are `R(theta)` and their drift is zero, which the terms use
//! directly (one `sincos` a state).

use amcbf_dynamics::{rotation_and_derivative, ControlAffine};

use crate::car::Car;
use crate::scenario::{Arena, SystemKind};

/// One side of the arena: `h(x) = sign (x[axis] - bound) - inset >= 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    /// 0 for `p_x`, 1 for `p_y`.
    pub axis: usize,
    /// `+1` for a lower bound, `-1` for an upper bound.
    pub sign: f64,
    /// The bound, moved inwards by the inset.
    pub bound: f64,
}

impl Wall {
    /// The four sides of an arena, each moved `inset` inwards.
    pub fn of_arena(a: &Arena, inset: f64) -> Vec<Wall> {
        [
            (0, 1.0, a.x[0] + inset),
            (0, -1.0, a.x[1] - inset),
            (1, 1.0, a.y[0] + inset),
            (1, -1.0, a.y[1] - inset),
        ]
        .into_iter()
        .map(|(axis, sign, bound)| Wall { axis, sign, bound })
        .collect()
    }

    /// `h(x)`.
    pub fn h(&self, x: &[f64]) -> f64 {
        self.sign * (x[self.axis] - self.bound)
    }

    /// The barrier terms of every wall at `x` (see the module docs) into `out` (`per` terms a
    /// wall), with their state gradients into `grad` when given (row-major, one row of `n` per
    /// term). The system's fields and Jacobians are evaluated once for all walls.
    pub fn terms_of_all(
        walls: &[Wall],
        car: &Car,
        kind: SystemKind,
        x: &[f64],
        out: &mut [f64],
        mut grad: Option<&mut [f64]>,
    ) {
        let n = car.state_dim();
        let per = crate::cbf::terms_per_obstacle(kind);
        if let Some(grad) = grad.as_deref_mut() {
            grad[..walls.len() * per * n].fill(0.0);
        }
        // A sink for the gradients when they are not wanted (one wall's rows).
        let mut sink = [0.0; 6 * amcbf_dynamics::MAX_STATE_DIM];
        // Both cars: the controlled rows of g are R(theta) (positions for the first-order car,
        // velocities for the second-order car), and the drift of those rows is zero. One sincos
        // gives R and dR/dtheta.
        let (r, dr) = rotation_and_derivative(x[2]);
        for (w, wall) in walls.iter().enumerate() {
            let out = &mut out[w * per..(w + 1) * per];
            let grad = match grad.as_deref_mut() {
                Some(g) => &mut g[w * per * n..(w + 1) * per * n],
                None => &mut sink[..per * n],
            };
            let (i, s) = (wall.axis, wall.sign);
            out[0] = wall.h(x);
            grad[i] = s;
            // Where the control enters: L_g h (first order, term 1 on) or, after hdot, L_g L_f h
            // (second order, term 2 on).
            let first = match kind {
                SystemKind::FirstOrder => 1,
                SystemKind::SecondOrder => {
                    out[1] = s * x[3 + i];
                    grad[n + 3 + i] = s;
                    2
                }
            };
            // L_f h (first order) or L_f^2 h (second order): s f_v(x) = 0, with zero gradient.
            out[first] = 0.0;
            // L_g h or L_g L_f h: s R_i(theta), whose only state dependence is on theta.
            for j in 0..3 {
                out[first + 1 + j] = s * r[i][j];
                grad[(first + 1 + j) * n + 2] = s * dr[i][j];
            }
        }
    }
}
