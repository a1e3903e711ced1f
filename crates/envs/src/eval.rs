use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvState, EpisodeEnd};
use crate::filter::SafetyFilter;
use crate::scenario::Scenario;
use amcbf_nets::Kappa;

/// One episode as it happened.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// The reset seed.
    pub seed: u64,
    /// How it ended.
    pub end: EpisodeEnd,
    /// `sum_t gamma^t r_t`.
    pub discounted_return: f64,
    /// Steps taken.
    pub steps: usize,
    /// Positions visited, start included.
    pub path: Vec<[f64; 2]>,
    /// Length of the path.
    pub path_length: f64,
    /// Steps (0-based) at which the hard CBF-QP was infeasible.
    pub infeasible_steps: Vec<usize>,
    /// Smallest barrier value along the episode.
    pub min_barrier: f64,
    /// The goal position.
    pub goal: [f64; 2],
    /// Distance from the goal position at the end.
    pub final_distance: f64,
    /// The episode's obstacles `(c_x, c_y, r)` when its task was drawn from a `[tasks]` family
    /// (otherwise they are the scenario's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacles: Option<Vec<[f64; 3]>>,
}

/// The evaluation metrics of DESIGN 2.6 over a set of episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    /// Episodes that reached the goal.
    pub success_rate: f64,
    /// Episodes that ended in a collision.
    pub collision_rate: f64,
    /// Episodes that left the arena.
    pub out_of_arena_rate: f64,
    /// Episodes that stopped making progress away from the goal (trapped + stalled).
    pub stuck_rate: f64,
    /// Stuck episodes that ended in contact with an obstacle boundary (a CBF trap).
    pub trapped_rate: f64,
    /// Stuck episodes that ended away from every obstacle.
    pub stalled_rate: f64,
    /// Episodes that hit the time limit.
    pub timeout_rate: f64,
    /// Episodes with at least one infeasible CBF-QP.
    pub infeasible_rate: f64,
    /// Infeasible steps per episode.
    pub infeasible_steps: f64,
    /// Mean discounted return.
    pub mean_return: f64,
    /// Mean path length of successful episodes (`None` without any).
    pub path_length: Option<f64>,
    /// Mean time to the goal in seconds of successful episodes (`None` without any).
    pub time_to_goal: Option<f64>,
    /// Smallest barrier value over all episodes.
    pub min_barrier: f64,
    /// Mean distance from the goal position at the end of the episodes.
    pub final_distance: f64,
}

/// Runs one episode: `policy(state, obs)` proposes `u_RL`, the filter makes it safe, the world
/// steps.
pub fn run_episode(
    env: &mut Env,
    filter: &mut SafetyFilter,
    kappa: &Kappa,
    policy: &mut dyn FnMut(&EnvState, &[f64]) -> Vec<f64>,
    seed: u64,
    gamma: f64,
) -> EpisodeRecord {
    let mut obs = env.reset(seed);
    // The filter guards the episode's own obstacles (its task's, with a `[tasks]` family).
    filter.set_obstacles(env.obstacles());
    let family = env.scenario().tasks.as_ref().is_some_and(|t| t.draws());
    let obstacles = family.then(|| {
        env.obstacles()
            .iter()
            .map(|o| [o.center[0], o.center[1], o.radius])
            .collect()
    });
    let s = env.state();
    let goal = [s.goal[0], s.goal[1]];
    let mut path = vec![[s.x[0], s.x[1]]];
    let (mut ret, mut discount, mut min_barrier) = (0.0, 1.0, env.min_barrier());
    let mut infeasible_steps = Vec::new();
    loop {
        let u_rl = policy(env.state(), &obs);
        let f = filter.filter(&env.state().x, &u_rl, kappa);
        if f.infeasible {
            infeasible_steps.push(env.state().t);
        }
        let step = env.step(&f.u);
        ret += discount * step.reward;
        discount *= gamma;
        let x = &env.state().x;
        path.push([x[0], x[1]]);
        min_barrier = min_barrier.min(env.min_barrier());
        obs = step.obs;
        if let Some(end) = step.end {
            let path_length = path
                .windows(2)
                .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
                .sum();
            return EpisodeRecord {
                seed,
                end,
                discounted_return: ret,
                steps: env.state().t,
                path,
                path_length,
                infeasible_steps,
                min_barrier,
                goal,
                final_distance: env.goal_distance(),
                obstacles,
            };
        }
    }
}

/// The metrics of a set of episodes.
pub fn metrics(records: &[EpisodeRecord], dt: f64) -> EvalMetrics {
    let n = records.len().max(1) as f64;
    let rate = |e: EpisodeEnd| records.iter().filter(|r| r.end == e).count() as f64 / n;
    let ok: Vec<&EpisodeRecord> = records
        .iter()
        .filter(|r| r.end == EpisodeEnd::Goal)
        .collect();
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    EvalMetrics {
        success_rate: rate(EpisodeEnd::Goal),
        collision_rate: rate(EpisodeEnd::Collision),
        out_of_arena_rate: rate(EpisodeEnd::OutOfArena),
        stuck_rate: rate(EpisodeEnd::Trapped) + rate(EpisodeEnd::Stalled),
        trapped_rate: rate(EpisodeEnd::Trapped),
        stalled_rate: rate(EpisodeEnd::Stalled),
        timeout_rate: rate(EpisodeEnd::TimeLimit),
        infeasible_rate: records
            .iter()
            .filter(|r| !r.infeasible_steps.is_empty())
            .count() as f64
            / n,
        infeasible_steps: records
            .iter()
            .map(|r| r.infeasible_steps.len() as f64)
            .sum::<f64>()
            / n,
        mean_return: records.iter().map(|r| r.discounted_return).sum::<f64>() / n,
        path_length: mean(ok.iter().map(|r| r.path_length).collect()),
        time_to_goal: mean(ok.iter().map(|r| r.steps as f64 * dt).collect()),
        min_barrier: records
            .iter()
            .map(|r| r.min_barrier)
            .fold(f64::INFINITY, f64::min),
        final_distance: records.iter().map(|r| r.final_distance).sum::<f64>() / n,
    }
}

/// Evaluates a policy on the scenario's fixed evaluation episodes (reset seeds
/// `evaluation.seed + k`, or `evaluation.tuning_seed + k` on the tuning split).
pub fn evaluate(
    scenario: &Scenario,
    kappa: &Kappa,
    policy: &mut dyn FnMut(&EnvState, &[f64]) -> Vec<f64>,
) -> (EvalMetrics, Vec<EpisodeRecord>) {
    evaluate_first(scenario, scenario.evaluation.episodes, kappa, policy)
}

/// [`evaluate`] on the first `episodes` of the scenario's evaluation episodes only (the same
/// episodes, so a prefix of what [`evaluate`] runs).
pub fn evaluate_first(
    scenario: &Scenario,
    episodes: usize,
    kappa: &Kappa,
    policy: &mut dyn FnMut(&EnvState, &[f64]) -> Vec<f64>,
) -> (EvalMetrics, Vec<EpisodeRecord>) {
    let mut env = Env::new(scenario);
    let mut filter = SafetyFilter::new(scenario);
    let gamma = scenario.training.gamma;
    let records: Vec<EpisodeRecord> = (0..episodes as u64)
        .map(|k| {
            run_episode(
                &mut env,
                &mut filter,
                kappa,
                policy,
                scenario.evaluation.episode_seed(k),
                gamma,
            )
        })
        .collect();
    (metrics(&records, scenario.system.dt), records)
}
