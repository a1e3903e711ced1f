//! The evaluation metrics of a study, as a type: `summary.json`'s keys, the report's columns and
//! what claims are decided on. A misspelt metric does not compile.

use amcbf_envs::EvalMetrics;
use serde::{Deserialize, Serialize};

/// One evaluation metric (a field of [`EvalMetrics`]). Declared in name order, so that maps keyed
/// by it list the metrics alphabetically, as `summary.json` does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Metric {
    CollisionRate,
    FinalDistance,
    InfeasibleRate,
    InfeasibleSteps,
    MeanReturn,
    MinBarrier,
    OutOfArenaRate,
    PathLength,
    StalledRate,
    StuckRate,
    SuccessRate,
    TimeToGoal,
    TrappedRate,
}

impl Metric {
    /// The metrics of `summary.json`, in table order.
    pub(crate) const TABLE: [Metric; 13] = [
        Metric::SuccessRate,
        Metric::CollisionRate,
        Metric::TrappedRate,
        Metric::StalledRate,
        Metric::FinalDistance,
        Metric::StuckRate,
        Metric::InfeasibleRate,
        Metric::InfeasibleSteps,
        Metric::MeanReturn,
        Metric::PathLength,
        Metric::TimeToGoal,
        Metric::MinBarrier,
        Metric::OutOfArenaRate,
    ];

    /// The metrics of the generalisation table.
    pub(crate) const GENERALISATION: [Metric; 7] = [
        Metric::SuccessRate,
        Metric::CollisionRate,
        Metric::TrappedRate,
        Metric::StalledRate,
        Metric::OutOfArenaRate,
        Metric::InfeasibleRate,
        Metric::MeanReturn,
    ];

    /// The metric of a name (`None` for an unknown one).
    pub(crate) fn parse(name: &str) -> Option<Metric> {
        Metric::TABLE.into_iter().find(|m| m.name() == name)
    }

    /// The name: the [`EvalMetrics`] field and the key in files.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Metric::CollisionRate => "collision_rate",
            Metric::FinalDistance => "final_distance",
            Metric::InfeasibleRate => "infeasible_rate",
            Metric::InfeasibleSteps => "infeasible_steps",
            Metric::MeanReturn => "mean_return",
            Metric::MinBarrier => "min_barrier",
            Metric::OutOfArenaRate => "out_of_arena_rate",
            Metric::PathLength => "path_length",
            Metric::StalledRate => "stalled_rate",
            Metric::StuckRate => "stuck_rate",
            Metric::SuccessRate => "success_rate",
            Metric::TimeToGoal => "time_to_goal",
            Metric::TrappedRate => "trapped_rate",
        }
    }

    /// The metric's value in `m` (`None` where undefined: the path length and time to goal of
    /// an evaluation without a success).
    pub(crate) fn of(self, m: &EvalMetrics) -> Option<f64> {
        match self {
            Metric::CollisionRate => Some(m.collision_rate),
            Metric::FinalDistance => Some(m.final_distance),
            Metric::InfeasibleRate => Some(m.infeasible_rate),
            Metric::InfeasibleSteps => Some(m.infeasible_steps),
            Metric::MeanReturn => Some(m.mean_return),
            Metric::MinBarrier => Some(m.min_barrier),
            Metric::OutOfArenaRate => Some(m.out_of_arena_rate),
            Metric::PathLength => m.path_length,
            Metric::StalledRate => Some(m.stalled_rate),
            Metric::StuckRate => Some(m.stuck_rate),
            Metric::SuccessRate => Some(m.success_rate),
            Metric::TimeToGoal => m.time_to_goal,
            Metric::TrappedRate => Some(m.trapped_rate),
        }
    }
}

impl std::fmt::Display for Metric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names are the serialised field names of `EvalMetrics` and its values, and the derived
    /// order is the name order.
    #[test]
    fn names_values_and_order_match_the_serialised_metrics() {
        let m = EvalMetrics {
            success_rate: 0.1,
            collision_rate: 0.2,
            out_of_arena_rate: 0.3,
            stuck_rate: 0.4,
            trapped_rate: 0.5,
            stalled_rate: 0.6,
            timeout_rate: 0.7,
            infeasible_rate: 0.8,
            infeasible_steps: 0.9,
            mean_return: -1.0,
            path_length: Some(1.1),
            time_to_goal: None,
            min_barrier: 1.2,
            final_distance: 1.3,
        };
        let v = serde_json::to_value(&m).unwrap();
        for metric in Metric::TABLE {
            assert_eq!(v[metric.name()].as_f64(), metric.of(&m), "{metric}");
            let json = serde_json::to_string(&metric).unwrap();
            assert_eq!(json, format!("\"{}\"", metric.name()));
        }
        let mut sorted = Metric::TABLE;
        sorted.sort();
        let names: Vec<&str> = sorted.iter().map(|m| m.name()).collect();
        let mut by_name = names.clone();
        by_name.sort_unstable();
        assert_eq!(names, by_name);
    }
}
