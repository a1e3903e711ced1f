use amcbf_envs::Noise;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Exploration noise added to `mu(o)`: Ornstein-Uhlenbeck (reset every episode) or Gaussian.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Exploration {
    kind: Noise,
    dt: f64,
    half_range: Vec<f64>,
    state: Vec<f64>,
}

impl Exploration {
    /// Noise of the scenario's kind for controls with half-ranges `half_range` and step `dt`.
    /// Gaussian noise is sized to the half-range (`sigma` is a fraction of it); the
    /// Ornstein-Uhlenbeck process keeps its absolute `sigma`, as in the DDPG paper.
    pub fn new(kind: Noise, half_range: Vec<f64>, dt: f64) -> Self {
        Self {
            kind,
            dt,
            state: vec![0.0; half_range.len()],
            half_range,
        }
    }

    /// Starts a new episode.
    pub fn reset(&mut self) {
        self.state.iter_mut().for_each(|v| *v = 0.0);
    }

    /// The next noise sample.
    pub fn sample(&mut self, rng: &mut impl Rng) -> Vec<f64> {
        match self.kind {
            Noise::Ou { sigma, theta } => {
                for v in &mut self.state {
                    let w: f64 = rng.sample(StandardNormal);
                    *v += -theta * *v * self.dt + sigma * self.dt.sqrt() * w;
                }
                self.state.clone()
            }
            Noise::Gaussian { sigma } => self
                .half_range
                .iter()
                .map(|r| sigma * r * rng.sample::<f64, _>(StandardNormal))
                .collect(),
        }
    }
}
