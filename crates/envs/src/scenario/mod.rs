//! One TOML file describes one experiment completely: system, arena, obstacles, start and goal
//! distributions, reward, episode rules, class-K settings, training and evaluation.

use amcbf_dynamics::{CircularBarrier, Integrator};
use serde::{Deserialize, Serialize};

use crate::car::Car;
pub use crate::car::SystemKind;

/// Input limits: a box, a norm ball, or both.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Box `lower <= u <= upper`.
    #[serde(default, rename = "box")]
    pub bounds: Option<BoxLimits>,
    /// `||u||_2 <= norm`.
    #[serde(default)]
    pub norm: Option<f64>,
}

/// A box of input limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxLimits {
    /// Lower bounds (one per control).
    pub lower: Vec<f64>,
    /// Upper bounds.
    pub upper: Vec<f64>,
}

/// The controlled system.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct System {
    /// Which car.
    pub kind: SystemKind,
    /// Step length in seconds.
    pub dt: f64,
    /// Integration rule.
    #[serde(default)]
    pub integrator: Integrator,
    /// Input limits.
    pub limits: Limits,
}

/// The rectangle the car must stay in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// `[x_min, x_max]`.
    pub x: [f64; 2],
    /// `[y_min, y_max]`.
    pub y: [f64; 2],
}

/// A circular obstacle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre.
    pub center: [f64; 2],
    /// Radius.
    pub radius: f64,
}

/// A uniform distribution over a rectangle and a fixed heading (paper Table I: `-1.5 + U[0, 1)`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    /// `[low, high)` of `x`.
    pub x: [f64; 2],
    /// `[low, high)` of `y`.
    pub y: [f64; 2],
    /// Heading.
    pub theta: f64,
}

/// Reward `-d ||x - x_f||^2 - b ||v - v_f||^2 - s` (paper eqs. 11, 13).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reward {
    /// `d`, weight of the squared distance (position and wrapped heading) to the goal.
    pub distance: f64,
    /// `b`, weight of the squared velocity error (second-order car; goal velocity zero).
    #[serde(default)]
    pub velocity: f64,
    /// `s`, the per-step penalty.
    pub step: f64,
    /// The one-time cost of a collision or of leaving the arena (a terminal transition).
    pub crash_penalty: f64,
    /// How a crash is charged: `constant` (the default: `crash_penalty`, bounded and Markov) or
    /// `time_to_go` (the earlier rule, for the ablation: `crash_penalty` plus the cost of staying
    /// at the crash point until the time limit).
    #[serde(default)]
    pub crash_cost: CrashCost,
}

/// How a crash is charged; see [`Reward::crash_cost`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrashCost {
    /// `crash_penalty` alone.
    #[default]
    Constant,
    /// `crash_penalty` plus the remaining steps times the crash point's step cost.
    TimeToGo,
}

/// How an episode ends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episode {
    /// Time limit in steps (truncation).
    pub max_steps: usize,
    /// The goal is reached when the position is this close to it (terminal).
    pub goal_tolerance: f64,
    /// Stuck: an episode that reaches the time limit counts as stuck when over its last
    /// `stuck_window` steps the distance to the goal fell by less than `stuck_progress`.
    pub stuck_window: usize,
    /// See `stuck_window`.
    pub stuck_progress: f64,
    /// A stuck episode counts as trapped when it ends within this distance of an obstacle
    /// boundary, else as stalled.
    #[serde(default = "trap_distance")]
    pub trap_distance: f64,
    /// The second-order car reaches the goal only at rest: its speed `|pdot|` at most this
    /// (none: at any speed). Refused for the first-order car, which has no speed state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_speed: Option<f64>,
}

fn trap_distance() -> f64 {
    0.1
}

/// Class-K settings: the baseline's linear gains and the network's shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassKSettings {
    /// Linear gains: one (`kappa`) for the first-order car, two (`alpha_1`, `alpha_2`) for the
    /// HOCBF of the second-order car.
    pub linear_gains: Vec<f64>,
    /// Hidden sizes of each class-K network (paper Table II: (7, 7)).
    pub hidden: Vec<usize>,
    /// `eps` of `kappa(z) = m(z) - m(0) + eps z`.
    pub eps: f64,
    /// Slope bound `kappa' <= max_slope` built into each network (ours, not the paper's): the
    /// continuous-time condition keeps the sampled system safe only while roughly
    /// `kappa'(0) dt < 1`. Absent: unbounded (the paper's network).
    #[serde(default)]
    pub max_slope: Option<f64>,
    /// Initialisation: `gain` (the default: rescaled so that `kappa'(0)` equals the linear gain
    /// of the same function) or `random` (the network as drawn, for the ablation).
    #[serde(default)]
    pub init: ClassKInit,
    /// The gains of the `linear-tuned` baseline (one per class-K function, as `linear_gains`):
    /// picked on the tuning split by `cargo xtask tune`, which records them in
    /// `linear-tuned.toml` at the project root; the xtask sets them from there. The arena walls keep
    /// `linear_gains`, as for `linear-max` and AM-CBF, whose functions are the obstacles' only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuned_gains: Option<Vec<f64>>,
    /// The learned functions' form: `monotone` (the default: class-K networks, their slope
    /// bounded by `max_slope`) or `discrete` (the discrete-time CBF condition
    /// `h(x_{k+1}) >= (1 - gamma(h)) h(x_k)` to first order, `kappa(h) = gamma(h) h / dt` with
    /// `gamma` in `(0, 1)`: the limit `1 / dt` is the condition's definition and `max_slope`
    /// does not apply). `discrete` needs the first-order car.
    #[serde(default, skip_serializing_if = "ClassKForm::is_monotone")]
    pub form: ClassKForm,
}

/// The form of the learned functions; see [`ClassKSettings::form`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassKForm {
    /// [`amcbf_nets::ClassKNet`]: increasing by construction, slope-bounded by `max_slope`.
    #[default]
    Monotone,
    /// [`amcbf_nets::DiscreteClassK`]: `gamma(h) h / dt`, `gamma` in `(0, 1)`.
    Discrete,
}

impl ClassKForm {
    /// Whether this is the default form (left out of a serialised scenario, so that scenarios
    /// without the setting keep their fingerprints).
    pub fn is_monotone(&self) -> bool {
        *self == ClassKForm::Monotone
    }
}

/// How the class-K networks start; see [`ClassKSettings::init`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassKInit {
    /// `kappa'(0)` equals the linear gain.
    #[default]
    Gain,
    /// As drawn.
    Random,
}

/// The frame of the observation (see [`crate::Features`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// Offsets rotated into the car's frame, scaled, no constant inputs (the default).
    #[default]
    Body,
    /// World-frame offsets, unscaled (the earlier observation, for the ablation).
    World,
    /// The car's own view, the same for congruent tasks: the body frame without the absolute
    /// heading and the arena-centred position, and the arena's walls as a ring of range
    /// readings in the car's frame instead.
    Egocentric,
}

/// Safety-filter settings (ours; the paper's filter has no margin).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterSettings {
    /// The filter enforces `h - margin >= 0` (obstacles inflated to radius
    /// `sqrt(r^2 + margin)`): the continuous-time condition then absorbs the `O(dt^2)` error of
    /// the sampled system (a car sliding along a boundary while it turns dips below a
    /// tangent-held `h = 0` by up to ~2e-3 at dt = 0.1), so it does not cross the true `h = 0`.
    #[serde(default)]
    pub margin: f64,
    /// The arena's sides as extra CBF rows with the linear gains (ours): leaving the arena then
    /// stops being a way out of a trap. `false`: no wall rows (for the ablation).
    #[serde(default)]
    pub arena_walls: bool,
    /// The wall rows sit this far inside the arena (absorbing the sampled system's error, as
    /// `margin` does for the obstacles).
    #[serde(default)]
    pub wall_inset: f64,
    /// The wall rows' linear gains (one per class-K function of the system; default: the
    /// scenario's `class_k.linear_gains`).
    #[serde(default)]
    pub wall_gains: Option<Vec<f64>>,
}

/// Observation settings.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observation {
    /// The frame.
    #[serde(default)]
    pub frame: Frame,
    /// Length scale `L` of the body-frame offsets (default: half the arena's larger side).
    #[serde(default)]
    pub length_scale: Option<f64>,
}

/// A family of tasks around the scenario's own (the optional `[tasks]` section): with it
/// enabled, every reset draws a task. Drawn in this order from the episode's generator, after
/// the start and goal positions of the scenario's regions: the whole task's turn about the
/// arena's centre and its shift, then each obstacle's centre shift and radius factor, then the
/// start and goal heading offsets. The turn and shift move the obstacles (after their own
/// jitter), the start and goal and their headings alike; the arena stays, and the walls are
/// rows of the filter and, in the egocentric observation, its range readings. A draw whose
/// start or goal is not clear of every obstacle and wall by `clearance` is drawn again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tasks {
    /// Whether resets draw from the family (`false`: the scenario's own task, the paper's).
    #[serde(default = "enabled")]
    pub enabled: bool,
    /// `[low, high]` of the whole task's turn about the arena's centre, in degrees.
    #[serde(default)]
    pub rotation_degrees: [f64; 2],
    /// `[[low, high], [low, high]]` of the whole task's shift in `x` and `y`.
    #[serde(default)]
    pub translation: [[f64; 2]; 2],
    /// Each obstacle's centre moves by up to this in `x` and in `y` (uniform), before the turn.
    #[serde(default)]
    pub obstacle_shift: f64,
    /// `[low, high]` of the factor on each obstacle's radius.
    #[serde(default = "unit_range")]
    pub obstacle_scale: [f64; 2],
    /// `[low, high]` of the offset of the start heading (after the turn), in degrees.
    #[serde(default)]
    pub start_heading_degrees: [f64; 2],
    /// `[low, high]` of the offset of the goal heading (after the turn), in degrees.
    #[serde(default)]
    pub goal_heading_degrees: [f64; 2],
    /// How far a drawn start and goal must be from every obstacle's boundary (with the filter's
    /// margin) and inside the filter's walls.
    #[serde(default = "clearance")]
    pub clearance: f64,
}

impl Tasks {
    /// Whether every draw is the scenario's own task: no turn, shift, jitter or heading offset
    /// (such a family, e.g. one that `--set tasks.enabled=true` makes on a file without
    /// `[tasks]`, leaves the resets exactly as without it).
    pub fn moves_nothing(&self) -> bool {
        let point = |r: [f64; 2]| r[0] == 0.0 && r[1] == 0.0;
        point(self.rotation_degrees)
            && point(self.translation[0])
            && point(self.translation[1])
            && self.obstacle_shift == 0.0
            && self.obstacle_scale == [1.0, 1.0]
            && point(self.start_heading_degrees)
            && point(self.goal_heading_degrees)
    }

    /// Whether resets draw from the family: enabled, and it moves something.
    pub fn draws(&self) -> bool {
        self.enabled && !self.moves_nothing()
    }
}

fn enabled() -> bool {
    true
}

fn unit_range() -> [f64; 2] {
    [1.0, 1.0]
}

fn clearance() -> f64 {
    0.1
}

/// Exploration noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind", deny_unknown_fields)]
pub enum Noise {
    /// Ornstein-Uhlenbeck `dx = theta (0 - x) dt + sigma dW`, reset every episode.
    Ou {
        /// Standard deviation scale.
        sigma: f64,
        /// Mean reversion rate.
        theta: f64,
    },
    /// Independent Gaussian noise.
    Gaussian {
        /// Standard deviation, as a fraction of each control's half-range (the box's half-width,
        /// or the norm bound's radius): `0.1` is the usual `N(0, 0.1 max_action)`.
        sigma: f64,
    },
}

/// The critic of the learner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticKind {
    /// Twin critics with clipped double-Q targets (TD3, Fujimoto et al. 2018), the default.
    #[default]
    Twin,
    /// One critic (DDPG, as in the paper).
    Single,
}

/// Training hyper-parameters (paper Table II by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Training {
    /// Training episodes.
    pub episodes: usize,
    /// Environment steps with random actions before learning starts.
    pub warmup_steps: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Replay buffer capacity.
    pub buffer_capacity: usize,
    /// Discount `gamma`.
    pub gamma: f64,
    /// Target update rate `tau` in `theta' <- tau theta + (1 - tau) theta'`.
    pub tau: f64,
    /// Actor learning rate `alpha`.
    pub actor_lr: f64,
    /// Critic learning rate `beta`.
    pub critic_lr: f64,
    /// Class-K learning rate.
    pub class_k_lr: f64,
    /// Horizon `H` of the multi-step objective (`amcbf`); `amcbf-h0` uses 0.
    pub horizon: usize,
    /// Hidden sizes of actor and critic.
    pub hidden: Vec<usize>,
    /// Gradient updates every `update_every` environment steps.
    pub update_every: usize,
    /// Global gradient-norm clip of every update.
    pub grad_clip: f64,
    /// Exploration noise.
    pub noise: Noise,
    /// Rewards are multiplied by this factor inside the learner (critic targets and `J_H`), which
    /// leaves the optimal policy unchanged and keeps the critic's values near unit scale.
    #[serde(default = "one")]
    pub reward_scale: f64,
    /// Checkpoint every this many episodes (0: only at the end).
    #[serde(default)]
    pub checkpoint_every: usize,
    /// `twin` (clipped double-Q, the default) or `single` (the paper's DDPG critic).
    #[serde(default)]
    pub critic: CriticKind,
    /// Target policy smoothing: std of the Gaussian noise on the target action, as a fraction of
    /// each control's half-range (TD3: 0.2; 0 disables).
    #[serde(default = "target_noise")]
    pub target_noise: f64,
    /// The clip of that noise, same units (TD3: 0.5).
    #[serde(default = "target_noise_clip")]
    pub target_noise_clip: f64,
    /// Actor, class-K and target updates every this many critic updates (TD3: 2; 1 is DDPG).
    #[serde(default = "policy_delay")]
    pub policy_delay: usize,
    /// The `J_H` rollout stops at what ends an episode (goal, collision, arena exit): the
    /// rewards after it and the critic tail are masked, and a crash costs the scenario's
    /// `crash_penalty`. `false`: the paper's unmasked rollout (for the ablation).
    #[serde(default = "yes")]
    pub rollout_masks: bool,
    /// Weight (raw reward per unit of barrier violation) of the differentiable safety term
    /// `-w sum_i max(0, -h_i)` on every state of the `J_H` rollout. 0 disables.
    #[serde(default)]
    pub safety_weight: f64,
    /// Evaluate the deterministic policy every this many training episodes, for the learning
    /// curve (0: only at the end).
    #[serde(default)]
    pub eval_every: usize,
    /// The precision of the learner's networks: `f64` (the default) or `f32` (on a minibatch,
    /// the actor's and the critics' values, gradients and Adam moments in `f32`, each network one
    /// `f32` node from its input to its output; the class-K functions, the filter and the
    /// dynamics stay `f64`, and other wide products round their factors to `f32`). Acting and
    /// evaluation multiply in `f64` either way.
    #[serde(default, skip_serializing_if = "Products::is_f64")]
    pub products: Products,
}

/// The precision of the learner's matrix products; see [`Training::products`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Products {
    /// `f64`.
    #[default]
    F64,
    /// The networks in `f32` on a minibatch (see [`Training::products`]).
    F32,
}

impl Products {
    /// Whether this is the default (left out of a serialised scenario, so that scenarios without
    /// the setting keep their fingerprints).
    pub fn is_f64(&self) -> bool {
        *self == Products::F64
    }

    /// The same precision as the tape takes it.
    pub fn on_tape(self) -> amcbf_tape::Products {
        match self {
            Products::F64 => amcbf_tape::Products::F64,
            Products::F32 => amcbf_tape::Products::F32,
        }
    }
}

fn one() -> f64 {
    1.0
}
fn yes() -> bool {
    true
}
fn target_noise() -> f64 {
    0.2
}
fn target_noise_clip() -> f64 {
    0.5
}
fn policy_delay() -> usize {
    2
}

/// Evaluation settings: the fixed episodes every method is evaluated on (reset seeds
/// `seed + k`), and a disjoint set for tuning (`tuning_seed + k`), so that hyper-parameters are
/// never chosen on the episodes that are reported.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// Number of fixed evaluation episodes.
    pub episodes: usize,
    /// The seed of the reported episodes (the same for every method).
    pub seed: u64,
    /// The seed of the tuning episodes; its range `tuning_seed..tuning_seed + episodes` must not
    /// meet the reported one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuning_seed: Option<u64>,
    /// Which episodes this run is evaluated on: `report` (the default) or `tuning`
    /// (`cargo xtask reproduce --tuning`).
    #[serde(default, skip_serializing_if = "EvalSplit::is_report")]
    pub split: EvalSplit,
    /// Evaluation episodes at the learning curve's earlier checkpoints: the first
    /// `curve_episodes` of the run's episodes at every checkpoint but the last `curve_full`,
    /// which (like the final evaluation) run them all. Unset (or more than `episodes`): all of
    /// them at every checkpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curve_episodes: Option<usize>,
    /// How many of the learning curve's last checkpoints evaluate every episode; set with
    /// `curve_episodes` (and only with it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curve_full: Option<usize>,
    /// Training seeds a study runs this experiment at (`cargo xtask seeds` picks it by a power
    /// rule on the tuning split); unset, the study's default. A property of the study, not of
    /// a run: it is not serialized, so a run's settings (and its fingerprint) do not carry it.
    #[serde(default, skip_serializing)]
    pub seeds: Option<u64>,
}

/// Which of a scenario's evaluation episodes a run uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalSplit {
    /// The reported episodes (`evaluation.seed`).
    #[default]
    Report,
    /// The tuning episodes (`evaluation.tuning_seed`).
    Tuning,
}

impl EvalSplit {
    fn is_report(&self) -> bool {
        *self == EvalSplit::Report
    }
}

impl Evaluation {
    /// The evaluation episodes behind the learning curve's checkpoint at training episode
    /// `episode` of a run trained to `end` with a checkpoint every `every` episodes: all of them
    /// within the last `curve_full` checkpoints (or without `curve_episodes`), else the first
    /// `curve_episodes`.
    pub fn curve_episodes_at(&self, episode: usize, end: usize, every: usize) -> usize {
        match (self.curve_episodes, self.curve_full) {
            (Some(few), Some(full)) if episode + full * every <= end => few.min(self.episodes),
            _ => self.episodes,
        }
    }

    /// The reset seed of evaluation episode `k` of this run's split.
    pub fn episode_seed(&self, k: u64) -> u64 {
        match (self.split, self.tuning_seed) {
            (EvalSplit::Tuning, Some(t)) => t + k,
            // Validation refuses the tuning split without a tuning seed.
            _ => self.seed + k,
        }
    }
}

/// Gains of the nominal goal-seeking controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Nominal {
    /// Proportional gain on the position error.
    pub kp: f64,
    /// Derivative gain on the velocity (second-order car).
    #[serde(default)]
    pub kd: f64,
    /// Proportional gain on the heading error.
    pub k_theta: f64,
}

/// One experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name (the experiment's id).
    pub name: String,
    /// The system.
    pub system: System,
    /// The arena.
    pub arena: Arena,
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Start distribution.
    pub start: Region,
    /// Goal distribution.
    pub goal: Region,
    /// Reward.
    pub reward: Reward,
    /// Episode rules.
    pub episode: Episode,
    /// Observation settings.
    #[serde(default)]
    pub observation: Observation,
    /// Safety-filter settings.
    #[serde(default)]
    pub filter: FilterSettings,
    /// Class-K settings.
    pub class_k: ClassKSettings,
    /// Training hyper-parameters.
    pub training: Training,
    /// Evaluation.
    pub evaluation: Evaluation,
    /// Nominal controller gains.
    pub nominal: Nominal,
    /// A family of tasks to draw one from at every reset (none: the scenario is one task).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tasks: Option<Tasks>,
}

mod load;
mod validate;

pub use load::{ScenarioError, ScenarioIssue, MAX_FILE_BYTES};

impl Scenario {
    /// Number of controls of the system.
    pub fn control_dim(&self) -> usize {
        use amcbf_dynamics::ControlAffine;
        Car(self.system.kind).control_dim()
    }

    /// The obstacles as barriers.
    pub fn barriers(&self) -> Vec<CircularBarrier> {
        self.obstacles
            .iter()
            .map(|o| CircularBarrier {
                center: o.center,
                radius: o.radius,
            })
            .collect()
    }
}
