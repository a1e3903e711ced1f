//! The class-K functions of one safety filter, as a set: `kappa` for a CBF of relative degree 1,
//! `(alpha_1, alpha_2)` for a HOCBF of relative degree 2; fixed linear gains (the baseline) or
//! learned networks (AM-CBF).

use amcbf_tape::{Mat, Tape, Var};
use rand::Rng;

use crate::class_k::{ClassK, ClassKNet, LinearClassK, MonotoneActivation};
use crate::discrete::DiscreteClassK;
use crate::error::NetsError;
use crate::params::Params;

/// A set of class-K functions, one per CBF order.
#[derive(Clone, Debug, PartialEq)]
pub enum Kappa {
    /// `k z` per function.
    Linear(Vec<LinearClassK>),
    /// Class-K networks.
    Network(Vec<ClassKNet>),
    /// The learned functions of the discrete-time CBF condition, `gamma(z) z / dt`.
    Discrete(Vec<DiscreteClassK>),
}

/// How the networks of [`Kappa::networks`] are built.
#[derive(Clone, Debug, PartialEq)]
pub struct NetworkSpec<'a> {
    /// Hidden sizes of each network.
    pub hidden: &'a [usize],
    /// The linear part `eps z` that keeps each function strictly increasing.
    pub eps: f64,
    /// A slope bound built into each network (see [`ClassKNet::with_max_slope`]).
    pub max_slope: Option<f64>,
    /// Start network `i` with `kappa'(0) = start_gains[i]` (see
    /// [`ClassKNet::match_slope_at_zero`]); `None` keeps the random initialisation.
    pub start_gains: Option<&'a [f64]>,
}

impl Kappa {
    /// Fixed linear functions `gains[i] z`.
    pub fn linear(gains: &[f64]) -> Result<Self, NetsError> {
        let fns = gains
            .iter()
            .map(|&g| LinearClassK::new(g))
            .collect::<Result<_, _>>()?;
        Ok(Kappa::Linear(fns))
    }

    /// `count` fresh networks, seeded by `rng`.
    pub fn networks(
        count: usize,
        spec: &NetworkSpec<'_>,
        rng: &mut impl Rng,
    ) -> Result<Self, NetsError> {
        let fns = (0..count)
            .map(|i| {
                let mut net =
                    ClassKNet::new(spec.hidden, MonotoneActivation::Softplus, spec.eps, rng)?;
                if let Some(l) = spec.max_slope {
                    net = net.with_max_slope(l)?;
                }
                match spec.start_gains.and_then(|g| g.get(i)) {
                    Some(&g) => net.match_slope_at_zero(g),
                    None => Ok(net),
                }
            })
            .collect::<Result<_, _>>()?;
        Ok(Kappa::Network(fns))
    }

    /// `count` fresh discrete-time functions for a system sampled every `dt`, seeded by `rng`;
    /// function `i` starts at `start_gains[i] z` when given (see
    /// [`DiscreteClassK::starting_at`]).
    pub fn discrete(
        count: usize,
        hidden: &[usize],
        dt: f64,
        start_gains: Option<&[f64]>,
        rng: &mut impl Rng,
    ) -> Result<Self, NetsError> {
        let fns = (0..count)
            .map(|i| {
                let f = DiscreteClassK::new(hidden, dt, rng)?;
                match start_gains.and_then(|g| g.get(i)) {
                    Some(&g) => f.starting_at(g),
                    None => Ok(f),
                }
            })
            .collect::<Result<_, _>>()?;
        Ok(Kappa::Discrete(fns))
    }

    /// Number of functions.
    pub fn len(&self) -> usize {
        match self {
            Kappa::Linear(f) => f.len(),
            Kappa::Network(f) => f.len(),
            Kappa::Discrete(f) => f.len(),
        }
    }

    /// Whether there are no functions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the functions have parameters to learn.
    pub fn is_learned(&self) -> bool {
        matches!(self, Kappa::Network(_) | Kappa::Discrete(_))
    }

    /// Function `i`.
    pub fn get(&self, i: usize) -> &dyn ClassK {
        match self {
            Kappa::Linear(f) => &f[i],
            Kappa::Network(f) => &f[i],
            Kappa::Discrete(f) => &f[i],
        }
    }

    /// The variables of each function, from the set's variables (in [`Params::tensors`] order,
    /// as [`Params::bind`] gives them).
    pub fn split<'v>(&self, vars: &'v [Var]) -> Vec<&'v [Var]> {
        let mut at = 0;
        (0..self.len())
            .map(|i| {
                let n = match self {
                    Kappa::Linear(_) => 0,
                    Kappa::Network(f) => f[i].params().len(),
                    Kappa::Discrete(f) => f[i].params().len(),
                };
                let part = &vars[at..at + n];
                at += n;
                part
            })
            .collect()
    }

    /// `kappa_i(z)` at plain values: the first part of [`Kappa::eval`], without the slopes.
    pub fn value(&self, i: usize, z: &[f64]) -> Vec<f64> {
        match self {
            Kappa::Linear(f) => z.iter().map(|z| z * f[i].gain).collect(),
            Kappa::Network(f) => f[i].values(z),
            Kappa::Discrete(f) => f[i].values(z),
        }
    }

    /// `(kappa_i(z), kappa_i'(z))` at plain values.
    pub fn eval(&self, i: usize, z: &[f64]) -> (Vec<f64>, Vec<f64>) {
        if let Kappa::Linear(f) = self {
            // What the tape computes for `k z`, without one.
            return (self.value(i, z), vec![f[i].gain; z.len()]);
        }
        let mut tape = Tape::inference();
        let f = self.get(i);
        let vars = f.bind(&mut tape);
        let zv = tape.constant(Mat::from_fn(1, z.len(), |_, j| z[j]));
        let (k, d) = f.eval_with_derivative(&mut tape, &vars, zv);
        let row = |v: Var| {
            (0..z.len())
                .map(|j| tape.value(v)[(0, j)])
                .collect::<Vec<f64>>()
        };
        (row(k), row(d))
    }
}

/// Every function's parameters, function after function (none for linear functions).
impl Params for Kappa {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        match self {
            Kappa::Linear(_) => Vec::new(),
            Kappa::Network(f) => f.iter().flat_map(|n| n.tensors()).collect(),
            Kappa::Discrete(f) => f.iter().flat_map(|n| n.tensors()).collect(),
        }
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        match self {
            Kappa::Linear(_) => Vec::new(),
            Kappa::Network(f) => f.iter_mut().flat_map(|n| n.tensors_mut()).collect(),
            Kappa::Discrete(f) => f.iter_mut().flat_map(|n| n.tensors_mut()).collect(),
        }
    }
}
