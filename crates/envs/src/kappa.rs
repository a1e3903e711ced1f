//! The class-K functions a scenario asks for: [`Kappa`] (from `amcbf-nets`) built from the
//! scenario's settings. The one place that decides how many functions a system's filter has.

use amcbf_nets::{Kappa, NetsError, NetworkSpec};
use rand::Rng;

use crate::scenario::{ClassKForm, ClassKInit, Scenario, SystemKind};

impl Scenario {
    /// Number of class-K functions of the filter: one per order of the system's CBF (`kappa`
    /// for the first-order car, `alpha_1, alpha_2` for the HOCBF of the second-order car).
    pub fn class_k_count(&self) -> usize {
        match self.system.kind {
            SystemKind::FirstOrder => 1,
            SystemKind::SecondOrder => 2,
        }
    }

    /// The linear baseline: `class_k.linear_gains`.
    pub fn linear_class_k(&self) -> Result<Kappa, NetsError> {
        Kappa::linear(&self.class_k.linear_gains)
    }

    /// Fresh class-K networks (seeded by `rng`) with the scenario's form, sizes, slope bound and
    /// initialisation.
    pub fn class_k_networks(&self, rng: &mut impl Rng) -> Result<Kappa, NetsError> {
        let ck = &self.class_k;
        let start = (ck.init == ClassKInit::Gain).then_some(ck.linear_gains.as_slice());
        if ck.form == ClassKForm::Discrete {
            return Kappa::discrete(self.class_k_count(), &ck.hidden, self.system.dt, start, rng);
        }
        let spec = NetworkSpec {
            hidden: &ck.hidden,
            eps: ck.eps,
            max_slope: ck.max_slope,
            start_gains: start,
        };
        Kappa::networks(self.class_k_count(), &spec, rng)
    }
}
