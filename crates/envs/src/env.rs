use std::collections::VecDeque;

use amcbf_dynamics::{CircularBarrier, ControlAffine, Stepper};
use rand::rngs::StdRng;
use rand::SeedableRng;

use crate::car::Car;
use crate::features::Features;
use crate::scenario::{CrashCost, Scenario};
use crate::task::task_rows;

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// The position came within the goal tolerance (terminal).
    Goal,
    /// A barrier became negative (terminal, penalised).
    Collision,
    /// The car left the arena (terminal, penalised).
    OutOfArena,
    /// At the time limit, without progress over the stuck window, in contact with an obstacle
    /// boundary (within `episode.trap_distance` of it): caught in a CBF trap (truncation).
    Trapped,
    /// At the time limit, without progress over the stuck window, away from every obstacle
    /// (truncation).
    Stalled,
    /// The time limit (truncation, bootstrapped).
    TimeLimit,
}

impl EpisodeEnd {
    /// Every end, in declaration order.
    pub const ALL: [EpisodeEnd; 6] = [
        EpisodeEnd::Goal,
        EpisodeEnd::Collision,
        EpisodeEnd::OutOfArena,
        EpisodeEnd::Trapped,
        EpisodeEnd::Stalled,
        EpisodeEnd::TimeLimit,
    ];

    /// The end's name, as files write it (its serde name).
    pub fn name(self) -> &'static str {
        match self {
            EpisodeEnd::Goal => "goal",
            EpisodeEnd::Collision => "collision",
            EpisodeEnd::OutOfArena => "out_of_arena",
            EpisodeEnd::Trapped => "trapped",
            EpisodeEnd::Stalled => "stalled",
            EpisodeEnd::TimeLimit => "time_limit",
        }
    }

    /// Whether the end is terminal (no bootstrap) rather than a truncation.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            EpisodeEnd::Goal | EpisodeEnd::Collision | EpisodeEnd::OutOfArena
        )
    }
}

/// The full state the filter and the trainer see: the system's state, the episode's goal and
/// the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvState {
    /// System state.
    pub x: Vec<f64>,
    /// Goal `(p_x, p_y, theta)`.
    pub goal: Vec<f64>,
    /// Steps taken in this episode.
    pub t: usize,
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Vec<f64>,
    /// Reward of the step (with the crash penalty on a crash).
    pub reward: f64,
    /// How the episode ended, if it did.
    pub end: Option<EpisodeEnd>,
}

/// A scenario's world: `reset(seed)`, then `step(u)` with the (already filtered) action.
pub struct Env {
    scenario: Scenario,
    car: Car,
    stepper: Stepper,
    features: Features,
    state: EnvState,
    distances: VecDeque<f64>,
}

impl Env {
    /// The world of a (validated) scenario.
    pub fn new(scenario: &Scenario) -> Self {
        let car = Car(scenario.system.kind);
        let features = Features {
            kind: scenario.system.kind,
            barriers: scenario.barriers(),
            distance_weight: scenario.reward.distance,
            velocity_weight: scenario.reward.velocity,
            step_penalty: scenario.reward.step,
            frame: scenario.observation.frame,
            centre: [
                0.5 * (scenario.arena.x[0] + scenario.arena.x[1]),
                0.5 * (scenario.arena.y[0] + scenario.arena.y[1]),
            ],
            length_scale: scenario.observation.length_scale.unwrap_or(
                0.5 * (scenario.arena.x[1] - scenario.arena.x[0])
                    .max(scenario.arena.y[1] - scenario.arena.y[0]),
            ),
            arena: [scenario.arena.x, scenario.arena.y],
        };
        let n = car.state_dim();
        Self {
            stepper: Stepper {
                dt: scenario.system.dt,
                integrator: scenario.system.integrator,
            },
            car,
            features,
            state: EnvState {
                x: vec![0.0; n],
                goal: vec![0.0; 3],
                t: 0,
            },
            distances: VecDeque::new(),
            scenario: scenario.clone(),
        }
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// The car.
    pub fn car(&self) -> Car {
        self.car
    }
    /// The discrete step.
    pub fn stepper(&self) -> Stepper {
        self.stepper
    }
    /// Observation and reward functions.
    pub fn features(&self) -> &Features {
        &self.features
    }
    /// The current state.
    pub fn state(&self) -> &EnvState {
        &self.state
    }
    /// The current episode's obstacles (the scenario's, or its task's with a `[tasks]` family).
    pub fn obstacles(&self) -> &[CircularBarrier] {
        &self.features.barriers
    }
    /// The current episode's task as rows: goal, then obstacles (see [`crate::task_rows`]).
    pub fn task_rows(&self) -> Vec<f64> {
        task_rows(&self.state.goal, &self.features.barriers)
    }
    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.features.obs_dim()
    }

    /// Starts an episode: its task drawn with a generator seeded by `seed` (start and goal from
    /// the scenario's regions; with a `[tasks]` family, the whole task moved and its obstacles
    /// jittered, see [`Scenario::draw_task`]). Returns the first observation.
    pub fn reset(&mut self, seed: u64) -> Vec<f64> {
        let mut rng = StdRng::seed_from_u64(seed);
        let task = self.scenario.draw_task(&mut rng);
        self.features.barriers = task.obstacles;
        self.state.x.fill(0.0);
        self.state.x[..3].copy_from_slice(&task.start);
        self.state.goal.copy_from_slice(&task.goal);
        self.state.t = 0;
        self.distances.clear();
        self.distances.push_back(self.position_error());
        self.observe()
    }

    /// Sets the state directly (for tests and evaluation of given situations).
    pub fn set_state(&mut self, state: EnvState) {
        self.state = state;
        self.distances.clear();
        self.distances.push_back(self.position_error());
    }

    /// The observation of the current state.
    pub fn observe(&self) -> Vec<f64> {
        let mut o = vec![0.0; self.obs_dim()];
        self.features
            .observe(&self.state.x, &self.state.goal, &mut o, None);
        o
    }

    fn position_error(&self) -> f64 {
        let x = &self.state.x;
        ((x[0] - self.state.goal[0]).powi(2) + (x[1] - self.state.goal[1]).powi(2)).sqrt()
    }

    /// Distance from the goal position at the current state.
    pub fn goal_distance(&self) -> f64 {
        self.position_error()
    }

    /// Distance from the car to the nearest obstacle boundary, `min_i ||p - c_i|| - r_i`
    /// (`+inf` without obstacles).
    pub fn obstacle_clearance(&self) -> f64 {
        let x = &self.state.x;
        self.features
            .barriers
            .iter()
            .map(|b| {
                ((x[0] - b.center[0]).powi(2) + (x[1] - b.center[1]).powi(2)).sqrt() - b.radius
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The smallest barrier value at the current state (`+inf` without obstacles).
    pub fn min_barrier(&self) -> f64 {
        self.features
            .barriers
            .iter()
            .map(|b| b.h(&self.state.x))
            .fold(f64::INFINITY, f64::min)
    }

    /// The terminal end of state `x` with goal `goal`, if it is one: out of the arena (or not
    /// finite), a collision, or the goal. The one test of both `Env::step` and the `J_H` rollout.
    pub fn terminal_end(&self, x: &[f64], goal: &[f64]) -> Option<EpisodeEnd> {
        self.terminal_end_among(x, goal, &self.features.barriers)
    }

    /// [`Env::terminal_end`] among the obstacles `barriers` (a task's own).
    pub fn terminal_end_among(
        &self,
        x: &[f64],
        goal: &[f64],
        barriers: &[CircularBarrier],
    ) -> Option<EpisodeEnd> {
        let a = &self.scenario.arena;
        let finite = x.iter().all(|v| v.is_finite());
        if !finite || x[0] < a.x[0] || x[0] > a.x[1] || x[1] < a.y[0] || x[1] > a.y[1] {
            Some(EpisodeEnd::OutOfArena)
        } else if barriers.iter().any(|b| b.h(x) < 0.0) {
            Some(EpisodeEnd::Collision)
        } else if ((x[0] - goal[0]).powi(2) + (x[1] - goal[1]).powi(2)).sqrt()
            <= self.scenario.episode.goal_tolerance
            && self.at_rest(x)
        {
            Some(EpisodeEnd::Goal)
        } else {
            None
        }
    }

    /// Whether `x` is slow enough to count as arrived (`episode.goal_speed`; always without one,
    /// and for the first-order car, whose state has no speed).
    fn at_rest(&self, x: &[f64]) -> bool {
        match (self.scenario.episode.goal_speed, x.len() >= 5) {
            (Some(v), true) => x[3].hypot(x[4]) <= v,
            _ => true,
        }
    }

    /// Applies the control `u` (already filtered) for one step.
    pub fn step(&mut self, u: &[f64]) -> Step {
        let mut next = vec![0.0; self.state.x.len()];
        self.stepper.step(&self.car, &self.state.x, u, &mut next);
        self.state.x = next;
        self.state.t += 1;
        let ep = &self.scenario.episode;
        let mut reward = self.features.reward(&self.state.x, &self.state.goal, None);
        let dist = self.position_error();
        let finite = self.state.x.iter().all(|v| v.is_finite());
        let end = if let Some(end) = self.terminal_end(&self.state.x, &self.state.goal) {
            Some(end)
        } else {
            self.distances.push_back(dist);
            if self.distances.len() > ep.stuck_window + 1 {
                self.distances.pop_front();
            }
            // Every episode runs to the time limit (so returns compare across methods); one that
            // made no progress over the last window then counts as stuck.
            if self.state.t >= ep.max_steps {
                let full = self.distances.len() == ep.stuck_window + 1;
                if full && self.distances[0] - dist < ep.stuck_progress {
                    if self.obstacle_clearance() <= ep.trap_distance {
                        Some(EpisodeEnd::Trapped)
                    } else {
                        Some(EpisodeEnd::Stalled)
                    }
                } else {
                    Some(EpisodeEnd::TimeLimit)
                }
            } else {
                None
            }
        };
        if matches!(end, Some(EpisodeEnd::Collision | EpisodeEnd::OutOfArena)) {
            // A bounded, Markov terminal cost: the same constant for every crash, whatever the
            // time left (which the observation does not show). A non-finite state has no reward
            // of its own; it costs one step.
            let rw = &self.scenario.reward;
            let stay = if finite { -reward } else { rw.step };
            if !finite {
                reward = -rw.step;
            }
            reward -= rw.crash_penalty;
            if rw.crash_cost == CrashCost::TimeToGo {
                // The earlier rule, kept for the ablation: as if the car stayed at the crash
                // point until the time limit. Unbounded and not Markov (the time left is not
                // observed), it swamped the critic.
                let remaining = ep.max_steps.saturating_sub(self.state.t) as f64;
                reward -= remaining * stay.max(0.0);
            }
        }
        Step {
            obs: self.observe(),
            reward,
            end,
        }
    }
}
