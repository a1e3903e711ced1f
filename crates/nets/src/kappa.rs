//! The class-K functions of one safety filter, as a set: `kappa` for a CBF of relative degree 1,
//! `(alpha_1, alpha_2)` for a HOCBF of relative degree 2; fixed linear gains (the baseline) or
//! learned networks (AM-CBF), the last of them gated by a context in `amcbf-ctx`.

use amcbf_tape::{Mat, Tape, Var};
use rand::Rng;

use crate::class_k::{ClassK, ClassKNet, LinearClassK, MonotoneActivation};
use crate::context::ContextGate;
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
    /// Class-K networks whose last function is gated by a context (`amcbf-ctx`):
    /// `kappa_last(z; c) = g(c) k_last(z)` with `g` in `(0, 1)` ([`ContextGate`]). Only the last
    /// function of a CBF condition may depend on the state beyond `h`: the inner one of a HOCBF
    /// (`alpha_1`) is differentiated along trajectories to make the row, the outer one is not, and
    /// `kappa(0; c) = 0` for every `c` keeps the boundary's condition `hdot >= 0` unchanged.
    Contextual {
        /// The networks `k_i`, one per CBF order.
        networks: Vec<ClassKNet>,
        /// The gate of the last one.
        gate: ContextGate,
    },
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
        Ok(Kappa::Network(monotone_networks(count, spec, rng)?))
    }

    /// `count` fresh networks (as [`Kappa::networks`]) with a context gate of hidden sizes
    /// `spec.hidden` on the last, which starts constant at `gate_start`; the last network then
    /// starts with `k'(0) = start_gains[last] / gate_start`, so that `kappa'(0; c)` starts at the
    /// given gain for every context.
    pub fn contextual(
        count: usize,
        spec: &NetworkSpec<'_>,
        gate_start: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, NetsError> {
        let gate = ContextGate::new(spec.hidden, gate_start, rng)?;
        let gains = spec.start_gains.map(|g| {
            let mut g = g.to_vec();
            if let Some(last) = g.get_mut(count.saturating_sub(1)) {
                *last /= gate_start;
            }
            g
        });
        let spec = NetworkSpec {
            start_gains: gains.as_deref(),
            ..spec.clone()
        };
        let networks = monotone_networks(count, &spec, rng)?;
        Ok(Kappa::Contextual { networks, gate })
    }

    /// The context gate of the last function, if the set has one.
    pub fn gate(&self) -> Option<&ContextGate> {
        match self {
            Kappa::Contextual { gate, .. } => Some(gate),
            _ => None,
        }
    }

    /// The gate's variables, from the set's variables (as [`Kappa::split`] takes them): the
    /// last of [`Params::tensors`].
    pub fn gate_vars<'v>(&self, vars: &'v [Var]) -> Option<&'v [Var]> {
        let gate = self.gate()?;
        Some(&vars[vars.len() - gate.params().len()..])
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
            Kappa::Contextual { networks, .. } => networks.len(),
        }
    }

    /// Whether there are no functions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the functions have parameters to learn.
    pub fn is_learned(&self) -> bool {
        !matches!(self, Kappa::Linear(_))
    }

    /// Function `i` (for a contextual set, the ungated network `k_i`).
    pub fn get(&self, i: usize) -> &dyn ClassK {
        match self {
            Kappa::Linear(f) => &f[i],
            Kappa::Network(f) => &f[i],
            Kappa::Discrete(f) => &f[i],
            Kappa::Contextual { networks, .. } => &networks[i],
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
                    Kappa::Contextual { networks, .. } => networks[i].params().len(),
                };
                let part = &vars[at..at + n];
                at += n;
                part
            })
            .collect()
    }

    /// `kappa_i(z)` at plain values: the first part of [`Kappa::eval`], without the slopes (for a
    /// contextual set, the ungated `k_i`; [`Kappa::value_in`] gates it).
    pub fn value(&self, i: usize, z: &[f64]) -> Vec<f64> {
        match self {
            Kappa::Linear(f) => z.iter().map(|z| z * f[i].gain).collect(),
            _ => match self.monotone(i).and_then(|f| f.plain(z, false)) {
                Some((k, _)) => k,
                None => self.get(i).values(z),
            },
        }
    }

    /// Function `i` when it is a monotone network (of a plain or contextual set), which has a
    /// path without a tape ([`ClassKNet::plain`]).
    fn monotone(&self, i: usize) -> Option<&ClassKNet> {
        match self {
            Kappa::Network(f) => Some(&f[i]),
            Kappa::Contextual { networks, .. } => Some(&networks[i]),
            Kappa::Linear(_) | Kappa::Discrete(_) => None,
        }
    }

    /// `kappa_i(z; c)` at plain values: [`Kappa::value`], times the gate at the contexts `c` (one
    /// per `z`) when function `i` is the gated last one of a contextual set.
    pub fn value_in(&self, i: usize, z: &[f64], c: &[f64]) -> Vec<f64> {
        let k = self.value(i, z);
        match self.gate() {
            Some(gate) if i + 1 == self.len() => {
                k.iter().zip(gate.values(c)).map(|(k, g)| g * k).collect()
            }
            _ => k,
        }
    }

    /// `(kappa_i(z), kappa_i'(z))` at plain values.
    pub fn eval(&self, i: usize, z: &[f64]) -> (Vec<f64>, Vec<f64>) {
        if let Kappa::Linear(f) = self {
            // What the tape computes for `k z`, without one.
            return (self.value(i, z), vec![f[i].gain; z.len()]);
        }
        if let Some((k, Some(d))) = self.monotone(i).and_then(|f| f.plain(z, true)) {
            return (k, d);
        }
        Tape::with_inference(|tape| {
            let f = self.get(i);
            let vars = f.bind(tape);
            let zv = tape.constant(Mat::from_fn(1, z.len(), |_, j| z[j]));
            let (k, d) = f.eval_with_derivative(tape, &vars, zv);
            let row = |v: Var| {
                (0..z.len())
                    .map(|j| tape.value(v)[(0, j)])
                    .collect::<Vec<f64>>()
            };
            (row(k), row(d))
        })
    }
}

/// `count` fresh class-K networks of `spec`, seeded by `rng` (those of [`Kappa::networks`] and
/// [`Kappa::contextual`]).
fn monotone_networks(
    count: usize,
    spec: &NetworkSpec<'_>,
    rng: &mut impl Rng,
) -> Result<Vec<ClassKNet>, NetsError> {
    (0..count)
        .map(|i| {
            let mut net = ClassKNet::new(spec.hidden, MonotoneActivation::Softplus, spec.eps, rng)?;
            if let Some(l) = spec.max_slope {
                net = net.with_max_slope(l)?;
            }
            match spec.start_gains.and_then(|g| g.get(i)) {
                Some(&g) => net.match_slope_at_zero(g),
                None => Ok(net),
            }
        })
        .collect()
}

/// Every function's parameters, function after function (none for linear functions).
impl Params for Kappa {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        match self {
            Kappa::Linear(_) => Vec::new(),
            Kappa::Network(f) => f.iter().flat_map(|n| n.tensors()).collect(),
            Kappa::Discrete(f) => f.iter().flat_map(|n| n.tensors()).collect(),
            Kappa::Contextual { networks, gate } => networks
                .iter()
                .flat_map(|n| n.tensors())
                .chain(gate.tensors())
                .collect(),
        }
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        match self {
            Kappa::Linear(_) => Vec::new(),
            Kappa::Network(f) => f.iter_mut().flat_map(|n| n.tensors_mut()).collect(),
            Kappa::Discrete(f) => f.iter_mut().flat_map(|n| n.tensors_mut()).collect(),
            Kappa::Contextual { networks, gate } => networks
                .iter_mut()
                .flat_map(|n| n.tensors_mut())
                .chain(gate.tensors_mut())
                .collect(),
        }
    }
}
