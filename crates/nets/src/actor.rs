use amcbf_tape::{Tape, Var};
use faer::Mat;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::NetsError;
use crate::mlp::{Activation, Mlp};
use crate::params::Params;

/// Observations are clamped to `[-OBS_CLIP, OBS_CLIP]` (NaN to 0) before the actor's first layer,
/// so its output respects the limits for any input.
pub const OBS_CLIP: f64 = 1e6;

/// The set the actor's action lies in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum ActionLimits {
    /// `lower <= u <= upper`, reached through `center + half_width * tanh(a)`.
    Box {
        /// Lower bounds.
        lower: Vec<f64>,
        /// Upper bounds.
        upper: Vec<f64>,
    },
    /// `||u|| <= radius`, reached through the radial squashing `radius * a / sqrt(1 + ||a||^2)`.
    Ball {
        /// Dimension of `u`.
        dim: usize,
        /// Radius.
        radius: f64,
    },
}

impl ActionLimits {
    /// Dimension of the action.
    pub fn dim(&self) -> usize {
        match self {
            ActionLimits::Box { lower, .. } => lower.len(),
            ActionLimits::Ball { dim, .. } => *dim,
        }
    }

    /// Each control's half-range: the box's half-width, or the ball's radius.
    pub fn half_range(&self) -> Vec<f64> {
        match self {
            ActionLimits::Box { lower, upper } => lower
                .iter()
                .zip(upper)
                .map(|(l, u)| 0.5 * (u - l))
                .collect(),
            ActionLimits::Ball { dim, radius } => vec![*radius; *dim],
        }
    }

    /// Projects `u` onto the limits (a clamp per control, or a radial shrink onto the ball).
    pub fn project(&self, u: &mut [f64]) {
        match self {
            ActionLimits::Box { lower, upper } => {
                for i in 0..u.len() {
                    u[i] = u[i].clamp(lower[i], upper[i]);
                }
            }
            ActionLimits::Ball { radius, .. } => {
                let n = u.iter().map(|v| v * v).sum::<f64>().sqrt();
                if n > *radius {
                    u.iter_mut().for_each(|v| *v *= radius / n);
                }
            }
        }
    }

    /// Checks the limits: finite, `lower < upper`, positive radius and dimension.
    pub fn validate(&self) -> Result<(), NetsError> {
        match self {
            ActionLimits::Box { lower, upper } => {
                if lower.is_empty() || lower.len() != upper.len() {
                    return Err(NetsError::Config(format!(
                        "box limits need equal, non-zero lengths, got {} and {}",
                        lower.len(),
                        upper.len()
                    )));
                }
                for (i, (l, u)) in lower.iter().zip(upper).enumerate() {
                    if !(l.is_finite() && u.is_finite() && l < u) {
                        return Err(NetsError::Config(format!(
                            "box limit {i}: need finite lower < upper, got [{l}, {u}]"
                        )));
                    }
                }
            }
            ActionLimits::Ball { dim, radius } => {
                if *dim == 0 || !(radius.is_finite() && *radius > 0.0) {
                    return Err(NetsError::Config(format!(
                        "ball limits need dim > 0 and a positive radius, got {dim}, {radius}"
                    )));
                }
            }
        }
        Ok(())
    }
}

/// The deterministic policy `mu(o)`: an MLP (hidden (128, 64), relu by default) followed by a
/// squashing onto the action limits.
#[derive(Clone, Debug, PartialEq)]
pub struct Actor {
    mlp: Mlp,
    limits: ActionLimits,
}

impl Actor {
    /// An actor for observations of `obs_dim` entries; its last layer starts small (`3e-3`).
    pub fn new(
        obs_dim: usize,
        hidden: &[usize],
        limits: ActionLimits,
        rng: &mut impl Rng,
    ) -> Result<Self, NetsError> {
        limits.validate()?;
        if obs_dim == 0 || hidden.contains(&0) {
            return Err(NetsError::Config(format!(
                "actor sizes must be positive, got obs {obs_dim}, hidden {hidden:?}"
            )));
        }
        let mut sizes = vec![obs_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(limits.dim());
        let mlp = Mlp::new(&sizes, Activation::Relu, rng).with_final_scale(3e-3, rng);
        Ok(Self { mlp, limits })
    }

    /// The MLP before the squashing.
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }
    /// Parameters.
    pub fn params(&self) -> &[Mat<f64>] {
        self.mlp.params()
    }
    /// Parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [Mat<f64>] {
        self.mlp.params_mut()
    }
    /// The action limits.
    pub fn limits(&self) -> &ActionLimits {
        &self.limits
    }

    /// Actions (`dim x batch`) for observations `obs` (`obs_dim x batch`).
    pub fn forward(&self, tape: &mut Tape, vars: &[Var], obs: Var) -> Var {
        let obs = tape.clamp(obs, -OBS_CLIP, OBS_CLIP);
        let a = self.mlp.forward(tape, vars, obs);
        self.squash(tape, a)
    }

    /// [`Actor::forward`] with the parameters frozen and unbound ([`Mlp::forward_frozen`]):
    /// the same actions, and on an inference tape no parameter copied.
    pub fn forward_frozen(&self, tape: &mut Tape, obs: Var) -> Var {
        let obs = tape.clamp(obs, -OBS_CLIP, OBS_CLIP);
        let a = self.mlp.forward_frozen(tape, obs);
        self.squash(tape, a)
    }

    /// The network's outputs `a` mapped into the action limits.
    fn squash(&self, tape: &mut Tape, a: Var) -> Var {
        let (dim, _) = tape.shape(a);
        match &self.limits {
            ActionLimits::Box { lower, upper } => {
                let t = tape.tanh(a);
                let half = tape.constant(Mat::from_fn(dim, 1, |i, _| 0.5 * (upper[i] - lower[i])));
                let center =
                    tape.constant(Mat::from_fn(dim, 1, |i, _| 0.5 * (upper[i] + lower[i])));
                let scaled = tape.mul_col(t, half);
                let u = tape.add_col(scaled, center);
                // tanh saturates to exactly +-1 in floating point; rounding cannot leave the box.
                let lo = lower.iter().fold(f64::INFINITY, |m, v| m.min(*v));
                let hi = upper.iter().fold(f64::NEG_INFINITY, |m, v| m.max(*v));
                tape.clamp(u, lo, hi)
            }
            ActionLimits::Ball { radius, .. } => {
                // Bound the pre-activation so that ||a||^2 cannot overflow; inside the bound the
                // squashing is unchanged to machine precision.
                let a = tape.clamp(a, -1e150, 1e150);
                let sq = tape.square(a);
                let s = tape.sum_cols(sq);
                let s1 = tape.offset(s, 1.0);
                let root = tape.sqrt(s1);
                let inv = tape.recip(root);
                let factor = tape.scale(inv, *radius * (1.0 - 1e-12));
                tape.mul_row(a, factor)
            }
        }
    }

    /// The action for one observation, without recording.
    pub fn act(&self, obs: &[f64]) -> Vec<f64> {
        Tape::with_inference(|tape| {
            let o = tape.constant(Mat::from_fn(obs.len(), 1, |i, _| obs[i]));
            let u = self.forward_frozen(tape, o);
            (0..self.limits.dim())
                .map(|i| tape.value(u)[(i, 0)])
                .collect()
        })
    }
}

/// The critic `Q(o, u)`: an MLP (hidden (128, 64), relu) on the stacked observation and action.
#[derive(Clone, Debug, PartialEq)]
pub struct Critic {
    mlp: Mlp,
}

impl Critic {
    /// A critic for `obs_dim` observations and `act_dim` actions.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut impl Rng,
    ) -> Result<Self, NetsError> {
        if obs_dim == 0 || act_dim == 0 || hidden.contains(&0) {
            return Err(NetsError::Config(format!("critic sizes must be positive, got obs {obs_dim}, act {act_dim}, hidden {hidden:?}")));
        }
        let mut sizes = vec![obs_dim + act_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(1);
        Ok(Self {
            mlp: Mlp::new(&sizes, Activation::Relu, rng).with_final_scale(3e-3, rng),
        })
    }

    /// Parameters.
    pub fn params(&self) -> &[Mat<f64>] {
        self.mlp.params()
    }
    /// Parameters, mutable.
    pub fn params_mut(&mut self) -> &mut [Mat<f64>] {
        self.mlp.params_mut()
    }

    /// `Q(o, u)` (`1 x batch`) for `obs` (`obs_dim x batch`) and `action` (`act_dim x batch`).
    pub fn forward(&self, tape: &mut Tape, vars: &[Var], obs: Var, action: Var) -> Var {
        let obs = tape.clamp(obs, -OBS_CLIP, OBS_CLIP);
        let x = tape.concat_rows(&[obs, action]);
        self.mlp.forward(tape, vars, x)
    }

    /// [`Critic::forward`] with the parameters frozen and unbound ([`Mlp::forward_frozen`]):
    /// the same values, and on an inference tape no parameter copied.
    pub fn forward_frozen(&self, tape: &mut Tape, obs: Var, action: Var) -> Var {
        let obs = tape.clamp(obs, -OBS_CLIP, OBS_CLIP);
        let x = tape.concat_rows(&[obs, action]);
        self.mlp.forward_frozen(tape, x)
    }
}

impl Params for Actor {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        self.mlp.tensors()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        self.mlp.tensors_mut()
    }
}

impl Params for Critic {
    fn tensors(&self) -> Vec<&Mat<f64>> {
        self.mlp.tensors()
    }
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>> {
        self.mlp.tensors_mut()
    }
}
