#![doc = include_str!("../README.md")]
//!
//! The worlds of AM-CBF's three experiments and the safety filter that keeps the car safe.
//!
//! * [`Scenario`]: one TOML file per experiment, every value validated; errors name the file, the
//!   key's full path and its line and column ([`ScenarioError`]).
//! * [`Env`]: `reset(seed)` and `step(u)` for the first- and second-order Dubins cars, with the
//!   observation and reward of [`Features`] and the episode ends of [`EpisodeEnd`].
//! * [`SafetyFilter`]: the CBF-QP `min ||u - u_RL||^2` with one row per obstacle,
//!   `L_f h + L_g h u >= -kappa(h)` (first order) or the HOCBF row
//!   `L_f^2 h + L_g L_f h u + alpha_1'(h) hdot + alpha_2(hdot + alpha_1(h)) >= 0` (second order),
//!   and the input limits; relaxed on infeasibility. [`SafetyFilter::filter_on_tape`] is the same
//!   filter on a batch, differentiable with respect to `u_RL`, the class-K weights and the state.
//! * [`nominal_action`]: the goal-seeking controller; [`evaluate`]: the evaluation metrics.

mod car;
mod cbf;
mod env;
mod eval;
mod features;
mod filter;
mod kappa;
mod locate;
mod nominal;
mod scenario;
mod tape_ops;
mod task;
mod walls;

/// The filter's class-K functions (defined in `amcbf-nets`).
pub use amcbf_nets::Kappa;
pub use car::Car;
pub use cbf::terms_per_obstacle;
pub use env::{Env, EnvState, EpisodeEnd, Step};
pub use eval::{evaluate, evaluate_first, metrics, run_episode, EpisodeRecord, EvalMetrics};
pub use features::{wrap_angle, Features, RAYS};
pub use filter::{Filtered, Rows, SafetyFilter};
pub use kappa::GATE_START;
pub use locate::Location;
pub use nominal::nominal_action;
pub use scenario::{
    Arena, BoxLimits, ClassKForm, ClassKInit, ClassKSettings, CrashCost, CriticKind, Episode,
    EvalSplit, Evaluation, FilterSettings, Frame, Limits, Noise, Nominal, Observation, Obstacle,
    Products, Region, Reward, Scenario, ScenarioError, ScenarioIssue, System, SystemKind, Tasks,
    Training, MAX_FILE_BYTES,
};
pub use tape_ops::{
    barrier_terms_on_tape, barrier_values_on_tape, observe_on_tape, reward_on_tape, step_on_tape,
};
pub use task::{obstacles_of, task_dim, task_rows, DrawnTask, GOAL_DIM, OBSTACLE_ROWS};
pub use walls::Wall;
