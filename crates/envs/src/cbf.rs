//! The CBF rows of the safety filter, written once for both of its paths: plain numbers (the
//! filter at execution, [`SafetyFilter::filter`](crate::SafetyFilter::filter)) and tape
//! variables (the filter in training,
//! [`SafetyFilter::filter_on_tape`](crate::SafetyFilter::filter_on_tape)).
//!
//! A row is `-c u <= rhs`, where `c` is the control part of the barrier's terms (`L_g h`, or
//! `L_g L_f h` for the HOCBF) and
//! - first order: `rhs = L_f h + kappa(h)`;
//! - second order: `rhs = L_f^2 h + alpha_1'(h) hdot + alpha_2(hdot + alpha_1(h))`.
//!
//! [`rhs`] holds these formulas; a [`RowArith`] evaluates them on a whole group of barriers at
//! once (all obstacles, or all walls), so each class-K function runs once per group.

use amcbf_nets::Kappa;
use amcbf_tape::{Tape, Var};

use crate::scenario::SystemKind;

/// Elementwise arithmetic on a group of barriers' values, and the group's class-K functions.
pub(crate) trait RowArith {
    /// The values of one term for every barrier of the group.
    type V;
    /// `a + b`.
    fn add(&mut self, a: &Self::V, b: &Self::V) -> Self::V;
    /// `a * b`.
    fn mul(&mut self, a: &Self::V, b: &Self::V) -> Self::V;
    /// `(alpha_i(z), alpha_i'(z))`.
    fn class_k(&mut self, i: usize, z: &Self::V) -> (Self::V, Self::V);
    /// `alpha_i(z)` alone (the same values as the first part of `class_k`).
    fn class_k_value(&mut self, i: usize, z: &Self::V) -> Self::V;
    /// The last function's context gate `g(c)`, or `None` when the functions take no context.
    fn gate(&mut self, c: &Self::V) -> Option<Self::V>;
}

/// The terms of a group of barriers that enter the right-hand side.
pub(crate) enum Terms<V> {
    /// `h`, `L_f h`.
    First { h: V, lf_h: V },
    /// `h`, `hdot`, `L_f^2 h`.
    Second { h: V, hdot: V, lf2_h: V },
}

/// The right-hand sides of a group of CBF rows (see the module docs). With a context `c` (one
/// value a barrier) and contextual functions, the last function (`kappa`, or `alpha_2`) is
/// `g(c)` times its network: `kappa(h; c) = g(c) k(h)`.
pub(crate) fn rhs<A: RowArith>(a: &mut A, terms: Terms<A::V>, c: Option<&A::V>) -> A::V {
    let gated = |a: &mut A, k: A::V| match c.and_then(|c| a.gate(c)) {
        Some(g) => a.mul(&g, &k),
        None => k,
    };
    match terms {
        Terms::First { h, lf_h } => {
            let kappa = a.class_k_value(0, &h);
            let kappa = gated(a, kappa);
            a.add(&lf_h, &kappa)
        }
        Terms::Second { h, hdot, lf2_h } => {
            let (a1, a1_slope) = a.class_k(0, &h);
            let psi = a.add(&hdot, &a1);
            let a2 = a.class_k_value(1, &psi);
            let a2 = gated(a, a2);
            let damp = a.mul(&a1_slope, &hdot);
            let s = a.add(&lf2_h, &damp);
            a.add(&s, &a2)
        }
    }
}

/// Where the control part starts among a barrier's terms (after `h, L_f h`, or after
/// `h, hdot, L_f^2 h`).
pub(crate) fn control_offset(kind: SystemKind) -> usize {
    match kind {
        SystemKind::FirstOrder => 2,
        SystemKind::SecondOrder => 3,
    }
}

/// Plain arithmetic: one `f64` per barrier, with the group's class-K functions.
pub(crate) struct Plain<'a>(pub &'a Kappa);

impl RowArith for Plain<'_> {
    type V = Vec<f64>;
    fn add(&mut self, a: &Vec<f64>, b: &Vec<f64>) -> Vec<f64> {
        a.iter().zip(b).map(|(x, y)| x + y).collect()
    }
    fn mul(&mut self, a: &Vec<f64>, b: &Vec<f64>) -> Vec<f64> {
        a.iter().zip(b).map(|(x, y)| x * y).collect()
    }
    fn class_k(&mut self, i: usize, z: &Vec<f64>) -> (Vec<f64>, Vec<f64>) {
        self.0.eval(i, z)
    }
    fn class_k_value(&mut self, i: usize, z: &Vec<f64>) -> Vec<f64> {
        self.0.value(i, z)
    }
    fn gate(&mut self, c: &Vec<f64>) -> Option<Vec<f64>> {
        self.0.gate().map(|g| g.values(c))
    }
}

/// The terms of a group, each made by `term(t)` from its index `t` in a barrier's terms.
fn terms_with<V>(kind: SystemKind, mut term: impl FnMut(usize) -> V) -> Terms<V> {
    match kind {
        SystemKind::FirstOrder => Terms::First {
            h: term(0),
            lf_h: term(1),
        },
        SystemKind::SecondOrder => Terms::Second {
            h: term(0),
            hdot: term(1),
            lf2_h: term(2),
        },
    }
}

/// The terms of the group's barriers `0..count` from a flat buffer (`per` terms a barrier, the
/// layout of [`crate::barrier_terms_on_tape`]).
pub(crate) fn plain_terms(kind: SystemKind, flat: &[f64], count: usize) -> Terms<Vec<f64>> {
    let per = terms_per_obstacle(kind);
    terms_with(kind, |t| (0..count).map(|o| flat[o * per + t]).collect())
}

/// Tape arithmetic: a `1 x (count B)` row, the barriers side by side, with the group's class-K
/// functions and their variables (one slice a function, see [`Kappa::split`], and the gate's,
/// see [`Kappa::gate_vars`]).
pub(crate) struct OnTape<'t, 'a> {
    pub tape: &'t mut Tape,
    pub kappa: &'a Kappa,
    pub vars: &'a [&'a [Var]],
    pub gate_vars: &'a [Var],
}

impl RowArith for OnTape<'_, '_> {
    type V = Var;
    fn add(&mut self, a: &Var, b: &Var) -> Var {
        self.tape.add(*a, *b)
    }
    fn mul(&mut self, a: &Var, b: &Var) -> Var {
        self.tape.mul(*a, *b)
    }
    fn class_k(&mut self, i: usize, z: &Var) -> (Var, Var) {
        let vars = self.vars.get(i).copied().unwrap_or(&[]);
        self.kappa.get(i).eval_with_derivative(self.tape, vars, *z)
    }
    fn class_k_value(&mut self, i: usize, z: &Var) -> Var {
        let vars = self.vars.get(i).copied().unwrap_or(&[]);
        self.kappa.get(i).eval(self.tape, vars, *z)
    }
    fn gate(&mut self, c: &Var) -> Option<Var> {
        let gate = self.kappa.gate()?;
        Some(gate.on_tape(self.tape, self.gate_vars, *c))
    }
}

/// The terms of `count` barriers from the terms matrix `terms` (`per count x B`), each term's
/// rows side by side as `1 x (count B)`.
pub(crate) fn tape_terms(
    tape: &mut Tape,
    kind: SystemKind,
    terms: Var,
    count: usize,
) -> Terms<Var> {
    let per = terms_per_obstacle(kind);
    terms_with(kind, |t| {
        let rows: Vec<usize> = (0..count).map(|o| o * per + t).collect();
        tape.rows_side_by_side(terms, &rows)
    })
}

/// Rows per obstacle of [`barrier_terms_on_tape`](crate::barrier_terms_on_tape).
pub fn terms_per_obstacle(kind: SystemKind) -> usize {
    match kind {
        SystemKind::FirstOrder => 5,
        SystemKind::SecondOrder => 6,
    }
}
