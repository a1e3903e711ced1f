use amcbf_nets::{ClassK, ClassKNet, LinearClassK, MonotoneActivation, NetsError};
use amcbf_tape::{Mat, Tape, Var};
use rand::Rng;

use crate::scenario::{ClassKInit, Scenario, SystemKind};

/// The class-K functions of a filter: `kappa` for the first-order car, `(alpha_1, alpha_2)` for the
/// HOCBF of the second-order car; fixed linear gains (the baseline) or learned networks (AM-CBF).
#[derive(Clone, Debug, PartialEq)]
pub enum Kappa {
    /// `k z` per function, from the scenario's `class_k.linear_gains`.
    Linear(Vec<LinearClassK>),
    /// Class-K networks with the scenario's hidden sizes.
    Network(Vec<ClassKNet>),
}

fn count(kind: SystemKind) -> usize {
    match kind {
        SystemKind::FirstOrder => 1,
        SystemKind::SecondOrder => 2,
    }
}

impl Kappa {
    /// The scenario's linear gains.
    pub fn linear(scenario: &Scenario) -> Result<Self, NetsError> {
        let fns = scenario
            .class_k
            .linear_gains
            .iter()
            .map(|&g| LinearClassK::new(g))
            .collect::<Result<_, _>>()?;
        Ok(Kappa::Linear(fns))
    }

    /// Fresh networks (seeded by `rng`).
    pub fn network(scenario: &Scenario, rng: &mut impl Rng) -> Result<Self, NetsError> {
        let ck = &scenario.class_k;
        let fns = (0..count(scenario.system.kind))
            .map(|i| {
                let mut net =
                    ClassKNet::new(&ck.hidden, MonotoneActivation::Softplus, ck.eps, rng)?;
                if let Some(l) = ck.max_slope {
                    net = net.with_max_slope(l)?;
                }
                match (ck.init, ck.linear_gains.get(i)) {
                    (ClassKInit::Gain, Some(&g)) => net.match_slope_at_zero(g),
                    _ => Ok(net),
                }
            })
            .collect::<Result<_, _>>()?;
        Ok(Kappa::Network(fns))
    }

    /// Number of functions.
    pub fn len(&self) -> usize {
        match self {
            Kappa::Linear(f) => f.len(),
            Kappa::Network(f) => f.len(),
        }
    }

    /// Whether there are no functions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the functions have parameters to learn.
    pub fn is_learned(&self) -> bool {
        matches!(self, Kappa::Network(_))
    }

    /// Function `i`.
    pub fn get(&self, i: usize) -> &dyn ClassK {
        match self {
            Kappa::Linear(f) => &f[i],
            Kappa::Network(f) => &f[i],
        }
    }

    /// All parameters, function after function.
    pub fn params(&self) -> Vec<Mat<f64>> {
        (0..self.len())
            .flat_map(|i| self.get(i).params().to_vec())
            .collect()
    }

    /// Replaces all parameters (in [`Kappa::params`] order).
    ///
    /// # Panics
    /// When the count differs (a programming error).
    pub fn set_params(&mut self, flat: &[Mat<f64>]) {
        let mut at = 0;
        if let Kappa::Network(fns) = self {
            for f in fns.iter_mut() {
                for p in f.params_mut() {
                    p.copy_from(&flat[at]);
                    at += 1;
                }
            }
        }
        assert_eq!(
            at,
            flat.len(),
            "set_params: {} tensors for {at} parameters",
            flat.len()
        );
    }

    /// Records every function's parameters on the tape.
    pub fn bind(&self, tape: &mut Tape) -> Vec<Vec<Var>> {
        (0..self.len()).map(|i| self.get(i).bind(tape)).collect()
    }

    /// `(kappa_i(z), kappa_i'(z))` at plain values.
    pub fn eval(&self, i: usize, z: &[f64]) -> (Vec<f64>, Vec<f64>) {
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
