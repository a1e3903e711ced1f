use amcbf_tape::perf::{padded_copy, padded_zeros};
use amcbf_tape::{Tape, Var};
use faer::{Mat, MatRef};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::params::Params;

/// Elementwise activation of hidden layers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(x, 0)` (the default for actor and critic).
    #[default]
    Relu,
    /// `tanh(x)`.
    Tanh,
    /// `log(1 + e^x)`.
    Softplus,
    /// `1 / (1 + e^-x)`.
    Sigmoid,
}

impl Activation {
    /// The same activation as the tape's fused layer takes it.
    pub fn on_tape(self) -> amcbf_tape::Activation {
        match self {
            Activation::Relu => amcbf_tape::Activation::Relu,
            Activation::Tanh => amcbf_tape::Activation::Tanh,
            Activation::Softplus => amcbf_tape::Activation::Softplus,
            Activation::Sigmoid => amcbf_tape::Activation::Sigmoid,
        }
    }

    /// Applies the activation on the tape.
    pub fn apply(self, tape: &mut Tape, x: Var) -> Var {
        match self {
            Activation::Relu => tape.relu(x),
            Activation::Tanh => tape.tanh(x),
            Activation::Softplus => tape.softplus(x),
            Activation::Sigmoid => tape.sigmoid(x),
        }
    }

    /// Its derivative `sigma'(x)` as a tape computation (differentiable again, except for relu's
    /// step).
    pub fn derivative(self, tape: &mut Tape, x: Var) -> Var {
        match self {
            Activation::Relu => {
                // The step function: piecewise constant, so no gradient flows through it.
                let v = tape.value(x);
                let step = Mat::from_fn(v.nrows(), v.ncols(), |i, j| f64::from(v[(i, j)] > 0.0));
                tape.constant(step)
            }
            Activation::Tanh => {
                let t = tape.tanh(x);
                let t2 = tape.square(t);
                let n = tape.neg(t2);
                tape.offset(n, 1.0)
            }
            Activation::Softplus => tape.sigmoid(x),
            Activation::Sigmoid => {
                let s = tape.sigmoid(x);
                let s2 = tape.square(s);
                tape.sub(s, s2)
            }
        }
    }
}

/// A multilayer perceptron `W_L s(... s(W_1 x + b_1) ...) + b_L` with one hidden activation and a
/// linear output. Parameters are `[W_1, b_1, W_2, b_2, ...]`, `W_k` of shape `out x in`, `b_k`
/// of shape `out x 1`; inputs are `in x batch`.
///
/// Initialisation (seeded by the caller's generator): every entry of `W_k` and `b_k` uniform in
/// `[-1/sqrt(fan_in), 1/sqrt(fan_in)]` (PyTorch's default for linear layers); [`Mlp::with_final_scale`]
/// redraws the last layer uniform in `[-s, s]` (DDPG's `3e-3`).
///
/// Every parameter matrix has zero padding ([`amcbf_tape::perf::padded_zeros`]), clones too: stale
/// subnormal padding would slow every product the weights enter several times over.
#[derive(Debug, PartialEq)]
pub struct Mlp {
    sizes: Vec<usize>,
    activation: Activation,
    params: Vec<Mat<f64>>,
}

impl Clone for Mlp {
    fn clone(&self) -> Self {
        Self {
            sizes: self.sizes.clone(),
            activation: self.activation,
            params: self
                .params
                .iter()
                .map(|p| padded_copy(p.as_ref()))
                .collect(),
        }
    }
}

fn uniform(rows: usize, cols: usize, bound: f64, rng: &mut impl Rng) -> Mat<f64> {
    let mut m = padded_zeros(rows, cols);
    for j in 0..cols {
        for v in m.col_as_slice_mut(j) {
            *v = rng.random_range(-bound..=bound);
        }
    }
    m
}

impl Mlp {
    /// An MLP with layer sizes `sizes = [in, hidden..., out]`.
    ///
    /// # Panics
    /// When `sizes` has fewer than two entries or a zero size (a programming error).
    pub fn new(sizes: &[usize], activation: Activation, rng: &mut impl Rng) -> Self {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|&s| s > 0),
            "Mlp sizes must be >= 2 positive sizes, got {sizes:?}"
        );
        let mut params = Vec::new();
        for w in sizes.windows(2) {
            let bound = 1.0 / (w[0] as f64).sqrt();
            params.push(uniform(w[1], w[0], bound, rng));
            params.push(uniform(w[1], 1, bound, rng));
        }
        Self {
            sizes: sizes.to_vec(),
            activation,
            params,
        }
    }

    /// Redraws the last layer's weights and bias uniform in `[-scale, scale]`.
    pub fn with_final_scale(mut self, scale: f64, rng: &mut impl Rng) -> Self {
        let l = self.params.len();
        let (r, c) = (self.params[l - 2].nrows(), self.params[l - 2].ncols());
        self.params[l - 2] = uniform(r, c, scale, rng);
        self.params[l - 1] = uniform(r, 1, scale, rng);
        self
    }

    /// Layer sizes `[in, hidden..., out]`.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Hidden activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Parameters `[W_1, b_1, ...]`.
    pub fn params(&self) -> &[Mat<f64>] {
        &self.params
    }

    /// Parameters, mutable (for optimisers and checkpoints).
    pub fn params_mut(&mut self) -> &mut [Mat<f64>] {
        &mut self.params
    }

    /// The forward pass on bound parameters `vars` and input `x` (`in x batch`): one node for
    /// the network in `f32` on a wide batch with `f32` products, else one fused node a layer
    /// ([`Tape::mlp`]).
    pub fn forward(&self, tape: &mut Tape, vars: &[Var], x: Var) -> Var {
        tape.mlp(vars, x, self.activation.on_tape())
    }

    /// The forward pass with the parameters as constants read where they are, unbound
    /// ([`Tape::mlp_frozen`]): the values of [`Mlp::forward`] on frozen variables, and on an
    /// inference tape (or an input without a gradient) without copying a parameter.
    pub fn forward_frozen(&self, tape: &mut Tape, x: Var) -> Var {
        let act = self.activation.on_tape();
        let n = self.params.len();
        if n <= FROZEN_REFS {
            // On the stack: acting and evaluation call this for every step.
            let refs: [MatRef<'_, f64>; FROZEN_REFS] =
                std::array::from_fn(|k| self.params[k.min(n - 1)].as_ref());
            return tape.mlp_frozen(&refs[..n], x, act);
        }
        let refs: Vec<MatRef<'_, f64>> = self.params.iter().map(|p| p.as_ref()).collect();
        tape.mlp_frozen(&refs, x, act)
    }
}

/// The most parameters [`Mlp::forward_frozen`] lends from the stack (four layers).
const FROZEN_REFS: usize = 8;

impl Params for Mlp {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        self.params.iter().collect()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        self.params.iter_mut().collect()
    }
}
