use amcbf_tape::perf::product_f64;
use amcbf_tape::{sigmoid, CustomOp, MatRef, Tape, Var};
use faer::Mat;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::NetsError;
use crate::mlp::{Activation, Mlp};
use crate::params::Params;

/// An extended class-K function `kappa`: strictly increasing with `kappa(0) = 0` (the
/// discrete-time form [`crate::DiscreteClassK`] is instead sector-bounded, `0 < kappa(z) / z <
/// 1 / dt`, and need not increase), evaluated on the tape on a `1 x batch` input, with its exact input derivative `kappa'(z)` (the HOCBF row needs
/// `alpha_1'(h)`), both differentiable with respect to the function's parameters.
pub trait ClassK: Params + Send + Sync {
    /// `(kappa(z), kappa'(z))` for `z` of shape `1 x batch`.
    fn eval_with_derivative(&self, tape: &mut Tape, vars: &[Var], z: Var) -> (Var, Var);
    /// `kappa(z)` for `z` of shape `1 x batch`.
    fn eval(&self, tape: &mut Tape, vars: &[Var], z: Var) -> Var {
        self.eval_with_derivative(tape, vars, z).0
    }
    /// `kappa` at plain values (no recording), e.g. for plots.
    fn values(&self, z: &[f64]) -> Vec<f64> {
        Tape::with_inference(|tape| {
            let vars = self.bind(tape);
            let zv = tape.constant(Mat::from_fn(1, z.len(), |_, j| z[j]));
            let k = self.eval(tape, &vars, zv);
            (0..z.len()).map(|j| tape.value(k)[(0, j)]).collect()
        })
    }
}

/// The layer sizes `1, hidden..., 1` of a network of one input and one output (`what` names it
/// in the error on empty or zero hidden sizes).
pub(crate) fn scalar_sizes(what: &str, hidden: &[usize]) -> Result<Vec<usize>, NetsError> {
    if hidden.is_empty() || hidden.contains(&0) {
        return Err(NetsError::Config(format!(
            "{what} hidden sizes must be non-empty and positive, got {hidden:?}"
        )));
    }
    let mut sizes = vec![1];
    sizes.extend_from_slice(hidden);
    sizes.push(1);
    Ok(sizes)
}

/// `m'(z)` of a scalar MLP by the chain rule through its layers, from each layer's weights (as
/// the network uses them) and each hidden layer's activation slope at its pre-activation:
/// `d_1 = s'(a_1) * W_1`, `d_k = s'(a_k) * (W_k d_{k-1})`, `m' = W_L d_{L-1}`.
pub(crate) fn input_slope(tape: &mut Tape, weights: &[Var], slopes: &[Var]) -> Var {
    let layers = weights.len();
    let mut d = tape.mul_col(slopes[0], weights[0]);
    for k in 1..layers - 1 {
        let wd = tape.matmul(weights[k], d);
        d = tape.mul(slopes[k], wd);
    }
    tape.matmul(weights[layers - 1], d)
}

/// The linear class-K function `kappa(z) = k z` of the classic CBF (a fixed gain, no parameters).
#[derive(Clone, Debug, PartialEq)]
pub struct LinearClassK {
    /// The gain `k > 0`.
    pub gain: f64,
}

impl LinearClassK {
    /// `kappa(z) = gain * z`; the gain must be positive and finite.
    pub fn new(gain: f64) -> Result<Self, NetsError> {
        if !(gain.is_finite() && gain > 0.0) {
            return Err(NetsError::Config(format!(
                "linear class-K gain must be positive and finite, got {gain}"
            )));
        }
        Ok(Self { gain })
    }
}

/// No parameters: a fixed function.
impl Params for LinearClassK {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        Vec::new()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        Vec::new()
    }
}

impl ClassK for LinearClassK {
    fn eval_with_derivative(&self, tape: &mut Tape, _vars: &[Var], z: Var) -> (Var, Var) {
        let (_, b) = tape.shape(z);
        let k = tape.scale(z, self.gain);
        let d = tape.constant(Mat::from_fn(1, b, |_, _| self.gain));
        (k, d)
    }
    fn eval(&self, tape: &mut Tape, _vars: &[Var], z: Var) -> Var {
        tape.scale(z, self.gain)
    }
}

/// Hidden activation of the class-K network: smooth and increasing, so `kappa'` is
/// differentiable with respect to the weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MonotoneActivation {
    /// `log(1 + e^x)` (the default).
    #[default]
    Softplus,
    /// `tanh(x)`.
    Tanh,
    /// `1 / (1 + e^-x)`.
    Sigmoid,
}

impl From<MonotoneActivation> for Activation {
    fn from(a: MonotoneActivation) -> Self {
        match a {
            MonotoneActivation::Softplus => Activation::Softplus,
            MonotoneActivation::Tanh => Activation::Tanh,
            MonotoneActivation::Sigmoid => Activation::Sigmoid,
        }
    }
}

/// The class-K network of AM-CBF (DESIGN 2.3): `kappa(z) = m(z) - m(0) + eps z`, where `m` is an
/// MLP `1 -> hidden... -> 1` whose weights are used through `|W|` (biases free) and whose hidden
/// activation is increasing. Every layer is then non-decreasing in its input, so `m` is, and
/// `kappa` is strictly increasing with `kappa(0) = 0` for every parameter value: an extended
/// class-K function on the whole real line by construction.
///
/// With a slope bound `L` ([`ClassKNet::with_max_slope`]) the network is
/// `kappa(z) = s (m(z) - m(0)) + eps z` with `s = min(1, (L - eps) / Lip(m))`, where
/// `Lip(m) = sigma'_max^(layers - 1) |W_k| ... |W_1|` bounds `m'` everywhere; then
/// `0 < kappa'(z) <= L` on the whole line, for every parameter value, and `s` stays
/// differentiable in the weights.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassKNet {
    mlp: Mlp,
    eps: f64,
    max_slope: Option<f64>,
}

impl ClassKNet {
    /// A network with hidden sizes `hidden` (the paper's (7, 7)), activation and `eps > 0`.
    pub fn new(
        hidden: &[usize],
        activation: MonotoneActivation,
        eps: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, NetsError> {
        let sizes = scalar_sizes("class-K", hidden)?;
        if !(eps.is_finite() && eps > 0.0) {
            return Err(NetsError::Config(format!(
                "class-K eps must be positive and finite, got {eps}"
            )));
        }
        Ok(Self {
            mlp: Mlp::new(&sizes, activation.into(), rng),
            eps,
            max_slope: None,
        })
    }

    /// Bounds the slope: `kappa'(z) <= max_slope` everywhere (which must exceed `eps`).
    pub fn with_max_slope(mut self, max_slope: f64) -> Result<Self, NetsError> {
        if !(max_slope.is_finite() && max_slope > self.eps) {
            return Err(NetsError::Config(format!(
                "class-K max_slope must be finite and above eps = {}, got {max_slope}",
                self.eps
            )));
        }
        self.max_slope = Some(max_slope);
        Ok(self)
    }

    /// The slope bound, if any.
    pub fn max_slope(&self) -> Option<f64> {
        self.max_slope
    }

    /// Rescales the network so that `kappa'(0) = gain` (to 1e-9): AM-CBF then starts from the
    /// linear baseline `kappa(z) = gain z` to first order. With a slope bound, the hidden biases
    /// are first moved into the activation's near-linear range, so that the bound leaves room
    /// for the gain.
    pub fn match_slope_at_zero(mut self, gain: f64) -> Result<Self, NetsError> {
        let limit = self.max_slope.unwrap_or(f64::INFINITY);
        if !(gain.is_finite() && gain > self.eps && gain < limit) {
            return Err(NetsError::Config(format!(
                "class-K slope at zero must lie in (eps = {}, max_slope = {limit}), got {gain}",
                self.eps
            )));
        }
        let layers = self.mlp.params().len() / 2;
        if self.max_slope.is_some() && self.mlp.activation() == Activation::Softplus {
            // Pre-activations at z = 0 of at least 2: softplus' = sigmoid >= 0.88 there.
            // (The input is 0 and every weight enters as |W|, so each later layer's
            // pre-activation is at least its bias.)
            for k in 0..layers - 1 {
                let b = &mut self.mlp.params_mut()[2 * k + 1];
                for i in 0..b.nrows() {
                    b[(i, 0)] = 2.0 + b[(i, 0)].abs();
                }
            }
        }
        for _ in 0..4 {
            let d0 = self.slope_at_zero();
            let factor = (gain - self.eps) / (d0 - self.eps);
            let last = &mut self.mlp.params_mut()[2 * (layers - 1)];
            for j in 0..last.ncols() {
                last[(0, j)] *= factor;
            }
            if (self.slope_at_zero() - gain).abs() <= 1e-9 * gain.max(1.0) {
                return Ok(self);
            }
        }
        Err(NetsError::Config(format!(
            "class-K: the slope bound max_slope = {limit} leaves no room for kappa'(0) = {gain} \
             at this initialisation (got {}); raise class_k.max_slope",
            self.slope_at_zero()
        )))
    }

    /// `kappa'(0)` at plain values.
    pub fn slope_at_zero(&self) -> f64 {
        Tape::with_inference(|tape| {
            let vars = self.bind(tape);
            let z = tape.constant(Mat::zeros(1, 1));
            let (_, d) = self.eval_with_derivative(tape, &vars, z);
            tape.scalar(d)
        })
    }

    /// The scale `s` of the slope bound (`1 x 1`), or `None` without a bound.
    fn slope_scale(&self, tape: &mut Tape, abs_w: &[Var]) -> Option<Var> {
        let limit = self.max_slope?;
        let layers = abs_w.len();
        let sup: f64 = match self.mlp.activation() {
            Activation::Sigmoid => 0.25,
            _ => 1.0,
        };
        let mut lip = abs_w[0];
        for w in &abs_w[1..] {
            lip = tape.matmul(*w, lip);
        }
        let lip = tape.scale(lip, sup.powi(layers as i32 - 1));
        let c = limit - self.eps;
        let floor = tape.clamp(lip, c, f64::INFINITY);
        let inv = tape.recip(floor);
        Some(tape.scale(inv, c))
    }

    /// The paper's network: hidden (7, 7), softplus, `eps = 1e-3`.
    pub fn paper(rng: &mut impl Rng) -> Self {
        Self::new(&[7, 7], MonotoneActivation::Softplus, 1e-3, rng)
            .expect("the paper's sizes are valid")
    }

    /// Parameters (the raw weights of `m`; the network uses their absolute values).
    pub fn params(&self) -> &[Mat<f64>] {
        self.mlp.params()
    }

    /// Parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [Mat<f64>] {
        self.mlp.params_mut()
    }

    /// The underlying MLP `m` (its raw weights; the network uses their absolute values).
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// `eps`.
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// `kappa(z)` and, with `derivative`, `kappa'(z)` at plain values without a tape: the
    /// operations of [`ClassK::eval_with_derivative`] in their order, on the same kernels
    /// (faer's product on this thread, the tape's elementwise formulas), so the values are a
    /// tape's bit for bit (tested) at a fraction of the cost; the plain filter evaluates the
    /// class-K functions at every environment step. `None` for an activation other than
    /// softplus (the default), which stays on the tape.
    pub fn plain(&self, z: &[f64], derivative: bool) -> Option<(Vec<f64>, Option<Vec<f64>>)> {
        if self.mlp.activation() != Activation::Softplus {
            return None;
        }
        let params = self.mlp.params();
        let abs_w: Vec<Mat<f64>> = params
            .iter()
            .step_by(2)
            .map(|w| Mat::from_fn(w.nrows(), w.ncols(), |i, j| w[(i, j)].abs()))
            .collect();
        let biases: Vec<&Mat<f64>> = params.iter().skip(1).step_by(2).collect();
        let (m_z, slopes) = plain_m(&abs_w, &biases, Mat::from_fn(1, z.len(), |_, j| z[j]));
        let (m_0, _) = plain_m(&abs_w, &biases, Mat::zeros(1, 1));
        let neg_m0 = -m_0[(0, 0)];
        let scale = self
            .max_slope
            .map(|limit| plain_slope_scale(&abs_w, limit - self.eps));
        let kappa = (0..z.len())
            .map(|j| {
                let mut shifted = m_z[(0, j)] + neg_m0;
                if let Some(sc) = scale {
                    shifted *= sc;
                }
                shifted + self.eps * z[j]
            })
            .collect();
        let slope = derivative.then(|| {
            let dm = plain_input_slope(&abs_w, &slopes, z.len());
            (0..z.len())
                .map(|j| {
                    let mut v = dm[(0, j)];
                    if let Some(sc) = scale {
                        v *= sc;
                    }
                    v + self.eps
                })
                .collect()
        });
        Some((kappa, slope))
    }

    /// `|W_k|` of every layer, on the tape (`vars` holds `W_1, b_1, W_2, b_2, ...`).
    fn abs_weights(tape: &mut Tape, vars: &[Var]) -> Vec<Var> {
        vars.iter().step_by(2).map(|w| tape.abs(*w)).collect()
    }

    /// `kappa(z) = c (m(z) - m(0)) + eps z` from `m(z)`, with the slope scale `c` when the
    /// slope is bounded.
    fn shifted(
        &self,
        tape: &mut Tape,
        abs_w: &[Var],
        vars: &[Var],
        z: Var,
        m_z: Var,
    ) -> (Var, Option<Var>) {
        let zero = tape.constant(Mat::zeros(1, 1));
        // The same arithmetic as m(z), so that kappa(0) = 0 exactly.
        let (m_0, _) = self.m(tape, abs_w, vars, zero, false);
        let neg_m0 = tape.neg(m_0);
        let mut shifted = tape.add_col(m_z, neg_m0);
        let scale = self.slope_scale(tape, abs_w);
        if let Some(sc) = scale {
            shifted = tape.mul_col(shifted, sc);
        }
        let ez = tape.scale(z, self.eps);
        (tape.add(shifted, ez), scale)
    }

    /// `m` at `x` with `|W|`, returning the output and, with `slopes`, each hidden layer's
    /// activation slope at its pre-activation (for the chain rule of `kappa'`). The softplus
    /// network computes `softplus' = sigmoid` first and softplus from it: one exponential per
    /// unit, shared by the activation, its slope and both backward passes.
    fn m(
        &self,
        tape: &mut Tape,
        abs_w: &[Var],
        vars: &[Var],
        x: Var,
        slopes: bool,
    ) -> (Var, Vec<Var>) {
        let act = self.mlp.activation();
        let layers = abs_w.len();
        let mut h = x;
        let mut out = Vec::with_capacity(layers - 1);
        for k in 0..layers {
            // |W_k| h + b_k as one node (the bits of `matmul` and `add_col` apart).
            h = tape.affine(
                abs_w[k],
                h,
                vars[2 * k + 1],
                amcbf_tape::Activation::Identity,
            );
            if k + 1 < layers {
                if act == Activation::Softplus {
                    let s = tape.sigmoid(h);
                    h = tape.custom(Box::new(SoftplusGivenSigmoid), &[h, s]);
                    out.push(s);
                } else {
                    if slopes {
                        out.push(act.derivative(tape, h));
                    }
                    h = act.apply(tape, h);
                }
            }
        }
        (h, out)
    }
}

impl Params for ClassKNet {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        self.mlp.tensors()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        self.mlp.tensors_mut()
    }
}

impl ClassK for ClassKNet {
    fn eval_with_derivative(&self, tape: &mut Tape, vars: &[Var], z: Var) -> (Var, Var) {
        let abs_w = Self::abs_weights(tape, vars);
        let (m_z, slopes) = self.m(tape, &abs_w, vars, z, true);
        let (kappa, scale) = self.shifted(tape, &abs_w, vars, z, m_z);
        let mut dm = input_slope(tape, &abs_w, &slopes);
        if let Some(sc) = scale {
            dm = tape.mul_col(dm, sc);
        }
        let kappa_z = tape.offset(dm, self.eps);
        (kappa, kappa_z)
    }

    /// `kappa(z)` alone: the operations of [`ClassK::eval_with_derivative`] that make `kappa`,
    /// without the chain rule for `kappa'` (the same values, bit for bit).
    fn eval(&self, tape: &mut Tape, vars: &[Var], z: Var) -> Var {
        let abs_w = Self::abs_weights(tape, vars);
        let (m_z, _) = self.m(tape, &abs_w, vars, z, false);
        self.shifted(tape, &abs_w, vars, z, m_z).0
    }
}

/// `a b` as the tape's products compute it in `f64`.
fn product(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    let mut out = Mat::zeros(a.nrows(), b.ncols());
    product_f64(out.as_mut(), a.as_ref(), b.as_ref());
    out
}

/// [`SoftplusGivenSigmoid`]'s value.
fn softplus_given_sigmoid(x: f64, s: f64) -> f64 {
    if x >= 0.0 {
        x - s.ln()
    } else {
        -(-s).ln_1p()
    }
}

/// `softplus(x)` computed from `x` and `s = sigmoid(x)` (already on the tape): `x - ln s` for
/// `x >= 0`, `-ln(1 - s)` below, both accurate to rounding. Its backward is `s`, the exact
/// derivative; `s` gets no gradient of its own, which is right because the output depends on `x`
/// alone (the total derivative through `s` is already `s`).
struct SoftplusGivenSigmoid;

impl CustomOp for SoftplusGivenSigmoid {
    fn name(&self) -> &str {
        "softplus_given_sigmoid"
    }

    fn forward(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        let (x, s) = (inputs[0], inputs[1]);
        Mat::from_fn(x.nrows(), x.ncols(), |i, j| {
            softplus_given_sigmoid(x[(i, j)], s[(i, j)])
        })
    }

    fn backward(
        &self,
        inputs: &[MatRef<'_, f64>],
        _output: MatRef<'_, f64>,
        grad: MatRef<'_, f64>,
    ) -> Vec<Option<Mat<f64>>> {
        let s = inputs[1];
        vec![
            Some(Mat::from_fn(grad.nrows(), grad.ncols(), |i, j| {
                grad[(i, j)] * s[(i, j)]
            })),
            None,
        ]
    }
}

/// The monotone network `m` of [`ClassKNet::plain`] at `x` (`1 x b`), from the layers' `|W_k|`
/// and biases: its output and each hidden layer's sigmoid (softplus' slope).
fn plain_m(abs_w: &[Mat<f64>], biases: &[&Mat<f64>], x: Mat<f64>) -> (Mat<f64>, Vec<Mat<f64>>) {
    let layers = abs_w.len();
    let mut h = x;
    let mut slopes = Vec::with_capacity(layers - 1);
    for (k, w) in abs_w.iter().enumerate() {
        let mut pre = product(w, &h);
        let b = biases[k].col(0);
        for j in 0..pre.ncols() {
            for i in 0..pre.nrows() {
                pre[(i, j)] += b[i];
            }
        }
        h = pre;
        if k + 1 < layers {
            let s = Mat::from_fn(h.nrows(), h.ncols(), |i, j| sigmoid(h[(i, j)]));
            h = Mat::from_fn(h.nrows(), h.ncols(), |i, j| {
                softplus_given_sigmoid(h[(i, j)], s[(i, j)])
            });
            slopes.push(s);
        }
    }
    (h, slopes)
}

/// The slope scale `c / max(|W_L| ... |W_1|, c)` of [`ClassKNet::plain`] (softplus' slope is at
/// most 1), for `c` the slope bound less `eps`.
fn plain_slope_scale(abs_w: &[Mat<f64>], c: f64) -> f64 {
    let layers = abs_w.len();
    let mut lip = abs_w[0].clone();
    for w in &abs_w[1..] {
        lip = product(w, &lip);
    }
    let lip = 1.0_f64.powi(layers as i32 - 1) * lip[(0, 0)];
    let floor = if lip.is_nan() {
        0.0
    } else {
        lip.clamp(c, f64::INFINITY)
    };
    c * (1.0 / floor)
}

/// `dm/dz` (`1 x b`) of [`ClassKNet::plain`] by the chain rule of `input_slope`, from the hidden
/// layers' sigmoids.
fn plain_input_slope(abs_w: &[Mat<f64>], slopes: &[Mat<f64>], b: usize) -> Mat<f64> {
    let layers = abs_w.len();
    let w0 = &abs_w[0];
    let mut d = Mat::from_fn(slopes[0].nrows(), b, |i, j| slopes[0][(i, j)] * w0[(i, 0)]);
    for k in 1..layers - 1 {
        let wd = product(&abs_w[k], &d);
        d = Mat::from_fn(wd.nrows(), wd.ncols(), |i, j| {
            slopes[k][(i, j)] * wd[(i, j)]
        });
    }
    product(&abs_w[layers - 1], &d)
}
