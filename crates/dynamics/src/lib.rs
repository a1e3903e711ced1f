#![doc = include_str!("../README.md")]
//!
//! Control-affine dynamics for AM-CBF: `x' = f(x) + g(x) u`.
//!
//! * [`ControlAffine`] is the system trait: dimensions, drift `f(x)`, input matrix `g(x)` and the
//!   Jacobian of the vector field `F(x, u) = f(x) + g(x) u` with respect to `x`.
//! * [`Stepper`] integrates one step of length `dt` with [`Integrator::Rk4`] (default) or
//!   [`Integrator::Euler`] and differentiates the step: `d x_{k+1} / d x_k` and `d x_{k+1} / d u_k`.
//! * [`DubinsFirstOrder`] (paper eq. 10) and [`DubinsSecondOrder`] (paper eq. 12) are the paper's cars.
//! * [`CircularBarrier`] is `h(x) = ||p - c||^2 - r^2` with the Lie derivatives the CBF row needs
//!   (relative degree 1, [`Rd1Terms`]) and the high-order terms of the HOCBF row (relative degree 2,
//!   [`Rd2Terms`]), each with its gradient in the state.
//!
//! Everything is plain `f64` code on slices; matrices are row-major.
//!
//! ```
//! use amcbf_dynamics::{ControlAffine, DubinsFirstOrder, Integrator, Stepper};
//! let car = DubinsFirstOrder;
//! let stepper = Stepper { dt: 0.1, integrator: Integrator::Rk4 };
//! let mut next = [0.0; 3];
//! stepper.step(&car, &[0.0, 0.0, 0.0], &[1.0, 0.0, 0.0], &mut next);
//! assert!((next[0] - 0.1).abs() < 1e-12);
//! assert_eq!(car.state_dim(), 3);
//! ```

mod barrier;
mod dubins;
mod step;
mod system;

pub use barrier::{CircularBarrier, Rd1Terms, Rd2Terms};
pub use dubins::{
    rotation, rotation_and_derivative, rotation_derivative, DubinsFirstOrder, DubinsSecondOrder,
};
pub use step::{Integrator, Stepper};
pub use system::{ControlAffine, MAX_CONTROL_DIM, MAX_STATE_DIM};
