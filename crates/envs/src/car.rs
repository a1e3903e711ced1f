//! The two cars of the paper: which one a scenario drives ([`SystemKind`]) and that car as a
//! control-affine system ([`Car`]).

use amcbf_dynamics::{ControlAffine, DubinsFirstOrder, DubinsSecondOrder};
use serde::{Deserialize, Serialize};

/// The two cars of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SystemKind {
    /// First-order Dubins car (paper eq. 10), CBF of relative degree 1.
    FirstOrder,
    /// Second-order Dubins car (paper eq. 12), HOCBF of relative degree 2.
    SecondOrder,
}

/// The scenario's car as a [`ControlAffine`] system.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Car(pub SystemKind);

impl ControlAffine for Car {
    fn state_dim(&self) -> usize {
        match self.0 {
            SystemKind::FirstOrder => DubinsFirstOrder.state_dim(),
            SystemKind::SecondOrder => DubinsSecondOrder.state_dim(),
        }
    }
    fn control_dim(&self) -> usize {
        3
    }
    fn drift(&self, x: &[f64], f: &mut [f64]) {
        match self.0 {
            SystemKind::FirstOrder => DubinsFirstOrder.drift(x, f),
            SystemKind::SecondOrder => DubinsSecondOrder.drift(x, f),
        }
    }
    fn input_matrix(&self, x: &[f64], g: &mut [f64]) {
        match self.0 {
            SystemKind::FirstOrder => DubinsFirstOrder.input_matrix(x, g),
            SystemKind::SecondOrder => DubinsSecondOrder.input_matrix(x, g),
        }
    }
    fn field_jacobian_x(&self, x: &[f64], u: &[f64], jac: &mut [f64]) {
        match self.0 {
            SystemKind::FirstOrder => DubinsFirstOrder.field_jacobian_x(x, u, jac),
            SystemKind::SecondOrder => DubinsSecondOrder.field_jacobian_x(x, u, jac),
        }
    }
    fn fields_with_jacobians(
        &self,
        x: &[f64],
        f: &mut [f64],
        g: &mut [f64],
        jf: &mut [f64],
        jg: &mut [f64],
    ) {
        match self.0 {
            SystemKind::FirstOrder => DubinsFirstOrder.fields_with_jacobians(x, f, g, jf, jg),
            SystemKind::SecondOrder => DubinsSecondOrder.fields_with_jacobians(x, f, g, jf, jg),
        }
    }
    fn field_with_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        field: &mut [f64],
        jac: &mut [f64],
        g: &mut [f64],
    ) {
        match self.0 {
            SystemKind::FirstOrder => DubinsFirstOrder.field_with_jacobians(x, u, field, jac, g),
            SystemKind::SecondOrder => DubinsSecondOrder.field_with_jacobians(x, u, field, jac, g),
        }
    }
}
