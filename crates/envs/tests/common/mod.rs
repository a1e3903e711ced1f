//! Shared by the integration tests of `amcbf-envs`.

use amcbf_envs::{Kappa, Scenario};
use amcbf_nets::Params;
use rand::rngs::StdRng;
use rand::Rng;

/// The contextual functions of `amcbf-ctx` drawn from `rng`, their gate's weights then redrawn in
/// `[-1.5, 1.5)` from it (at its start the gate is constant and the context would not show).
pub fn scrambled_gate(s: &Scenario, rng: &mut StdRng) -> Kappa {
    let mut kappa = s.class_k_contextual(rng).unwrap();
    let gate = kappa.gate().unwrap().params().len();
    let all = kappa.tensors_mut();
    let first = all.len() - gate;
    for p in all.into_iter().skip(first) {
        for j in 0..p.ncols() {
            for i in 0..p.nrows() {
                p[(i, j)] = rng.random_range(-1.5..1.5);
            }
        }
    }
    kappa
}
