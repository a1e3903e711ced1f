//! The gate of a contextual class-K function (`amcbf-ctx`, beyond the paper):
//! `kappa(z; c) = g(c) k(z)` with `g(c) = sigmoid(n(c))` in `(0, 1)` and `k` a class-K network.
//! For every context `c`, `kappa(.; c)` is strictly increasing with `kappa(0; c) = 0`, and its
//! slope is at most `k`'s (so `k`'s slope bound holds), by construction: the gate only scales.

use amcbf_tape::{Tape, Var};
use faer::Mat;
use rand::Rng;

use crate::class_k::scalar_sizes;
use crate::error::NetsError;
use crate::mlp::{Activation, Mlp};
use crate::params::Params;

/// `g(c) = sigmoid(n(c))`, with `n` a tanh MLP of one input (the context) and one output.
#[derive(Clone, Debug, PartialEq)]
pub struct ContextGate {
    mlp: Mlp,
}

impl ContextGate {
    /// A gate with hidden sizes `hidden` that starts constant at `start` in `(0, 1)` (the last
    /// layer's weights zero, its bias `logit(start)`): at the start, `kappa(z; c) = start k(z)`
    /// for every context.
    pub fn new(hidden: &[usize], start: f64, rng: &mut impl Rng) -> Result<Self, NetsError> {
        let sizes = scalar_sizes("class-K context gate", hidden)?;
        if !(start.is_finite() && start > 0.0 && start < 1.0) {
            return Err(NetsError::Config(format!(
                "class-K context gate: the starting value must lie in (0, 1), got {start}"
            )));
        }
        let mut mlp = Mlp::new(&sizes, Activation::Tanh, rng);
        let layers = sizes.len() - 1;
        let params = mlp.params_mut();
        params[2 * (layers - 1)].fill(0.0);
        params[2 * layers - 1][(0, 0)] = (start / (1.0 - start)).ln();
        Ok(Self { mlp })
    }

    /// `g(c)` on the tape for contexts `c` of shape `1 x batch`.
    pub fn on_tape(&self, tape: &mut Tape, vars: &[Var], c: Var) -> Var {
        let n = self.mlp.forward(tape, vars, c);
        tape.sigmoid(n)
    }

    /// `g(c)` at plain values.
    pub fn values(&self, c: &[f64]) -> Vec<f64> {
        Tape::with_inference(|tape| {
            let vars = self.bind(tape);
            let cv = tape.constant(Mat::from_fn(1, c.len(), |_, j| c[j]));
            let g = self.on_tape(tape, &vars, cv);
            (0..c.len()).map(|j| tape.value(g)[(0, j)]).collect()
        })
    }

    /// The parameters, `W_1, b_1, W_2, b_2, ...`.
    pub fn params(&self) -> &[Mat<f64>] {
        self.mlp.params()
    }

    /// The parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [Mat<f64>] {
        self.mlp.params_mut()
    }
}

impl Params for ContextGate {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        self.mlp.tensors()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        self.mlp.tensors_mut()
    }
}
