use serde::{Deserialize, Serialize};

/// The methods compared on every experiment (DESIGN 2.6). With the `clap` feature, a clap value
/// under the same names as in files ([`Method::name`]). Declared in name order, so that maps
/// keyed by it list the methods alphabetically.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Method {
    /// Learned class-K, multi-step training with the scenario's horizon `H`.
    #[serde(rename = "amcbf")]
    #[cfg_attr(feature = "clap", value(name = "amcbf"))]
    Amcbf,
    /// AM-CBF with a contextual class-K function (beyond the paper): the last function
    /// is `g(c) k(h)`, `g` in `(0, 1)` a learned gate of the obstacle's approach speed `c`;
    /// otherwise as `amcbf`. Not in [`Method::ALL`]: a study runs it when asked
    /// (`reproduce --with amcbf-ctx`).
    #[serde(rename = "amcbf-ctx")]
    #[cfg_attr(feature = "clap", value(name = "amcbf-ctx"))]
    AmcbfCtx,
    /// Learned class-K, single-step training (`H = 0`): the ablation of the multi-step idea.
    #[serde(rename = "amcbf-h0")]
    #[cfg_attr(feature = "clap", value(name = "amcbf-h0"))]
    AmcbfH0,
    /// DDPG through the filter with the fixed linear class-K (the paper's baseline).
    #[serde(rename = "linear")]
    #[cfg_attr(feature = "clap", value(name = "linear"))]
    Linear,
    /// The linear class-K at the slope bound (`class_k.max_slope` for every function), the
    /// function AM-CBF's networks can at most become; otherwise as `linear`.
    #[serde(rename = "linear-max")]
    #[cfg_attr(feature = "clap", value(name = "linear-max"))]
    LinearMax,
    /// The linear class-K at the gains picked on the tuning split (`class_k.tuned_gains`, set
    /// from `cargo xtask tune`'s pick); otherwise as `linear`.
    #[serde(rename = "linear-tuned")]
    #[cfg_attr(feature = "clap", value(name = "linear-tuned"))]
    LinearTuned,
    /// No learning: the goal-seeking controller behind the linear CBF-QP.
    #[serde(rename = "nominal")]
    #[cfg_attr(feature = "clap", value(name = "nominal"))]
    Nominal,
    /// TD3 with the filter as part of the environment, as a standard library runs it: the
    /// critic scores the proposed action `u_RL`, the target action and the actor's objective
    /// leave the QP out (no differentiation through it); the linear class-K of `linear`.
    #[serde(rename = "shielded")]
    #[cfg_attr(feature = "clap", value(name = "shielded"))]
    Shielded,
}

impl Method {
    /// Every method, in report order: AM-CBF and its single-step ablation, the linear
    /// baselines (the paper's gain, and the slope bound AM-CBF's networks can at most reach),
    /// TD3 with the filter in the environment, and the nominal controller.
    pub const ALL: [Method; 7] = [
        Method::Amcbf,
        Method::AmcbfH0,
        Method::Linear,
        Method::LinearMax,
        Method::LinearTuned,
        Method::Shielded,
        Method::Nominal,
    ];

    /// The methods a study may add to [`Method::ALL`] on request.
    pub const EXTRA: [Method; 1] = [Method::AmcbfCtx];

    /// Every method there is: [`Method::ALL`], then [`Method::EXTRA`] (the order of reports and
    /// figures).
    pub fn every() -> impl Iterator<Item = Method> {
        Self::ALL.into_iter().chain(Self::EXTRA)
    }

    /// The method's name in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Amcbf => "amcbf",
            Method::AmcbfCtx => "amcbf-ctx",
            Method::AmcbfH0 => "amcbf-h0",
            Method::Linear => "linear",
            Method::Nominal => "nominal",
            Method::LinearMax => "linear-max",
            Method::LinearTuned => "linear-tuned",
            Method::Shielded => "shielded",
        }
    }

    /// Parses a method name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::every().find(|m| m.name() == name)
    }

    /// Whether the learner's model passes its actions through the filter (the critic scores
    /// the filtered `u_R`, and targets and `J_H` go through the QP): all but `shielded`.
    pub fn filter_in_learner(self) -> bool {
        self != Method::Shielded
    }

    /// Whether the class-K functions are learned.
    pub fn learns_class_k(self) -> bool {
        matches!(self, Method::Amcbf | Method::AmcbfCtx | Method::AmcbfH0)
    }

    /// Whether the method trains with the scenario's multi-step horizon `H` (`J_H`); the others
    /// use `H = 0`.
    pub fn multi_step(self) -> bool {
        matches!(self, Method::Amcbf | Method::AmcbfCtx)
    }

    /// Whether the last class-K function takes a context (`amcbf-ctx`).
    pub fn contextual(self) -> bool {
        self == Method::AmcbfCtx
    }
}
