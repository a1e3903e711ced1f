//! Observation and reward as plain functions of the state with their exact Jacobians, used by
//! the environment (values) and by the tape operations of multi-step training (values and
//! vector-Jacobian products) alike.
//!
//! State `x`: `(p_x, p_y, theta)` for the first-order car, `(p_x, p_y, theta, pdot_x, pdot_y,
//! thetadot)` for the second-order car. Goal `x_f`: `(p_x, p_y, theta)` (velocity goal zero).
//!
//! Observation in the car's frame ([`Frame::Body`], the default), with `R = R(theta)` and the
//! length scale `L` (half the arena's larger side): `R^T (p_f - p) / L` (2),
//! `cos(theta_f - theta), sin(theta_f - theta)` (2), `cos theta, sin theta` (2),
//! `(p - arena centre) / L` (2), for the second-order car `R^T pdot` (2) and `thetadot` (1), and
//! per obstacle `R^T (c - p) / L` (2) and the clearance `(||p - c|| - r) / L` (1). Every input is
//! informative and of order one; the actions are in the same frame.
//!
//! [`Frame::Egocentric`] sees nothing of the world frame, so a state and its task rotated and
//! translated together (the arena too) give the same observation: the goal offset and the
//! relative heading as in the body frame, then [`RAYS`] range readings: the distance to the
//! arena's boundary along rays at body-frame angles `2 pi k / RAYS`, clipped at `L`, over `L`
//! (as egocentric safe-RL benchmarks, e.g. Safety-Gymnasium's goal tasks, see walls), then the
//! velocities and the obstacles as in the body frame.
//!
//! [`Frame::World`] is the earlier observation, kept for the ablation: `p_f - p` (2),
//! `cos theta, sin theta` (2), `cos theta_f, sin theta_f` (2), the velocities (3, second-order
//! car), and per obstacle `c - p` (2) and `h = ||p - c||^2 - r^2`.

use std::f64::consts::PI;

use amcbf_dynamics::CircularBarrier;

use crate::scenario::{Frame, SystemKind};

/// `a` wrapped to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// The body frame's quantities the observation's Jacobian reuses: the heading's cosine and
/// sine, the inverse length scale, the goal offset in the body frame, the relative heading's
/// sine and cosine, and the velocity in the body frame.
#[derive(Clone, Copy)]
struct BodyFrame {
    c: f64,
    s: f64,
    inv: f64,
    goal: (f64, f64),
    heading: (f64, f64),
    velocity: (f64, f64),
}

/// Range readings of the egocentric observation ([`Frame::Egocentric`]).
pub const RAYS: usize = 8;

/// What the observation and reward need to know besides the state.
#[derive(Clone, Debug, PartialEq)]
pub struct Features {
    /// The car.
    pub kind: SystemKind,
    /// Obstacles.
    pub barriers: Vec<CircularBarrier>,
    /// Reward weight `d` of the squared distance.
    pub distance_weight: f64,
    /// Reward weight `b` of the squared velocity.
    pub velocity_weight: f64,
    /// Per-step penalty `s`.
    pub step_penalty: f64,
    /// The observation's frame.
    pub frame: Frame,
    /// Arena centre (body frame: the position input is relative to it).
    pub centre: [f64; 2],
    /// Length scale `L` of the body-frame observation.
    pub length_scale: f64,
    /// The arena, `[x_min, x_max]` and `[y_min, y_max]` (the egocentric range readings).
    pub arena: [[f64; 2]; 2],
}

/// The two Jacobian rows, from `row` (of `n` columns), of a point's offset `(ox, oy) = R^T (q - p)`
/// in the car's frame, scaled by `inv`: `d/dp = -R^T`, `d/dtheta = (oy, -ox)`.
fn offset_rows(
    jac: &mut [f64],
    n: usize,
    row: usize,
    (c, s, inv): (f64, f64, f64),
    (ox, oy): (f64, f64),
) {
    let mut set = |r: usize, col: usize, v: f64| jac[(row + r) * n + col] = v;
    set(0, 0, -c * inv);
    set(0, 1, -s * inv);
    set(0, 2, oy * inv);
    set(1, 0, s * inv);
    set(1, 1, -c * inv);
    set(1, 2, -ox * inv);
}

/// One obstacle's three rows of the body-frame observation at `x` (`(cos, sin)` of the heading and
/// the inverse length scale given): its centre in the car's frame and its barrier distance
/// `rho - radius`, scaled, into `out`; with `jac`, their rows of the Jacobian (`3 x n`, zero on
/// entry).
fn obstacle_rows(
    x: &[f64],
    (c, s, inv): (f64, f64, f64),
    b: &CircularBarrier,
    out: &mut [f64],
    jac: Option<&mut [f64]>,
) {
    let (dx, dy) = (b.center[0] - x[0], b.center[1] - x[1]);
    let (ox, oy) = (c * dx + s * dy, -s * dx + c * dy);
    let (ex, ey) = (x[0] - b.center[0], x[1] - b.center[1]);
    let rho = (ex * ex + ey * ey).sqrt().max(1e-12);
    out[0] = ox * inv;
    out[1] = oy * inv;
    out[2] = (rho - b.radius) * inv;
    if let Some(jac) = jac {
        let n = jac.len() / 3;
        let (nx, ny) = (ex / rho, ey / rho);
        offset_rows(jac, n, 0, (c, s, inv), (ox, oy));
        jac[2 * n] = nx * inv;
        jac[2 * n + 1] = ny * inv;
    }
}

impl Features {
    /// State dimension.
    pub fn state_dim(&self) -> usize {
        match self.kind {
            SystemKind::FirstOrder => 3,
            SystemKind::SecondOrder => 6,
        }
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        let base = match self.frame {
            Frame::Body => 8,
            Frame::World => 6,
            Frame::Egocentric => 4 + RAYS,
        };
        base + if self.kind == SystemKind::SecondOrder {
            3
        } else {
            0
        } + 3 * self.barriers.len()
    }

    /// The body-frame observation (see the module docs), with its Jacobian when asked.
    fn observe_body(
        &self,
        x: &[f64],
        goal: &[f64],
        barriers: &[CircularBarrier],
        out: &mut [f64],
        mut jac: Option<&mut [f64]>,
    ) {
        let n = self.state_dim();
        if let Some(jac) = jac.as_deref_mut() {
            jac[..self.obs_dim() * n].fill(0.0);
        }
        let inv = 1.0 / self.length_scale;
        let (s, c) = x[2].sin_cos();
        // R^T d and its derivatives: d/dtheta (a, b) = (b, -a), d/dp = -R^T (for d = q - p).
        let rot = |dx: f64, dy: f64| (c * dx + s * dy, -s * dx + c * dy);
        let (gx, gy) = rot(goal[0] - x[0], goal[1] - x[1]);
        let (hs, hc) = (goal[2] - x[2]).sin_cos();
        let mut row = 0;
        let mut put = |v: f64, out: &mut [f64]| {
            out[row] = v;
            row += 1;
        };
        put(gx * inv, out);
        put(gy * inv, out);
        put(hc, out);
        put(hs, out);
        let ego = self.frame == Frame::Egocentric;
        let mut rays = [(0.0, [0.0; 3]); RAYS];
        if ego {
            for (k, ray) in rays.iter_mut().enumerate() {
                *ray = self.range(x, 2.0 * PI * k as f64 / RAYS as f64);
                put(ray.0 * inv, out);
            }
        } else {
            put(c, out);
            put(s, out);
            put((x[0] - self.centre[0]) * inv, out);
            put((x[1] - self.centre[1]) * inv, out);
        }
        let (mut vx, mut vy) = (0.0, 0.0);
        if self.kind == SystemKind::SecondOrder {
            (vx, vy) = rot(x[3], x[4]);
            put(vx, out);
            put(vy, out);
            put(x[5], out);
        }
        // The velocities follow the frame's own rows.
        let own = if ego { 4 + RAYS } else { 8 };
        let first = own
            + if self.kind == SystemKind::SecondOrder {
                3
            } else {
                0
            };
        debug_assert_eq!(row, first);
        for (o, b) in barriers.iter().enumerate() {
            let r = first + 3 * o;
            let jac_rows = jac.as_deref_mut().map(|j| &mut j[r * n..(r + 3) * n]);
            obstacle_rows(x, (c, s, inv), b, &mut out[r..r + 3], jac_rows);
        }
        let Some(jac) = jac else { return };
        let frame = BodyFrame {
            c,
            s,
            inv,
            goal: (gx, gy),
            heading: (hs, hc),
            velocity: (vx, vy),
        };
        self.body_jacobian(jac, n, &frame, ego.then_some(&rays), own);
    }

    /// The rows of the body-frame observation's Jacobian that do not depend on the obstacles:
    /// the goal offset, the relative heading, the rays (`rays`, egocentric) or the heading and
    /// position, and the velocities (second order, from row `own`).
    fn body_jacobian(
        &self,
        jac: &mut [f64],
        n: usize,
        frame: &BodyFrame,
        rays: Option<&[(f64, [f64; 3]); RAYS]>,
        own: usize,
    ) {
        let BodyFrame {
            c,
            s,
            inv,
            goal: (gx, gy),
            heading: (hs, hc),
            velocity: (vx, vy),
        } = *frame;
        offset_rows(jac, n, 0, (c, s, inv), (gx, gy));
        let mut set = |row: usize, col: usize, v: f64| jac[row * n + col] = v;
        // Relative heading.
        set(2, 2, hs);
        set(3, 2, -hc);
        if let Some(rays) = rays {
            for (k, (_, d)) in rays.iter().enumerate() {
                for (col, v) in d.iter().enumerate() {
                    set(4 + k, col, v * inv);
                }
            }
        } else {
            // Heading and position.
            set(4, 2, -s);
            set(5, 2, c);
            set(6, 0, inv);
            set(7, 1, inv);
        }
        if self.kind == SystemKind::SecondOrder {
            let v = own;
            set(v, 2, vy);
            set(v, 3, c);
            set(v, 4, s);
            set(v + 1, 2, -vx);
            set(v + 1, 3, -s);
            set(v + 1, 4, c);
            set(v + 2, 5, 1.0);
        }
    }

    /// The distance from the car's position to the arena's boundary along the ray at body-frame
    /// angle `phi`, clipped to `[0, L]`, with its derivative with respect to `(p_x, p_y, theta)`
    /// (zero where clipped). A ray leaves the rectangle through the nearest side it points to.
    fn range(&self, x: &[f64], phi: f64) -> (f64, [f64; 3]) {
        let (dy, dx) = (x[2] + phi).sin_cos();
        let mut best = (f64::INFINITY, [0.0; 3]);
        for (axis, dir, tan) in [(0, dx, dy), (1, dy, -dx)] {
            if dir.abs() < 1e-12 {
                continue;
            }
            // The side the ray points to along this axis.
            let side = self.arena[axis][usize::from(dir > 0.0)];
            let t = (side - x[axis]) / dir;
            if t < best.0 {
                // dt/dp_axis = -1 / dir; dt/dtheta = t * tan / dir (d dir / d theta = -tan for
                // x, where tan = sin; +cos for y, written -(-cos)).
                let mut d = [0.0; 3];
                d[axis] = -1.0 / dir;
                d[2] = t * tan / dir;
                best = (t, d);
            }
        }
        let top = self.length_scale;
        if best.0 >= top {
            (top, [0.0; 3])
        } else if best.0 <= 0.0 {
            (0.0, [0.0; 3])
        } else {
            best
        }
    }

    /// The observation of `x` for goal `goal`, written into `out`; with `jac`, also its
    /// Jacobian `d obs / d x`, row-major (`obs_dim x state_dim`).
    pub fn observe(&self, x: &[f64], goal: &[f64], out: &mut [f64], jac: Option<&mut [f64]>) {
        self.observe_among(x, goal, &self.barriers, out, jac);
    }

    /// [`Features::observe`] among the obstacles `barriers` (a task's own, as many as
    /// [`Features::barriers`]) instead of [`Features::barriers`].
    pub fn observe_among(
        &self,
        x: &[f64],
        goal: &[f64],
        barriers: &[CircularBarrier],
        out: &mut [f64],
        jac: Option<&mut [f64]>,
    ) {
        debug_assert_eq!(barriers.len(), self.barriers.len());
        if self.frame != Frame::World {
            return self.observe_body(x, goal, barriers, out, jac);
        }
        let n = self.state_dim();
        let (s, c) = x[2].sin_cos();
        let mut vals = vec![
            goal[0] - x[0],
            goal[1] - x[1],
            c,
            s,
            goal[2].cos(),
            goal[2].sin(),
        ];
        if self.kind == SystemKind::SecondOrder {
            vals.extend_from_slice(&x[3..6]);
        }
        for b in barriers {
            vals.extend([b.center[0] - x[0], b.center[1] - x[1], b.h(x)]);
        }
        out[..vals.len()].copy_from_slice(&vals);
        if let Some(jac) = jac {
            jac[..vals.len() * n].fill(0.0);
            let mut set = |row: usize, col: usize, v: f64| jac[row * n + col] = v;
            set(0, 0, -1.0);
            set(1, 1, -1.0);
            set(2, 2, -s);
            set(3, 2, c);
            let mut row = 6;
            if self.kind == SystemKind::SecondOrder {
                for k in 0..3 {
                    set(row + k, 3 + k, 1.0);
                }
                row += 3;
            }
            for b in barriers {
                set(row, 0, -1.0);
                set(row + 1, 1, -1.0);
                set(row + 2, 0, 2.0 * (x[0] - b.center[0]));
                set(row + 2, 1, 2.0 * (x[1] - b.center[1]));
                row += 3;
            }
        }
    }

    /// Squared distance to the goal, `||p - p_f||^2 + wrap(theta - theta_f)^2`.
    pub fn goal_error(&self, x: &[f64], goal: &[f64]) -> f64 {
        (x[0] - goal[0]).powi(2) + (x[1] - goal[1]).powi(2) + wrap_angle(x[2] - goal[2]).powi(2)
    }

    /// The per-step reward `-d (||p - p_f||^2 + wrap(theta - theta_f)^2) - b ||v||^2 - s`; with
    /// `grad`, also `dr/dx` (the wrapped angle has derivative 1 away from its jump).
    pub fn reward(&self, x: &[f64], goal: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let d = self.distance_weight;
        let dth = wrap_angle(x[2] - goal[2]);
        let mut r = -d * self.goal_error(x, goal) - self.step_penalty;
        let v2: f64 = if self.kind == SystemKind::SecondOrder {
            x[3..6].iter().map(|v| v * v).sum()
        } else {
            0.0
        };
        r -= self.velocity_weight * v2;
        if let Some(g) = grad {
            g[..self.state_dim()].fill(0.0);
            g[0] = -2.0 * d * (x[0] - goal[0]);
            g[1] = -2.0 * d * (x[1] - goal[1]);
            g[2] = -2.0 * d * dth;
            if self.kind == SystemKind::SecondOrder {
                for k in 3..6 {
                    g[k] = -2.0 * self.velocity_weight * x[k];
                }
            }
        }
        r
    }
}
