//! The learned function of the discrete-time CBF condition (Agrawal and Sreenath 2017, "Discrete
//! Control Barrier Functions for Safety-Critical Control of Discrete Systems"):
//! `h(x_{k+1}) >= (1 - gamma(h)) h(x_k)` with `gamma` in `(0, 1)`. The filter keeps its
//! continuous-time row, `grad h (f + g u) >= -kappa(h)`, which is the discrete condition to
//! first order in the step `dt` when `kappa(z) = gamma(z) z / dt`. So `kappa(0) = 0` and
//! `0 < kappa(z) / z < 1 / dt` for every `z != 0`, by construction: the upper limit is the
//! definition of the condition (one step may remove at most all of the barrier's value), not a
//! tuned slope bound. Unlike [`crate::ClassKNet`], `kappa` need not increase: `gamma` is any
//! smooth function into `(0, 1)`.

use amcbf_tape::{Tape, Var};
use faer::Mat;
use rand::Rng;

use crate::class_k::{input_slope, scalar_sizes, ClassK};
use crate::error::NetsError;
use crate::mlp::{Activation, Mlp};
use crate::params::Params;

/// `kappa(z) = sigmoid(m(z)) z / dt`, with `m` a tanh MLP of one input and one output.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscreteClassK {
    mlp: Mlp,
    dt: f64,
}

impl DiscreteClassK {
    /// A network with hidden sizes `hidden` for a system sampled every `dt > 0`, as drawn.
    pub fn new(hidden: &[usize], dt: f64, rng: &mut impl Rng) -> Result<Self, NetsError> {
        let sizes = scalar_sizes("discrete class-K", hidden)?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(NetsError::Config(format!(
                "discrete class-K step dt must be positive and finite, got {dt}"
            )));
        }
        Ok(Self {
            mlp: Mlp::new(&sizes, Activation::Tanh, rng),
            dt,
        })
    }

    /// Starts at the linear function `gain z`: `gamma` constant at `gain dt` (the last layer's
    /// weights zero, its bias `logit(gain dt)`), which must lie in `(0, 1)`.
    pub fn starting_at(mut self, gain: f64) -> Result<Self, NetsError> {
        let g = gain * self.dt;
        if !(g.is_finite() && g > 0.0 && g < 1.0) {
            return Err(NetsError::Config(format!(
                "discrete class-K: the starting gain times dt must lie in (0, 1), got {gain} x {} \
                 = {g}",
                self.dt
            )));
        }
        let layers = self.mlp.params().len() / 2;
        let params = self.mlp.params_mut();
        params[2 * (layers - 1)].fill(0.0);
        params[2 * layers - 1][(0, 0)] = (g / (1.0 - g)).ln();
        Ok(self)
    }

    /// The sampling step `dt`: the slope limit is `1 / dt`.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// `gamma(z)` at plain values.
    pub fn gamma(&self, z: &[f64]) -> Vec<f64> {
        Tape::with_inference(|tape| {
            let vars = self.bind(tape);
            let zv = tape.constant(Mat::from_fn(1, z.len(), |_, j| z[j]));
            let (m, _) = self.m(tape, &vars, zv, false);
            let g = tape.sigmoid(m);
            (0..z.len()).map(|j| tape.value(g)[(0, j)]).collect()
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

    /// `m` at `z`, with each hidden layer's activation slope when `slopes` (for `m'`).
    fn m(&self, tape: &mut Tape, vars: &[Var], z: Var, slopes: bool) -> (Var, Vec<Var>) {
        let layers = vars.len() / 2;
        let mut h = z;
        let mut out = Vec::with_capacity(layers - 1);
        for k in 0..layers {
            h = tape.affine(
                vars[2 * k],
                h,
                vars[2 * k + 1],
                amcbf_tape::Activation::Identity,
            );
            if k + 1 < layers {
                if slopes {
                    out.push(Activation::Tanh.derivative(tape, h));
                }
                h = tape.tanh(h);
            }
        }
        (h, out)
    }

    /// `kappa = gamma z / dt` from `m(z)`, with `gamma`.
    fn kappa(&self, tape: &mut Tape, z: Var, m: Var) -> (Var, Var) {
        let gamma = tape.sigmoid(m);
        let zg = tape.mul(z, gamma);
        (tape.scale(zg, 1.0 / self.dt), gamma)
    }
}

impl Params for DiscreteClassK {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        self.mlp.tensors()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        self.mlp.tensors_mut()
    }
}

impl ClassK for DiscreteClassK {
    fn eval_with_derivative(&self, tape: &mut Tape, vars: &[Var], z: Var) -> (Var, Var) {
        let (m, slopes) = self.m(tape, vars, z, true);
        let (kappa, gamma) = self.kappa(tape, z, m);
        let weights: Vec<Var> = vars.iter().step_by(2).copied().collect();
        let dm = input_slope(tape, &weights, &slopes);
        // kappa' = (gamma + z gamma (1 - gamma) m') / dt.
        let g2 = tape.square(gamma);
        let spread = tape.sub(gamma, g2);
        let dg = tape.mul(spread, dm);
        let zdg = tape.mul(z, dg);
        let sum = tape.add(gamma, zdg);
        (kappa, tape.scale(sum, 1.0 / self.dt))
    }

    /// `kappa(z)` alone: the operations of [`ClassK::eval_with_derivative`] that make it (the
    /// same values, bit for bit).
    fn eval(&self, tape: &mut Tape, vars: &[Var], z: Var) -> Var {
        let (m, _) = self.m(tape, vars, z, false);
        self.kappa(tape, z, m).0
    }
}
