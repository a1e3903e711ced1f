//! Validation: every float finite (one walk over the serialised scenario), then the ranges and
//! relations of each section.

use super::{ClassKForm, ClassKInit, EvalSplit, Noise, Scenario, SystemKind};

/// The most transitions a replay buffer may hold (`training.buffer_capacity`): about 3 GB at
/// the scenarios' sizes; a larger number is more likely a typo than a plan.
pub const MAX_BUFFER_CAPACITY: usize = 10_000_000;

/// The most training episodes a run may ask for (`training.episodes`).
pub const MAX_TRAINING_EPISODES: usize = 10_000_000;

/// The most weights of one hidden stack (`training.hidden`: the sum of the products of
/// neighbouring sizes). Each network is kept six times (itself, its target, two Adam moments,
/// gradients, a checkpoint copy), so this bounds a run's networks to a few GB.
pub const MAX_HIDDEN_WEIGHTS: usize = 16 * 1024 * 1024;

/// The most activations one update records (`training.batch_size` x the sum of
/// `training.hidden` x the `training.horizon + 1` steps of `J_H`): 2 GiB in `f64`.
pub const MAX_UPDATE_ACTIVATIONS: usize = 256 * 1024 * 1024;

/// The most training seeds a scenario may ask a study for (`evaluation.seeds`).
pub const MAX_STUDY_SEEDS: u64 = 1000;

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn nonneg(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

impl Scenario {
    /// Every semantic problem as `(key, message)`: first every float that is not finite (one
    /// check for every float key, whatever its section), then the ranges and relations of each
    /// section (a value already reported as not finite is not reported again).
    pub(super) fn problems(&self) -> Vec<(String, String)> {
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
        self.check_system(&mut p);
        self.check_arena_and_obstacles(&mut p);
        self.check_start_and_goal(&mut p);
        self.check_reward(&mut p);
        self.check_filter_and_observation(&mut p);
        self.check_episode(&mut p);
        self.check_class_k(&mut p);
        self.check_training(&mut p);
        self.check_evaluation(&mut p);
        self.check_nominal(&mut p);
        self.check_tasks(&mut p);
        p
    }

    /// Ranges of the `[tasks]` family, and that it keeps enough of its draws.
    fn check_tasks(&self, p: &mut Vec<(String, String)>) {
        let Some(t) = &self.tasks else { return };
        let mut bad = |key: &str, msg: String| p.push((format!("tasks.{key}"), msg));
        let ordered = |r: &[f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] <= r[1];
        for (key, r, limit) in [
            ("rotation_degrees", &t.rotation_degrees, 360.0),
            ("start_heading_degrees", &t.start_heading_degrees, 360.0),
            ("goal_heading_degrees", &t.goal_heading_degrees, 360.0),
        ] {
            if !(ordered(r) && r[0] >= -limit && r[1] <= limit) {
                bad(
                    key,
                    format!("needs [low, high] with -{limit} <= low <= high <= {limit}, got {r:?}"),
                );
            }
        }
        for (axis, r) in ["x", "y"].iter().zip(&t.translation) {
            if !ordered(r) {
                bad(
                    "translation",
                    format!("{axis}: needs [low, high] with low <= high, got {r:?}"),
                );
            }
        }
        if !nonneg(t.obstacle_shift) {
            bad(
                "obstacle_shift",
                format!("must be non-negative and finite, got {}", t.obstacle_shift),
            );
        }
        if !(ordered(&t.obstacle_scale) && t.obstacle_scale[0] > 0.0) {
            bad(
                "obstacle_scale",
                format!(
                    "needs [low, high] with 0 < low <= high, got {:?}",
                    t.obstacle_scale
                ),
            );
        }
        if !nonneg(t.clearance) {
            bad(
                "clearance",
                format!("must be non-negative and finite, got {}", t.clearance),
            );
        }
        // The draws are only meaningful in an otherwise valid scenario.
        if p.is_empty() {
            let share = self.accepted_share();
            if share < crate::task::MIN_ACCEPTED {
                p.push((
                    "tasks".to_string(),
                    format!(
                        "keeps {:.0} % of its draws (start and goal clear of the obstacles and \
                         walls by tasks.clearance); needs at least {:.0} %: narrow the ranges",
                        100.0 * share,
                        100.0 * crate::task::MIN_ACCEPTED
                    ),
                ));
            }
        }
    }

    /// Ranges and relations of the system section.
    fn check_system(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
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
    }

    /// Ranges and relations of the arena and obstacles sections.
    fn check_arena_and_obstacles(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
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
    }

    /// Ranges and relations of the start and goal sections.
    fn check_start_and_goal(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        let a = &self.arena;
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
    }

    /// Ranges and relations of the reward section.
    fn check_reward(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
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
    }

    /// Ranges and relations of the filter and observation sections.
    fn check_filter_and_observation(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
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
    }

    /// Ranges and relations of the episode section.
    fn check_episode(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        let e = &self.episode;
        if e.max_steps == 0 || e.max_steps > 100_000 {
            bad(
                "episode.max_steps",
                format!("must be in 1..=100000, got {}", e.max_steps),
            );
        }
        match (e.goal_speed, self.system.kind) {
            (Some(v), _) if !positive(v) => bad(
                "episode.goal_speed",
                format!("must be positive and finite, got {v}"),
            ),
            (Some(_), SystemKind::FirstOrder) => bad(
                "episode.goal_speed",
                "applies to the second-order car only (the first-order car has no speed state)"
                    .to_string(),
            ),
            _ => {}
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
    }

    /// Ranges and relations of the class k section.
    fn check_class_k(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        let ck = &self.class_k;
        let gains = self.class_k_count();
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
        if let Some(tuned) = &ck.tuned_gains {
            if tuned.len() != gains {
                bad(
                    "class_k.tuned_gains",
                    format!("needs {gains} gain(s) for this system, got {}", tuned.len()),
                );
            }
            if let Some(g) = tuned.iter().find(|g| !positive(**g)) {
                bad(
                    "class_k.tuned_gains",
                    format!("gains must be positive, got {g}"),
                );
            }
        }
        if ck.form == ClassKForm::Discrete {
            if self.system.kind != SystemKind::FirstOrder {
                bad(
                    "class_k.form",
                    "`discrete` needs the first-order car (a HOCBF's functions must be class-K; \
                     the discrete form need not increase)"
                        .to_string(),
                );
            }
            let dt = self.system.dt;
            if ck.init == ClassKInit::Gain {
                if let Some(g) = ck.linear_gains.iter().find(|g| **g * dt >= 1.0) {
                    bad(
                        "class_k.linear_gains",
                        format!(
                            "with class_k.form = \"discrete\" each gain times system.dt must be \
                             below 1 (the limit 1/dt = {}), got {g}",
                            1.0 / dt
                        ),
                    );
                }
            }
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
    }

    /// Ranges and relations of the training section.
    fn check_training(&self, p: &mut Vec<(String, String)>) {
        self.check_optimiser(p);
        self.check_sizes(p);
        self.check_exploration(p);
    }

    /// The batch, the buffer, the discount, the target rate and the learning rates.
    fn check_optimiser(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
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
        } else if t.buffer_capacity > MAX_BUFFER_CAPACITY {
            bad(
                "training.buffer_capacity",
                format!(
                    "must be at most {MAX_BUFFER_CAPACITY} transitions (a few GB of memory), got {}",
                    t.buffer_capacity
                ),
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
    }

    /// The horizon, the networks and what one update holds in memory, the episodes.
    fn check_sizes(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        let t = &self.training;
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
        let weights: usize = t
            .hidden
            .windows(2)
            .map(|w| w[0].saturating_mul(w[1]))
            .fold(0, usize::saturating_add);
        if t.hidden.len() > 16 || weights > MAX_HIDDEN_WEIGHTS {
            bad(
                "training.hidden",
                format!(
                    "{:?} is {} layers of {weights} weights between them; at most 16 layers and {MAX_HIDDEN_WEIGHTS} weights (memory)",
                    t.hidden,
                    t.hidden.len()
                ),
            );
        }
        let activations = t
            .batch_size
            .saturating_mul(t.hidden.iter().fold(0, |a: usize, &h| a.saturating_add(h)))
            .saturating_mul(t.horizon.saturating_add(1));
        if activations > MAX_UPDATE_ACTIVATIONS {
            bad(
                "training.batch_size",
                format!(
                    "{} x hidden {:?} x (horizon {} + 1) is {activations} activations per update, at most {MAX_UPDATE_ACTIVATIONS} (2 GiB): a smaller batch, network or horizon",
                    t.batch_size, t.hidden, t.horizon
                ),
            );
        }
        if t.episodes > MAX_TRAINING_EPISODES {
            bad(
                "training.episodes",
                format!(
                    "must be at most {MAX_TRAINING_EPISODES}, got {}",
                    t.episodes
                ),
            );
        }
    }

    /// The update rate, the reward scale, the target noise, the policy delay and the
    /// exploration noise.
    fn check_exploration(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        let t = &self.training;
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
    }

    /// Ranges and relations of the evaluation section.
    fn check_evaluation(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
        if self.evaluation.episodes == 0 || self.evaluation.episodes > 100_000 {
            bad(
                "evaluation.episodes",
                format!("must be in 1..=100000, got {}", self.evaluation.episodes),
            );
        }
        let e = &self.evaluation;
        let n = e.episodes as u64;
        match e.tuning_seed {
            Some(t) if t < e.seed.saturating_add(n) && e.seed < t.saturating_add(n) => bad(
                "evaluation.tuning_seed",
                format!(
                    "its episodes {t}..{} meet the reported ones {}..{}: tuning would see the test episodes",
                    t.saturating_add(n),
                    e.seed,
                    e.seed.saturating_add(n)
                ),
            ),
            Some(t) if t.checked_add(n).is_none() => {
                bad("evaluation.tuning_seed", format!("{t} + episodes overflows"))
            }
            None if e.split == EvalSplit::Tuning => bad(
                "evaluation.split",
                "is \"tuning\" but the scenario has no evaluation.tuning_seed".to_string(),
            ),
            _ => {}
        }
        if let Some(seeds) = e.seeds {
            if seeds == 0 || seeds > MAX_STUDY_SEEDS {
                bad(
                    "evaluation.seeds",
                    format!("must be in 1..={MAX_STUDY_SEEDS}, got {seeds}"),
                );
            }
        }
        if e.seed.checked_add(n).is_none() {
            bad(
                "evaluation.seed",
                format!("{} + episodes overflows", e.seed),
            );
        }
        match (e.curve_episodes, e.curve_full) {
            (Some(0), _) => bad(
                "evaluation.curve_episodes",
                "must be at least 1 (more than evaluation.episodes means all of them)".to_string(),
            ),
            (Some(_), None) => bad(
                "evaluation.curve_full",
                "is missing: evaluation.curve_episodes needs the number of last checkpoints that evaluate every episode".to_string(),
            ),
            (Some(_), Some(0)) => bad(
                "evaluation.curve_full",
                "must be at least 1 (the last checkpoint evaluates every episode)".to_string(),
            ),
            (None, Some(_)) => bad(
                "evaluation.curve_full",
                "is set without evaluation.curve_episodes".to_string(),
            ),
            _ => {}
        }
    }

    /// Ranges and relations of the nominal section.
    fn check_nominal(&self, p: &mut Vec<(String, String)>) {
        let mut bad = |key: &str, msg: String| p.push((key.to_string(), msg));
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
    }
}
