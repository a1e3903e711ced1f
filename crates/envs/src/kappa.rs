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
        if ck.form == ClassKForm::Discrete {
            let start = self.network_spec().start_gains;
            return Kappa::discrete(self.class_k_count(), &ck.hidden, self.system.dt, start, rng);
        }
        Kappa::networks(self.class_k_count(), &self.network_spec(), rng)
    }

    /// Fresh class-K networks as [`Scenario::class_k_networks`] (the `monotone` form), the last
    /// gated by a context ([`Kappa::contextual`], the `amcbf-ctx` method), its gate of the same
    /// hidden sizes starting at [`GATE_START`].
    pub fn class_k_contextual(&self, rng: &mut impl Rng) -> Result<Kappa, NetsError> {
        let ck = &self.class_k;
        if ck.form != ClassKForm::Monotone {
            return Err(NetsError::Config(
                "class_k.form: the contextual class-K function gates monotone networks; \
                 amcbf-ctx needs form = \"monotone\""
                    .to_string(),
            ));
        }
        Kappa::contextual(self.class_k_count(), &self.network_spec(), GATE_START, rng)
    }

    /// The class-K networks' sizes, slope bound and start (`kappa'(0)` at the linear gains
    /// with `init = "gain"`).
    fn network_spec(&self) -> NetworkSpec<'_> {
        let ck = &self.class_k;
        NetworkSpec {
            hidden: &ck.hidden,
            eps: ck.eps,
            max_slope: ck.max_slope,
            start_gains: (ck.init == ClassKInit::Gain).then_some(ck.linear_gains.as_slice()),
        }
    }
}

/// Where the context gate of `amcbf-ctx` starts, `g = 0.75` for every context: the gated
/// network then starts at `k'(0) = gain / 0.75`, room left below the slope bound on every
/// experiment (feasibility: 6.7 under 10), and the gate can move both ways.
pub const GATE_START: f64 = 0.75;
