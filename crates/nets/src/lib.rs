#![doc = include_str!("../README.md")]
//!
//! The learnable parts of AM-CBF, on `amcbf-tape`.
//!
//! * [`ClassKNet`]: `kappa(z) = m(z) - m(0) + eps z` with `m` an MLP whose weights enter as `|W|`
//!   and whose activations increase, so `kappa` is strictly increasing with `kappa(0) = 0` for every
//!   weight value (an extended class-K function by construction). Its exact input derivative
//!   `kappa'(z)` is a tape computation, differentiable with respect to the weights.
//!   [`LinearClassK`] is the classic `k z`; both implement [`ClassK`].
//! * [`DiscreteClassK`]: `kappa(z) = gamma(z) z / dt` with `gamma = sigmoid(m(z))` in `(0, 1)`,
//!   the discrete-time CBF condition `h(x_{k+1}) >= (1 - gamma) h(x_k)` to first order in `dt`:
//!   `0 < kappa(z) / z < 1 / dt` by construction, a limit that is the condition's definition.
//! * [`ContextGate`]: `kappa(z; c) = g(c) k(z)` with `g = sigmoid(n(c))` in `(0, 1)` and `k` a
//!   class-K network: increasing in `z` with `kappa(0; c) = 0` for every context `c`
//!   ([`Kappa::Contextual`], the `amcbf-ctx` method).
//! * [`Actor`] `o -> u` inside the input limits (box through a scaled `tanh`, ball through a radial
//!   squashing) and [`Critic`] `(o, u) -> Q`, hidden (128, 64) in the paper.
//! * [`Adam`] (bias-corrected, optional global-norm clipping) and [`polyak`] (Polyak target updates).
//! * [`save_params`] / [`load_params`]: JSON checkpoints with a format version, checked on load.
//!
//! ```
//! use amcbf_nets::{ClassK, ClassKNet};
//! use rand::SeedableRng;
//! let kappa = ClassKNet::paper(&mut rand::rngs::StdRng::seed_from_u64(0));
//! let v = kappa.values(&[-1.0, 0.0, 0.5, 2.0]);
//! assert!(v[0] < v[1] && v[1] < v[2] && v[2] < v[3]);
//! assert!(v[1].abs() < 1e-15);
//! ```

mod actor;
mod checkpoint;
mod class_k;
mod context;
mod discrete;
mod error;
mod kappa;
mod mlp;
mod optim;
mod params;
mod tensor;

pub use actor::{ActionLimits, Actor, Critic, OBS_CLIP};
pub use checkpoint::{load_params, save_params, write_atomic, Checkpoint, Fnv1a, FORMAT_VERSION};
pub use class_k::{ClassK, ClassKNet, LinearClassK, MonotoneActivation};
pub use context::ContextGate;
pub use discrete::DiscreteClassK;
pub use error::NetsError;
pub use kappa::{Kappa, NetworkSpec};
pub use mlp::{Activation, Mlp};
pub use optim::Adam;
pub use params::{gradients, polyak, with_all_lent, with_lent, Bound, Lend, Params};
pub use tensor::Tensor;
