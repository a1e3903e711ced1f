use std::sync::Arc;

use amcbf_dynamics::{CircularBarrier, ControlAffine, DubinsSecondOrder};
use amcbf_qp::{
    qp_layer, BatchLayer, Outcome, QpInputs, QpLayer, QpProblem, QpSettings, QpSpec, QpStatus,
    Relaxation,
};
use amcbf_tape::{Mat, Tape, Var};

use crate::env::Car;
use crate::scenario::{Scenario, SystemKind};
use crate::tape_ops::{barrier_terms_of, terms_per_obstacle, wall_terms_on_tape};
use crate::walls::Wall;
use amcbf_nets::{Bound, Kappa};

/// The result of filtering one action.
#[derive(Clone, Debug, PartialEq)]
pub struct Filtered {
    /// The applied action `u_R`.
    pub u: Vec<f64>,
    /// Whether the hard CBF-QP was infeasible (the relaxed action was applied).
    pub infeasible: bool,
    /// Status of the problem solved last.
    pub status: QpStatus,
    /// Largest slack of the relaxed solve (0 when feasible).
    pub max_slack: f64,
}

/// The CBF safety filter `u_R = argmin ||u - u_RL||^2` subject to one CBF row per obstacle (the
/// HOCBF row for the second-order car) and the input limits. On an infeasible hard problem it
/// applies the relaxed action (slack on the CBF rows, limits hard) and reports the event.
pub struct SafetyFilter {
    kind: SystemKind,
    car: Car,
    barriers: Vec<CircularBarrier>,
    walls: Vec<Wall>,
    wall_gains: Vec<f64>,
    bounds: Option<(Vec<f64>, Vec<f64>)>,
    norm: Option<f64>,
    /// Number of controls (the QP's variables).
    controls: usize,
    layer: QpLayer,
    /// The layer of [`SafetyFilter::filter_on_tape`] (shared by clones).
    batch: Arc<BatchLayer>,
    relax: Relaxation,
}

/// The filter's constraint rows at one state: `G u <= h`.
#[allow(non_snake_case)]
pub struct Rows {
    /// `G` (`obstacles x 3`).
    pub G: Mat<f64>,
    /// `h`.
    pub h: Vec<f64>,
}

impl SafetyFilter {
    /// The filter of a scenario.
    pub fn new(scenario: &Scenario) -> Self {
        let limits = &scenario.system.limits;
        Self {
            kind: scenario.system.kind,
            car: Car(scenario.system.kind),
            // The filter's barriers carry the scenario's margin: h_f = h - margin.
            barriers: scenario
                .obstacles
                .iter()
                .map(|o| CircularBarrier {
                    center: o.center,
                    radius: (o.radius * o.radius + scenario.filter.margin).sqrt(),
                })
                .collect(),
            walls: if scenario.filter.arena_walls {
                Wall::of_arena(&scenario.arena, scenario.filter.wall_inset)
            } else {
                Vec::new()
            },
            wall_gains: scenario
                .filter
                .wall_gains
                .clone()
                .unwrap_or_else(|| scenario.class_k.linear_gains.clone()),
            bounds: limits
                .bounds
                .as_ref()
                .map(|b| (b.lower.clone(), b.upper.clone())),
            norm: limits.norm,
            controls: Car(scenario.system.kind).control_dim(),
            layer: QpLayer::new(QpSettings::default()),
            batch: Arc::new(BatchLayer::serial(QpSettings::default())),
            relax: Relaxation::default(),
        }
    }

    /// The same filter with `layer` for [`SafetyFilter::filter_on_tape`], e.g. a
    /// [`BatchLayer::new`] on several threads for large batches (results do not depend on the
    /// thread count).
    pub fn with_batch_layer(mut self, layer: Arc<BatchLayer>) -> Self {
        self.batch = layer;
        self
    }

    /// The CBF rows at state `x`: first order `-L_g h u <= L_f h + kappa(h)`; second order
    /// `-L_g L_f h u <= L_f^2 h + alpha_1'(h) hdot + alpha_2(hdot + alpha_1(h))`.
    pub fn rows(&self, x: &[f64], kappa: &Kappa) -> Rows {
        let k = self.barriers.len();
        let mut g = Mat::zeros(k + self.walls.len(), self.controls);
        let mut h = vec![0.0; k + self.walls.len()];
        let per = terms_per_obstacle(self.kind);
        let mut terms = [0.0; 4 * 6];
        let mut grad = [0.0; 4 * 6 * 6];
        let nw = self.walls.len();
        Wall::terms_of_all(
            &self.walls,
            &self.car,
            self.kind,
            x,
            &mut terms[..nw * per],
            &mut grad,
        );
        for w in 0..nw {
            let t = &terms[w * per..(w + 1) * per];
            let r = k + w;
            match self.kind {
                SystemKind::FirstOrder => {
                    for j in 0..self.controls {
                        g[(r, j)] = -t[2 + j];
                    }
                    h[r] = t[1] + self.wall_gains[0] * t[0];
                }
                SystemKind::SecondOrder => {
                    let (k1, k2) = (self.wall_gains[0], self.wall_gains[1]);
                    for j in 0..self.controls {
                        g[(r, j)] = -t[3 + j];
                    }
                    h[r] = t[2] + k1 * t[1] + k2 * (t[1] + k1 * t[0]);
                }
            }
        }
        match self.kind {
            SystemKind::FirstOrder => {
                let terms: Vec<_> = self.barriers.iter().map(|b| b.rd1(&self.car, x)).collect();
                let (kap, _) = kappa.eval(0, &terms.iter().map(|t| t.h).collect::<Vec<_>>());
                for (i, t) in terms.iter().enumerate() {
                    for j in 0..self.controls {
                        g[(i, j)] = -t.lg_h[j];
                    }
                    h[i] = t.lf_h + kap[i];
                }
            }
            SystemKind::SecondOrder => {
                let terms: Vec<_> = self
                    .barriers
                    .iter()
                    .map(|b| b.rd2(&DubinsSecondOrder, x))
                    .collect();
                let (a1, a1z) = kappa.eval(0, &terms.iter().map(|t| t.h).collect::<Vec<_>>());
                let psi: Vec<f64> = terms.iter().zip(&a1).map(|(t, a)| t.hdot + a).collect();
                let (a2, _) = kappa.eval(1, &psi);
                for (i, t) in terms.iter().enumerate() {
                    for j in 0..self.controls {
                        g[(i, j)] = -t.lg_lf_h[j];
                    }
                    h[i] = t.lf2_h + a1z[i] * t.hdot + a2[i];
                }
            }
        }
        Rows { G: g, h }
    }

    fn problem(&self, u_rl: &[f64], rows: Rows) -> Option<QpProblem> {
        let mut p = QpProblem::filter(u_rl, rows.G, rows.h).ok()?;
        if let Some((l, u)) = &self.bounds {
            p = p.with_box(l.clone(), u.clone()).ok()?;
        }
        if let Some(r) = self.norm {
            p = p.with_norm_bound(r).ok()?;
        }
        Some(p)
    }

    /// Filters one action at state `x`. A state or action that makes the problem invalid
    /// (non-finite values) gives the zero action with status `numerical_error`.
    pub fn filter(&mut self, x: &[f64], u_rl: &[f64], kappa: &Kappa) -> Filtered {
        let rows = self.rows(x, kappa);
        let Some(p) = self.problem(u_rl, rows) else {
            return Filtered {
                u: vec![0.0; self.controls],
                infeasible: false,
                status: QpStatus::NumericalError,
                max_slack: 0.0,
            };
        };
        let sol = self
            .layer
            .solve_or_relax(&p, &self.relax)
            .expect("default relaxation is valid");
        let usable = sol.status.has_solution();
        Filtered {
            u: if usable {
                sol.u.clone()
            } else {
                vec![0.0; self.controls]
            },
            infeasible: sol.is_relaxed(),
            status: sol.status,
            max_slack: sol.relax_slack.iter().fold(0.0, |a: f64, s| a.max(*s)),
        }
    }

    /// The filter on the tape for a batch: `u_R` (`3 x B`) from states `x` (`n x B`) and proposed
    /// actions `u_rl` (`3 x B`), differentiable with respect to both and to the class-K
    /// parameters bound in `kappa` (trainable or frozen, see [`Bound`]).
    pub fn filter_on_tape(
        &self,
        tape: &mut Tape,
        x: Var,
        u_rl: Var,
        kappa: &Bound<'_, Kappa>,
    ) -> (Var, Vec<Outcome>) {
        let (_, b) = tape.shape(x);
        let k = self.barriers.len();
        let per = terms_per_obstacle(self.kind);
        let q = tape.scale(u_rl, -2.0);
        let bounds = self.bounds.as_ref().map(|(l, u)| {
            let lo = tape.constant(Mat::from_fn(self.controls, b, |i, _| l[i]));
            let hi = tape.constant(Mat::from_fn(self.controls, b, |i, _| u[i]));
            (lo, hi)
        });
        let spec = QpSpec {
            Q: Mat::from_fn(
                self.controls,
                self.controls,
                |i, j| if i == j { 2.0 } else { 0.0 },
            ),
            norm_bound: self.norm,
            relax: Some(self.relax.clone()),
        };
        if k + self.walls.len() == 0 {
            let (g, h) = (
                tape.constant(Mat::zeros(0, b)),
                tape.constant(Mat::zeros(0, b)),
            );
            return qp_layer(tape, &self.batch, &spec, QpInputs { q, G: g, h, bounds });
        }
        let (mut g_rows, mut h_rows) = (Vec::new(), Vec::new());
        if k > 0 {
            let kvars = kappa.model.split(&kappa.vars);
            self.obstacle_rows_on_tape(tape, x, kappa.model, &kvars, &mut g_rows, &mut h_rows);
        }
        if !self.walls.is_empty() {
            let wt = wall_terms_on_tape(tape, &self.walls, self.kind, self.car, x);
            let row = |tape: &mut Tape, w: usize, t: usize| tape.slice_rows(wt, w * per + t, 1);
            for w in 0..self.walls.len() {
                let h0 = row(tape, w, 0);
                match self.kind {
                    SystemKind::FirstOrder => {
                        let lf = row(tape, w, 1);
                        let kh = tape.scale(h0, self.wall_gains[0]);
                        h_rows.push(tape.add(lf, kh));
                        let lg = tape.slice_rows(wt, w * per + 2, self.controls);
                        g_rows.push(tape.neg(lg));
                    }
                    SystemKind::SecondOrder => {
                        let (k1, k2) = (self.wall_gains[0], self.wall_gains[1]);
                        let hd = row(tape, w, 1);
                        let lf2 = row(tape, w, 2);
                        // L_f^2 h + (k1 + k2) hdot + k1 k2 h.
                        let a = tape.scale(hd, k1 + k2);
                        let c = tape.scale(h0, k1 * k2);
                        let s = tape.add(lf2, a);
                        h_rows.push(tape.add(s, c));
                        let lglf = tape.slice_rows(wt, w * per + 3, self.controls);
                        g_rows.push(tape.neg(lglf));
                    }
                }
            }
        }
        let g = tape.concat_rows(&g_rows);
        let h = tape.concat_rows(&h_rows);
        qp_layer(tape, &self.batch, &spec, QpInputs { q, G: g, h, bounds })
    }

    /// The obstacles' CBF rows on the tape, appended to `g_rows` and `h_rows`.
    fn obstacle_rows_on_tape(
        &self,
        tape: &mut Tape,
        x: Var,
        kappa: &Kappa,
        kvars: &[&[Var]],
        g_rows: &mut Vec<Var>,
        h_rows: &mut Vec<Var>,
    ) {
        let (_, b) = tape.shape(x);
        let k = self.barriers.len();
        let per = terms_per_obstacle(self.kind);
        let terms = barrier_terms_of(tape, &self.barriers, self.kind, self.car, x);
        let row = |tape: &mut Tape, o: usize, t: usize| tape.slice_rows(terms, o * per + t, 1);
        // Every obstacle's h side by side, so each class-K function runs once on 1 x (k B).
        let hs: Vec<Var> = (0..k).map(|o| row(tape, o, 0)).collect();
        let h_all = tape.concat_cols(&hs);
        match self.kind {
            SystemKind::FirstOrder => {
                let kap = kappa.get(0).eval(tape, kvars[0], h_all);
                for o in 0..k {
                    let lf = row(tape, o, 1);
                    let kap_o = tape.slice_cols(kap, o * b, b);
                    h_rows.push(tape.add(lf, kap_o));
                    let lg = tape.slice_rows(terms, o * per + 2, self.controls);
                    g_rows.push(tape.neg(lg));
                }
            }
            SystemKind::SecondOrder => {
                let (a1, a1z) = kappa.get(0).eval_with_derivative(tape, kvars[0], h_all);
                let hdots: Vec<Var> = (0..k).map(|o| row(tape, o, 1)).collect();
                let hdot_all = tape.concat_cols(&hdots);
                let psi = tape.add(hdot_all, a1);
                let a2 = kappa.get(1).eval(tape, kvars[1], psi);
                let damp = tape.mul(a1z, hdot_all);
                for o in 0..k {
                    let lf2 = row(tape, o, 2);
                    let d_o = tape.slice_cols(damp, o * b, b);
                    let a2_o = tape.slice_cols(a2, o * b, b);
                    let s = tape.add(lf2, d_o);
                    h_rows.push(tape.add(s, a2_o));
                    let lglf = tape.slice_rows(terms, o * per + 3, self.controls);
                    g_rows.push(tape.neg(lglf));
                }
            }
        }
    }
}
