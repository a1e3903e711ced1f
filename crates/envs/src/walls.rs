//! The arena's walls as barriers of the safety filter (ours; the paper has no walls): one
//! half-plane barrier `h = s (p_i - b) - inset` per side, with the scenario's fixed linear gains,
//! so that the filter keeps the car inside the arena as it keeps it off the obstacles.
//!
//! The terms have the layout of the obstacles' barrier terms, with their state gradients: first
//! order `[h, L_f h, L_g h (3)]`, second order `[h, hdot, L_f^2 h, L_g L_f h (3)]`. The
//! second-order car's position derivative is its velocity state (`pdot_i = x_{3+i}`), so
//! `hdot = s x_{3+i}`, `L_f^2 h = s f_{3+i}(x)` and `L_g L_f h = s g_{3+i}(x)`.

use amcbf_dynamics::ControlAffine;

use crate::env::Car;
use crate::scenario::{Arena, SystemKind};

/// The largest state dimension (the second-order car).
const N: usize = 6;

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
        vec![
            Wall {
                axis: 0,
                sign: 1.0,
                bound: a.x[0] + inset,
            },
            Wall {
                axis: 0,
                sign: -1.0,
                bound: a.x[1] - inset,
            },
            Wall {
                axis: 1,
                sign: 1.0,
                bound: a.y[0] + inset,
            },
            Wall {
                axis: 1,
                sign: -1.0,
                bound: a.y[1] - inset,
            },
        ]
    }

    /// `h(x)`.
    pub fn h(&self, x: &[f64]) -> f64 {
        self.sign * (x[self.axis] - self.bound)
    }

    /// The barrier terms of every wall at `x` (see the module docs) into `out` (`per` terms a
    /// wall), with their state gradients into `grad` (row-major, one row of `n` per term). The
    /// system's fields and Jacobians are evaluated once for all walls.
    pub fn terms_of_all(
        walls: &[Wall],
        car: &Car,
        kind: SystemKind,
        x: &[f64],
        out: &mut [f64],
        grad: &mut [f64],
    ) {
        let n = car.state_dim();
        let per = crate::tape_ops::terms_per_obstacle(kind);
        grad[..walls.len() * per * n].fill(0.0);
        let mut g = [0.0; N * 3];
        car.input_matrix(x, &mut g);
        let mut f = [0.0; N];
        car.drift(x, &mut f);
        let mut j0 = [0.0; N * N];
        car.field_jacobian_x(x, &[0.0; 3], &mut j0);
        // d g_{row, j} / dx = row of J(x, e_j) - J(x, 0).
        let mut dg = [[0.0; N * N]; 3];
        for (j, d) in dg.iter_mut().enumerate() {
            let mut e = [0.0; 3];
            e[j] = 1.0;
            car.field_jacobian_x(x, &e, d);
            for k in 0..n * n {
                d[k] -= j0[k];
            }
        }
        for (w, wall) in walls.iter().enumerate() {
            let out = &mut out[w * per..(w + 1) * per];
            let grad = &mut grad[w * per * n..(w + 1) * per * n];
            let (i, s) = (wall.axis, wall.sign);
            out[0] = wall.h(x);
            grad[i] = s;
            // The row of the state whose derivative carries the control: the position itself
            // (first order), its velocity state (second order).
            let (v, first) = match kind {
                SystemKind::FirstOrder => (i, 1),
                SystemKind::SecondOrder => {
                    out[1] = s * x[3 + i];
                    grad[n + 3 + i] = s;
                    (3 + i, 2)
                }
            };
            // L_f h (first order) or L_f^2 h (second order): s f_v(x).
            out[first] = s * f[v];
            for c in 0..n {
                grad[first * n + c] = s * j0[v * n + c];
            }
            for j in 0..3 {
                out[first + 1 + j] = s * g[v * 3 + j];
                for c in 0..n {
                    grad[(first + 1 + j) * n + c] = s * dg[j][v * n + c];
                }
            }
        }
    }
}
