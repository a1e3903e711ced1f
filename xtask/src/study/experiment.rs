//! The paper's three experiments, as a type: `--only` parses into it, claims are decided on it,
//! and its names are the scenario stems (`scenarios/<name>.toml`) and the keys of
//! `summary.json`.

use std::fmt;

/// One of the paper's experiments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, clap::ValueEnum)]
pub(crate) enum Experiment {
    /// Paper Sec. IV-A: the first-order car to a goal past an obstacle, on the best path.
    Optimality,
    /// Paper Sec. IV-B: a concave notch on the way that traps a goal-seeking CBF controller.
    Stability,
    /// Paper Sec. IV-C: the second-order car with a norm-bounded input, where a linear HOCBF's
    /// QP turns infeasible.
    Feasibility,
}

impl Experiment {
    /// Every experiment, in report order.
    pub(crate) const ALL: [Experiment; 3] = [
        Experiment::Optimality,
        Experiment::Stability,
        Experiment::Feasibility,
    ];

    /// The name: the scenario's file stem and the key in `summary.json`.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Experiment::Optimality => "optimality",
            Experiment::Stability => "stability",
            Experiment::Feasibility => "feasibility",
        }
    }

    /// The experiment of a name (`None` for a scenario of one's own, e.g. from `train`).
    pub(crate) fn of_name(name: &str) -> Option<Experiment> {
        Experiment::ALL.into_iter().find(|e| e.name() == name)
    }

    /// The committed scenario file, relative to the project root.
    pub(crate) fn scenario_file(self) -> String {
        format!("scenarios/{}.toml", self.name())
    }
}

impl fmt::Display for Experiment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The experiments of `only` (all when `None`), in report order, each once.
pub(crate) fn chosen(only: Option<&[Experiment]>) -> Vec<Experiment> {
    Experiment::ALL
        .into_iter()
        .filter(|e| only.is_none_or(|list| list.contains(e)))
        .collect()
}
