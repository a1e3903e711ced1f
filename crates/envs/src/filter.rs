use std::sync::Arc;

use amcbf_dynamics::{CircularBarrier, ControlAffine};
use amcbf_qp::{
    qp_layer, BatchLayer, Outcome, QpInputs, QpLayer, QpProblem, QpSolution, QpSpec, QpStatus,
    Relaxation,
};
use amcbf_tape::{Mat, Tape, Var};

use crate::car::Car;
use crate::cbf::{control_offset, plain_terms, rhs, tape_terms, terms_per_obstacle, OnTape, Plain};
use crate::scenario::{Scenario, SystemKind};
use crate::tape_ops::{barrier_terms_of, obstacle_terms_of_all, wall_terms_on_tape, Obstacles};
use crate::task::with_margin;
use crate::walls::Wall;
use amcbf_nets::{Bound, Kappa, LinearClassK};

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
    /// The scenario's margin on every barrier: `h_f = h - margin`.
    margin: f64,
    walls: Vec<Wall>,
    /// The walls' fixed linear class-K functions.
    wall_kappa: Kappa,
    bounds: Option<(Vec<f64>, Vec<f64>)>,
    norm: Option<f64>,
    /// Number of controls (the QP's variables).
    controls: usize,
    layer: QpLayer,
    /// The problem and solution [`SafetyFilter::filter`] refills.
    scratch: Scratch,
    /// The layer of [`SafetyFilter::filter_on_tape`] (shared by clones).
    batch: Arc<BatchLayer>,
    relax: Relaxation,
}

/// What [`SafetyFilter::filter`] keeps from one call to the next: the barrier terms, the rows
/// `G`, the objective (`Q = 2 I`, `q = -2 u_rl`), the problem and its solution.
struct Scratch {
    terms: Vec<f64>,
    g: Mat<f64>,
    two_i: Mat<f64>,
    q: Vec<f64>,
    problem: Option<QpProblem>,
    sol: Option<QpSolution>,
}

impl Scratch {
    fn new(controls: usize) -> Self {
        Self {
            terms: Vec::new(),
            g: Mat::new(),
            two_i: Mat::from_fn(controls, controls, |i, j| if i == j { 2.0 } else { 0.0 }),
            q: Vec::new(),
            problem: None,
            sol: None,
        }
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Self::new(0)
    }
}

/// The smallest barrier-gradient norm an approach speed divides by (the gradient vanishes only
/// at an obstacle's centre, far inside it).
const NORMAL_FLOOR: f64 = 1e-9;

/// A group of barriers on the tape: their terms (`per count x B`), class-K functions and
/// variables, and the context of contextual functions (`1 x (count B)`).
struct Group<'a> {
    terms: Var,
    count: usize,
    kappa: &'a Kappa,
    vars: &'a [&'a [Var]],
    gate_vars: &'a [Var],
    context: Option<Var>,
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
                .barriers()
                .iter()
                .map(|b| with_margin(b, scenario.filter.margin))
                .collect(),
            margin: scenario.filter.margin,
            walls: if scenario.filter.arena_walls {
                Wall::of_arena(&scenario.arena, scenario.filter.wall_inset)
            } else {
                Vec::new()
            },
            // The scenario validated the gains as positive and finite.
            wall_kappa: Kappa::Linear(
                scenario
                    .filter
                    .wall_gains
                    .as_ref()
                    .unwrap_or(&scenario.class_k.linear_gains)
                    .iter()
                    .map(|&gain| LinearClassK { gain })
                    .collect(),
            ),
            bounds: limits
                .bounds
                .as_ref()
                .map(|b| (b.lower.clone(), b.upper.clone())),
            norm: limits.norm,
            controls: Car(scenario.system.kind).control_dim(),
            layer: QpLayer::default(),
            scratch: Scratch::new(Car(scenario.system.kind).control_dim()),
            batch: Arc::new(BatchLayer::default()),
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

    /// The filter of the obstacles `obstacles` (an episode's task; as many as the scenario's),
    /// with the scenario's margin.
    pub fn set_obstacles(&mut self, obstacles: &[CircularBarrier]) {
        let margin = self.margin;
        self.barriers.clear();
        self.barriers
            .extend(obstacles.iter().map(|b| with_margin(b, margin)));
    }

    /// The CBF rows at state `x`: first order `-L_g h u <= L_f h + kappa(h)`; second order
    /// `-L_g L_f h u <= L_f^2 h + alpha_1'(h) hdot + alpha_2(hdot + alpha_1(h))`. Contextual
    /// functions ([`Kappa::Contextual`]) see each obstacle's approach speed (see
    /// [`SafetyFilter::filter`]), which on the first-order car is that of the proposed `u_rl`.
    pub fn rows(&self, x: &[f64], u_rl: &[f64], kappa: &Kappa) -> Rows {
        let (mut terms, mut g) = (Vec::new(), Mat::new());
        let h = self.rows_into(x, u_rl, kappa, &mut terms, &mut g);
        Rows { G: g, h }
    }

    /// [`SafetyFilter::rows`] into `g` (resized when its shape differs) with `terms` as scratch;
    /// returns `h`.
    fn rows_into(
        &self,
        x: &[f64],
        u_rl: &[f64],
        kappa: &Kappa,
        terms: &mut Vec<f64>,
        g: &mut Mat<f64>,
    ) -> Vec<f64> {
        let (k, nw) = (self.barriers.len(), self.walls.len());
        let per = terms_per_obstacle(self.kind);
        terms.clear();
        terms.resize(per * (k + nw), 0.0);
        let (obstacle_terms, wall_terms) = terms.split_at_mut(per * k);
        obstacle_terms_of_all(&self.barriers, self.kind, self.car, x, obstacle_terms, None);
        Wall::terms_of_all(&self.walls, &self.car, self.kind, x, wall_terms, None);
        let off = control_offset(self.kind);
        if g.nrows() != k + nw || g.ncols() != self.controls {
            *g = Mat::zeros(k + nw, self.controls);
        }
        for r in 0..k + nw {
            for j in 0..self.controls {
                g[(r, j)] = -terms[r * per + off + j];
            }
        }
        let context = kappa
            .gate()
            .map(|_| self.approach_speeds(&terms[..per * k], u_rl));
        let mut h = rhs(
            &mut Plain(kappa),
            plain_terms(self.kind, terms, k),
            context.as_ref(),
        );
        h.extend(rhs(
            &mut Plain(&self.wall_kappa),
            plain_terms(self.kind, &terms[per * k..], nw),
            None,
        ));
        h
    }

    /// Each obstacle's approach speed along its barrier's normal, from its terms (`per` a
    /// barrier): `-c . u_rl / |c|` on the first-order car (`c = L_g h`, whose norm is `|grad_p
    /// h|`: the speed at which the proposed action closes on the obstacle), `-hdot / |c|` on the
    /// second-order car (`c = L_g L_f h`: the speed at which the car closes on it now). Scalars
    /// of the car relative to the obstacle: the same for congruent tasks.
    fn approach_speeds(&self, terms: &[f64], u_rl: &[f64]) -> Vec<f64> {
        let per = terms_per_obstacle(self.kind);
        let off = control_offset(self.kind);
        terms
            .chunks(per)
            .map(|t| {
                let c = &t[off..off + self.controls];
                let norm = c
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt()
                    .max(NORMAL_FLOOR);
                let closing = match self.kind {
                    SystemKind::FirstOrder => -c.iter().zip(u_rl).map(|(c, u)| c * u).sum::<f64>(),
                    SystemKind::SecondOrder => -t[1],
                };
                closing / norm
            })
            .collect()
    }

    /// [`SafetyFilter::approach_speeds`] on the tape: `1 x (k B)`, the obstacles side by side
    /// as [`tape_terms`] lays them out.
    fn approach_speeds_on_tape(&self, tape: &mut Tape, terms: Var, u_rl: Var, k: usize) -> Var {
        let per = terms_per_obstacle(self.kind);
        let off = control_offset(self.kind);
        let rows = |j: usize| (0..k).map(|o| o * per + j).collect::<Vec<usize>>();
        let mut closing = None;
        let mut norm2 = None;
        for j in 0..self.controls {
            let c = tape.rows_side_by_side(terms, &rows(off + j));
            let c2 = tape.square(c);
            norm2 = Some(match norm2 {
                Some(n) => tape.add(n, c2),
                None => c2,
            });
            if self.kind == SystemKind::FirstOrder {
                let u = tape.rows_side_by_side(u_rl, &vec![j; k]);
                let cu = tape.mul(c, u);
                closing = Some(match closing {
                    Some(s) => tape.add(s, cu),
                    None => cu,
                });
            }
        }
        let closing = match closing {
            Some(s) => s,
            None => tape.rows_side_by_side(terms, &rows(1)),
        };
        let closing = tape.neg(closing);
        let norm = tape.sqrt(norm2.expect("the car has controls"));
        let norm = tape.clamp(norm, NORMAL_FLOOR, f64::INFINITY);
        let inv = tape.recip(norm);
        tape.mul(closing, inv)
    }

    /// Filters one action at state `x`. A state or action that makes the problem invalid
    /// (non-finite values) gives the zero action with status `numerical_error`. The problem and
    /// its solution are refilled in place from one call to the next.
    pub fn filter(&mut self, x: &[f64], u_rl: &[f64], kappa: &Kappa) -> Filtered {
        let mut scratch = std::mem::take(&mut self.scratch);
        let h = self.rows_into(x, u_rl, kappa, &mut scratch.terms, &mut scratch.g);
        let filtered = self.solve_in(&mut scratch, u_rl, &h);
        self.scratch = scratch;
        filtered
    }

    /// The filter's QP with rows `scratch.g`, `h`, solved into the scratch's solution.
    fn solve_in(&mut self, scratch: &mut Scratch, u_rl: &[f64], h: &[f64]) -> Filtered {
        let failed = |controls| Filtered {
            u: vec![0.0; controls],
            infeasible: false,
            status: QpStatus::NumericalError,
            max_slack: 0.0,
        };
        if u_rl.len() != self.controls {
            return failed(self.controls);
        }
        scratch.q.clear();
        scratch.q.extend(u_rl.iter().map(|v| -2.0 * v));
        let (lower, upper) = match &self.bounds {
            Some((l, u)) => (Some(l.as_slice()), Some(u.as_slice())),
            None => (None, None),
        };
        let set = match &mut scratch.problem {
            Some(p) => p
                .set_parts(
                    scratch.two_i.as_ref(),
                    &scratch.q,
                    scratch.g.as_ref(),
                    h,
                    lower,
                    upper,
                    self.norm,
                )
                .is_ok(),
            None => match QpProblem::from_parts(
                scratch.two_i.clone(),
                scratch.q.clone(),
                scratch.g.clone(),
                h.to_vec(),
                lower.map(<[f64]>::to_vec),
                upper.map(<[f64]>::to_vec),
                self.norm,
            ) {
                Ok(p) => {
                    scratch.problem = Some(p);
                    true
                }
                Err(_) => false,
            },
        };
        let Some(p) = scratch.problem.as_ref().filter(|_| set) else {
            return failed(self.controls);
        };
        let sol = match &mut scratch.sol {
            Some(sol) => {
                self.layer.solve_or_relax_into(p, &self.relax, sol);
                sol
            }
            None => scratch
                .sol
                .insert(self.layer.solve_or_relax(p, &self.relax)),
        };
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
        self.filter_on_tape_in(tape, x, None, u_rl, kappa)
    }

    /// [`SafetyFilter::filter_on_tape`] with each column's obstacles from its task's rows
    /// (`task`, `task_dim x B`, see [`crate::task_rows`]; the filter's margin is applied), or the
    /// filter's own obstacles without `task`.
    pub fn filter_on_tape_in(
        &self,
        tape: &mut Tape,
        x: Var,
        task: Option<Var>,
        u_rl: Var,
        kappa: &Bound<'_, Kappa>,
    ) -> (Var, Vec<Outcome>) {
        let (_, b) = tape.shape(x);
        let k = self.barriers.len();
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
            let obstacles = match task {
                Some(task) => Obstacles::Task {
                    task,
                    fallback: &self.barriers,
                    margin: self.margin,
                },
                None => Obstacles::Fixed(&self.barriers),
            };
            let terms = barrier_terms_of(tape, obstacles, self.kind, self.car, x);
            let vars = kappa.model.split(&kappa.vars);
            let gate_vars = kappa.model.gate_vars(&kappa.vars).unwrap_or(&[]);
            let context = kappa
                .model
                .gate()
                .map(|_| self.approach_speeds_on_tape(tape, terms, u_rl, k));
            let group = Group {
                terms,
                count: k,
                kappa: kappa.model,
                vars: &vars,
                gate_vars,
                context,
            };
            self.group_rows_on_tape(tape, group, &mut g_rows, &mut h_rows);
        }
        if !self.walls.is_empty() {
            let terms = wall_terms_on_tape(tape, &self.walls, self.kind, self.car, x);
            let group = Group {
                terms,
                count: self.walls.len(),
                kappa: &self.wall_kappa,
                vars: &[],
                gate_vars: &[],
                context: None,
            };
            self.group_rows_on_tape(tape, group, &mut g_rows, &mut h_rows);
        }
        let g = tape.concat_rows(&g_rows);
        let h = tape.concat_rows(&h_rows);
        qp_layer(tape, &self.batch, &spec, QpInputs { q, G: g, h, bounds })
    }

    /// The CBF rows on the tape of a group of barriers (the obstacles, or the walls), appended
    /// to `g_rows` and `h_rows`.
    fn group_rows_on_tape(
        &self,
        tape: &mut Tape,
        group: Group<'_>,
        g_rows: &mut Vec<Var>,
        h_rows: &mut Vec<Var>,
    ) {
        let Group {
            terms,
            count,
            kappa,
            vars,
            gate_vars,
            context,
        } = group;
        let b = tape.shape(terms).1;
        let per = terms_per_obstacle(self.kind);
        let off = control_offset(self.kind);
        let group = tape_terms(tape, self.kind, terms, count);
        let mut arith = OnTape {
            tape,
            kappa,
            vars,
            gate_vars,
        };
        let all = rhs(&mut arith, group, context.as_ref());
        debug_assert_eq!(tape.shape(all).1, count * b);
        h_rows.push(tape.fold_row(all, count));
        let starts: Vec<usize> = (0..count).map(|o| o * per + off).collect();
        let c = tape.row_blocks(terms, &starts, self.controls);
        g_rows.push(tape.neg(c));
    }
}
