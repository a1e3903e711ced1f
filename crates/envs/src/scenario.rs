//! One TOML file describes one experiment completely: system, arena, obstacles, start and goal
//! distributions, reward, episode rules, class-K settings, training and evaluation.

use std::path::{Path, PathBuf};

use amcbf_dynamics::{CircularBarrier, Integrator};
use serde::{Deserialize, Serialize};

use crate::locate::{locate, Location};

/// The two cars of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SystemKind {
    /// First-order Dubins car (paper eq. 10), CBF of relative degree 1.
    FirstOrder,
    /// Second-order Dubins car (paper eq. 12), HOCBF of relative degree 2.
    SecondOrder,
}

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

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Evaluation {
    /// Number of fixed evaluation episodes.
    pub episodes: usize,
    /// Their seed (the same for every method).
    pub seed: u64,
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
}

/// One problem found in a scenario file.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioIssue {
    /// The file.
    pub file: PathBuf,
    /// Full key path, e.g. `obstacles[1].radius`.
    pub key: String,
    /// What is wrong.
    pub message: String,
    /// Line and column (1-based) where known.
    pub location: Option<Location>,
}

impl std::fmt::Display for ScenarioIssue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(l) = self.location {
            write!(f, ":{}:{}", l.line, l.column)?;
        }
        write!(f, ": {}: {}", self.key, self.message)
    }
}

/// Every problem of a refused scenario file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}", .issues.iter().map(|i| i.to_string()).collect::<Vec<_>>().join("\n"))]
pub struct ScenarioError {
    /// One entry per problem.
    pub issues: Vec<ScenarioIssue>,
}

/// Largest scenario file read (bigger input is refused before parsing).
pub const MAX_FILE_BYTES: usize = 1 << 20;

impl Scenario {
    /// Reads, parses and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let one = |key: &str, message: String| ScenarioError {
            issues: vec![ScenarioIssue {
                file: path.to_path_buf(),
                key: key.to_string(),
                message,
                location: None,
            }],
        };
        let bytes = std::fs::read(path).map_err(|e| one("(file)", e.to_string()))?;
        if bytes.len() > MAX_FILE_BYTES {
            return Err(one(
                "(file)",
                format!(
                    "{} bytes, larger than the {MAX_FILE_BYTES}-byte limit",
                    bytes.len()
                ),
            ));
        }
        let text =
            String::from_utf8(bytes).map_err(|e| one("(file)", format!("not UTF-8 text: {e}")))?;
        Self::parse(&text, path)
    }

    /// Reads a scenario file and applies overrides `key=value` (a dotted key path such as
    /// `training.critic` and a TOML value such as `"single"`, `0.01` or `[1.0]`; a bare word
    /// is taken as a string), then validates the result like the file itself. An override
    /// names a key that must exist in the schema; `key=none` unsets an optional key. Errors name
    /// the override.
    pub fn load_with_overrides(path: &Path, overrides: &[String]) -> Result<Self, ScenarioError> {
        let base = Self::load(path)?;
        if overrides.is_empty() {
            return Ok(base);
        }
        let one = |key: &str, message: String| ScenarioError {
            issues: vec![ScenarioIssue {
                file: path.to_path_buf(),
                key: key.to_string(),
                message,
                location: None,
            }],
        };
        let mut table = toml::Table::try_from(&base)
            .map_err(|e| one("(document)", format!("cannot re-encode: {e}")))?;
        for o in overrides {
            let Some((key, raw)) = o.split_once('=') else {
                return Err(one(o, "an override is key=value".into()));
            };
            let (key, raw) = (key.trim(), raw.trim());
            let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(raw.to_string()));
            let parts: Vec<&str> = key.split('.').collect();
            if parts.iter().any(|p| p.is_empty()) {
                return Err(one(key, format!("--set {o}: not a dotted key path")));
            }
            let mut at = &mut table;
            for p in &parts[..parts.len() - 1] {
                at = at
                    .entry(p.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                    .as_table_mut()
                    .ok_or_else(|| one(key, format!("--set {o}: {p} is not a table")))?;
            }
            if raw == "none" {
                // `none` unsets an optional key (e.g. `class_k.max_slope=none`).
                at.remove(parts[parts.len() - 1]);
            } else {
                at.insert(parts[parts.len() - 1].to_string(), value);
            }
        }
        let text = toml::to_string(&table)
            .map_err(|e| one("(overrides)", format!("cannot encode: {e}")))?;
        let scenario: Scenario = toml::from_str(&text).map_err(|e| {
            one(
                "(overrides)",
                format!(
                    "--set {}: {}",
                    overrides.join(" --set "),
                    e.message().lines().next().unwrap_or("invalid")
                ),
            )
        })?;
        scenario.validated(path, |key| (format!("{key} (after --set)"), None))
    }

    /// Parses and validates scenario text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| {
            let location = e.span().map(|s| Location::at_offset(text, s.start));
            let key = e.span().map_or_else(
                || "(document)".to_string(),
                |s| crate::locate::key_at(text, s.start),
            );
            let message = e
                .message()
                .lines()
                .next()
                .unwrap_or("invalid TOML")
                .to_string();
            ScenarioError {
                issues: vec![ScenarioIssue {
                    file: file.to_path_buf(),
                    key,
                    message,
                    location,
                }],
            }
        })?;
        scenario.validated(file, |key| (key.to_string(), locate(text, key)))
    }

    /// The scenario itself, or every semantic problem of it as an issue of `file`; `name` gives
    /// each problem's key as shown and its location.
    fn validated(
        self,
        file: &Path,
        name: impl Fn(&str) -> (String, Option<Location>),
    ) -> Result<Self, ScenarioError> {
        let problems = self.problems();
        if problems.is_empty() {
            return Ok(self);
        }
        let issues = problems
            .into_iter()
            .map(|(key, message)| {
                let (key, location) = name(&key);
                ScenarioIssue {
                    file: file.to_path_buf(),
                    key,
                    message,
                    location,
                }
            })
            .collect();
        Err(ScenarioError { issues })
    }

    /// Number of controls of the system.
    pub fn control_dim(&self) -> usize {
        use amcbf_dynamics::ControlAffine;
        crate::env::Car(self.system.kind).control_dim()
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

    /// Every semantic problem as `(key, message)`: first every float that is not finite (one
    /// check for every float key, whatever its section), then the ranges and relations of each
    /// section (a value already reported as not finite is not reported again).
    fn problems(&self) -> Vec<(String, String)> {
        let non_finite = self.non_finite_floats();
        let mut p = self.range_problems();
        let within = |inner: &str, key: &str| {
            inner
                .strip_prefix(key)
                .is_some_and(|rest| rest.is_empty() || rest.starts_with(['.', '[']))
        };
        p.retain(|(key, _)| !non_finite.iter().any(|(k, _)| within(k, key)));
        let mut all: Vec<(String, String)> = non_finite
            .into_iter()
            .map(|(k, v)| (k, format!("must be a finite number, got {v}")))
            .collect();
        all.append(&mut p);
        all
    }

    /// Every float of the scenario that is NaN or infinite, as `(key path, value)`, found by
    /// walking the scenario's own serialised form (so a new float field is covered without a
    /// check of its own).
    fn non_finite_floats(&self) -> Vec<(String, f64)> {
        fn walk(v: &toml::Value, path: &str, out: &mut Vec<(String, f64)>) {
            match v {
                toml::Value::Float(f) if !f.is_finite() => out.push((path.to_string(), *f)),
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        let p = if path.is_empty() {
                            k.clone()
                        } else {
                            format!("{path}.{k}")
                        };
                        walk(v, &p, out);
                    }
                }
                toml::Value::Array(a) => {
                    for (i, v) in a.iter().enumerate() {
                        walk(v, &format!("{path}[{i}]"), out);
                    }
                }
                _ => {}
            }
        }
        let mut out = Vec::new();
        if let Ok(v) = toml::Value::try_from(self) {
            walk(&v, "", &mut out);
        }
        out
    }

    /// The ranges and relations of each section, as `(key, message)`.
    fn range_problems(&self) -> Vec<(String, String)> {
        let mut p = Vec::new();
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if self.name.trim().is_empty() {
            bad("name", "must not be empty".into());
        }
        if !(positive(self.system.dt) && self.system.dt <= 1.0) {
            bad(
                "system.dt",
                format!("must be in (0, 1] seconds, got {}", self.system.dt),
            );
        }
        let limits = &self.system.limits;
        if limits.bounds.is_none() && limits.norm.is_none() {
            bad("system.limits", "needs a box, a norm bound, or both".into());
        }
        if let Some(b) = &limits.bounds {
            if b.lower.len() != 3 || b.upper.len() != 3 {
                bad(
                    "system.limits.box",
                    format!(
                        "needs 3 lower and 3 upper bounds, got {} and {}",
                        b.lower.len(),
                        b.upper.len()
                    ),
                );
            } else {
                for i in 0..3 {
                    if !(b.lower[i].is_finite()
                        && b.upper[i].is_finite()
                        && b.lower[i] < 0.0
                        && b.upper[i] > 0.0)
                    {
                        bad(
                            "system.limits.box",
                            format!(
                                "control {i}: need finite lower < 0 < upper, got [{}, {}]",
                                b.lower[i], b.upper[i]
                            ),
                        );
                    }
                }
            }
        }
        if let Some(n) = limits.norm {
            if !positive(n) {
                bad(
                    "system.limits.norm",
                    format!("must be positive and finite, got {n}"),
                );
            }
        }
        let a = &self.arena;
        if !(a.x.iter().chain(&a.y).all(|v| v.is_finite()) && a.x[0] < a.x[1] && a.y[0] < a.y[1]) {
            bad("arena", format!("needs finite x = [min, max], y = [min, max] with min < max, got x {:?}, y {:?}", a.x, a.y));
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            if !o.center.iter().all(|v| v.is_finite()) {
                bad(
                    &format!("obstacles[{i}].center"),
                    format!("must be finite, got {:?}", o.center),
                );
            }
            if !positive(o.radius) {
                bad(
                    &format!("obstacles[{i}].radius"),
                    format!("must be positive and finite, got {}", o.radius),
                );
            }
        }
        for (name, r) in [("start", &self.start), ("goal", &self.goal)] {
            let ok =
                r.x.iter()
                    .chain(&r.y)
                    .chain([&r.theta])
                    .all(|v| v.is_finite())
                    && r.x[0] <= r.x[1]
                    && r.y[0] <= r.y[1];
            if !ok {
                bad(name, format!("needs finite x = [low, high], y = [low, high] with low <= high, got x {:?}, y {:?}", r.x, r.y));
                continue;
            }
            let corners_in = [r.x[0], r.x[1]].iter().all(|&x| x > a.x[0] && x < a.x[1])
                && [r.y[0], r.y[1]].iter().all(|&y| y > a.y[0] && y < a.y[1]);
            if !corners_in {
                bad(
                    name,
                    format!("region x {:?}, y {:?} is not inside the arena", r.x, r.y),
                );
            }
            // The region clears every obstacle: the closest point of the rectangle to each centre.
            for (k, o) in self.obstacles.iter().enumerate() {
                let cx = o.center[0].clamp(r.x[0], r.x[1]);
                let cy = o.center[1].clamp(r.y[0], r.y[1]);
                let d = ((cx - o.center[0]).powi(2) + (cy - o.center[1]).powi(2)).sqrt();
                if d <= o.radius {
                    bad(
                        name,
                        format!("region x {:?}, y {:?} overlaps obstacles[{k}]", r.x, r.y),
                    );
                }
            }
        }
        let rw = &self.reward;
        for (key, v) in [
            ("reward.distance", rw.distance),
            ("reward.velocity", rw.velocity),
            ("reward.step", rw.step),
            ("reward.crash_penalty", rw.crash_penalty),
        ] {
            if !nonneg(v) {
                bad(key, format!("must be non-negative and finite, got {v}"));
            }
        }
        if !(nonneg(self.filter.margin) && self.filter.margin < 1.0) {
            bad(
                "filter.margin",
                format!("must be in [0, 1), got {}", self.filter.margin),
            );
        }
        if let Some(g) = &self.filter.wall_gains {
            if g.len() != self.class_k.linear_gains.len() || !g.iter().all(|v| positive(*v)) {
                bad(
                    "filter.wall_gains",
                    format!(
                        "needs {} positive gain(s), like class_k.linear_gains, got {g:?}",
                        self.class_k.linear_gains.len()
                    ),
                );
            }
        }
        if let Some(l) = self.observation.length_scale {
            if !positive(l) {
                bad(
                    "observation.length_scale",
                    format!("must be positive and finite, got {l}"),
                );
            }
        }
        let a = &self.arena;
        let room = 0.5 * (a.x[1] - a.x[0]).min(a.y[1] - a.y[0]);
        if !(nonneg(self.filter.wall_inset) && self.filter.wall_inset < room) {
            bad(
                "filter.wall_inset",
                format!(
                    "must be in [0, {room}) (half the arena's smaller side), got {}",
                    self.filter.wall_inset
                ),
            );
        }
        let e = &self.episode;
        if e.max_steps == 0 || e.max_steps > 100_000 {
            bad(
                "episode.max_steps",
                format!("must be in 1..=100000, got {}", e.max_steps),
            );
        }
        if !positive(e.goal_tolerance) {
            bad(
                "episode.goal_tolerance",
                format!("must be positive, got {}", e.goal_tolerance),
            );
        }
        if e.stuck_window == 0 {
            bad("episode.stuck_window", "must be positive".into());
        }
        if !nonneg(e.trap_distance) {
            bad(
                "episode.trap_distance",
                format!("must be non-negative and finite, got {}", e.trap_distance),
            );
        }
        if !nonneg(e.stuck_progress) {
            bad(
                "episode.stuck_progress",
                format!("must be non-negative, got {}", e.stuck_progress),
            );
        }
        let ck = &self.class_k;
        let gains = match self.system.kind {
            SystemKind::FirstOrder => 1,
            SystemKind::SecondOrder => 2,
        };
        if ck.linear_gains.len() != gains {
            bad(
                "class_k.linear_gains",
                format!(
                    "needs {gains} gain(s) for this system, got {}",
                    ck.linear_gains.len()
                ),
            );
        }
        if let Some(g) = ck.linear_gains.iter().find(|g| !positive(**g)) {
            bad(
                "class_k.linear_gains",
                format!("gains must be positive, got {g}"),
            );
        }
        if ck.hidden.is_empty() || ck.hidden.iter().any(|&h| h == 0 || h > 1024) {
            bad(
                "class_k.hidden",
                format!("needs sizes in 1..=1024, got {:?}", ck.hidden),
            );
        }
        if !positive(ck.eps) {
            bad("class_k.eps", format!("must be positive, got {}", ck.eps));
        }
        if let Some(l) = ck.max_slope {
            let top = ck.linear_gains.iter().copied().fold(ck.eps, f64::max);
            if !(l.is_finite() && l > top) {
                bad(
                    "class_k.max_slope",
                    format!("must be finite and above eps and every linear gain ({top}), got {l}"),
                );
            }
        }
        let t = &self.training;
        if t.batch_size == 0 || t.batch_size > 4096 {
            bad(
                "training.batch_size",
                format!("must be in 1..=4096, got {}", t.batch_size),
            );
        }
        if t.buffer_capacity < t.batch_size {
            bad(
                "training.buffer_capacity",
                format!("must be at least the batch size, got {}", t.buffer_capacity),
            );
        }
        if !(t.gamma.is_finite() && t.gamma > 0.0 && t.gamma <= 1.0) {
            bad(
                "training.gamma",
                format!("must be in (0, 1], got {}", t.gamma),
            );
        }
        if !(t.tau.is_finite() && t.tau > 0.0 && t.tau <= 1.0) {
            bad("training.tau", format!("must be in (0, 1], got {}", t.tau));
        }
        for (key, v) in [
            ("training.actor_lr", t.actor_lr),
            ("training.critic_lr", t.critic_lr),
            ("training.class_k_lr", t.class_k_lr),
            ("training.grad_clip", t.grad_clip),
        ] {
            if !positive(v) {
                bad(key, format!("must be positive and finite, got {v}"));
            }
        }
        if t.horizon > 50 {
            bad(
                "training.horizon",
                format!("must be at most 50, got {}", t.horizon),
            );
        }
        if t.hidden.is_empty() || t.hidden.iter().any(|&h| h == 0 || h > 4096) {
            bad(
                "training.hidden",
                format!("needs sizes in 1..=4096, got {:?}", t.hidden),
            );
        }
        if t.update_every == 0 {
            bad("training.update_every", "must be positive".into());
        }
        if !positive(t.reward_scale) {
            bad(
                "training.reward_scale",
                format!("must be positive and finite, got {}", t.reward_scale),
            );
        }
        for (key, v) in [
            ("training.target_noise", t.target_noise),
            ("training.target_noise_clip", t.target_noise_clip),
            ("training.safety_weight", t.safety_weight),
        ] {
            if !nonneg(v) {
                bad(key, format!("must be non-negative and finite, got {v}"));
            }
        }
        if t.policy_delay == 0 || t.policy_delay > 100 {
            bad(
                "training.policy_delay",
                format!("must be in 1..=100, got {}", t.policy_delay),
            );
        }
        match t.noise {
            Noise::Ou { sigma, theta } => {
                if !nonneg(sigma) {
                    bad(
                        "training.noise.sigma",
                        format!("must be non-negative, got {sigma}"),
                    );
                }
                if !nonneg(theta) {
                    bad(
                        "training.noise.theta",
                        format!("must be non-negative, got {theta}"),
                    );
                }
            }
            Noise::Gaussian { sigma } => {
                if !nonneg(sigma) {
                    bad(
                        "training.noise.sigma",
                        format!("must be non-negative, got {sigma}"),
                    );
                }
            }
        }
        if self.evaluation.episodes == 0 || self.evaluation.episodes > 100_000 {
            bad(
                "evaluation.episodes",
                format!("must be in 1..=100000, got {}", self.evaluation.episodes),
            );
        }
        let n = &self.nominal;
        for (key, v) in [
            ("nominal.kp", n.kp),
            ("nominal.kd", n.kd),
            ("nominal.k_theta", n.k_theta),
        ] {
            if !nonneg(v) {
                bad(key, format!("must be non-negative and finite, got {v}"));
            }
        }
        // The HOCBF starting condition at rest: psi_1 = hdot + alpha_1(h) = alpha_1 h >= 0 needs
        // h >= 0 at every start, which the region check above already guarantees; and with
        // linear gains psi_1 >= 0 at rest holds exactly then.
        p
    }
}
