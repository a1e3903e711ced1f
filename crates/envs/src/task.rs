//! The task of an episode as rows of numbers: its goal, then its obstacles, so that a batch of
//! transitions from different tasks carries each one's task beside its state.
//!
//! Layout of a task column: the goal `(p_x, p_y, theta)` ([`GOAL_DIM`] rows), then per obstacle
//! its centre and radius `(c_x, c_y, r)` ([`OBSTACLE_ROWS`] rows each). A column of the goal
//! alone stands for the scenario's own obstacles (a task without rows of its own).

use amcbf_dynamics::CircularBarrier;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::features::wrap_angle;
use crate::scenario::{Region, Scenario, Tasks};
/// Entries of a goal: position and heading.
pub const GOAL_DIM: usize = 3;

/// Rows of one obstacle in a task column: centre and radius.
pub const OBSTACLE_ROWS: usize = 3;

/// Rows of a task column with `obstacles` obstacles.
pub fn task_dim(obstacles: usize) -> usize {
    GOAL_DIM + OBSTACLE_ROWS * obstacles
}

/// The task column of `goal` and `obstacles`.
pub fn task_rows(goal: &[f64], obstacles: &[CircularBarrier]) -> Vec<f64> {
    let mut rows = goal[..GOAL_DIM].to_vec();
    for b in obstacles {
        rows.extend([b.center[0], b.center[1], b.radius]);
    }
    rows
}

/// The obstacles of a task column into `out` (cleared first); `fallback` when the column holds
/// the goal alone. With `margin`, each radius becomes the filter's `sqrt(r^2 + margin)`.
pub fn obstacles_of(
    rows: &[f64],
    fallback: &[CircularBarrier],
    margin: Option<f64>,
    out: &mut Vec<CircularBarrier>,
) {
    out.clear();
    if rows.len() <= GOAL_DIM {
        out.extend_from_slice(fallback);
        return;
    }
    out.extend(rows[GOAL_DIM..].chunks_exact(OBSTACLE_ROWS).map(|o| {
        let b = CircularBarrier {
            center: [o[0], o[1]],
            radius: o[2],
        };
        margin.map_or(b, |m| with_margin(&b, m))
    }));
}

/// The filter's barrier of obstacle `b` with the scenario's `margin`: `h_f = h - margin`, a
/// circle of radius `sqrt(r^2 + margin)`.
pub(crate) fn with_margin(b: &CircularBarrier, margin: f64) -> CircularBarrier {
    CircularBarrier {
        center: b.center,
        radius: (b.radius * b.radius + margin).sqrt(),
    }
}

/// The draws a reset makes before it gives up on a family and takes the scenario's own task
/// (validation refuses a family that keeps fewer than [`MIN_ACCEPTED`] of its draws).
const MAX_DRAWS: usize = 1000;

/// The least share of draws a valid `[tasks]` family keeps (checked on [`CHECK_DRAWS`] draws).
pub(crate) const MIN_ACCEPTED: f64 = 0.2;

/// Draws of the validation's check of a family.
pub(crate) const CHECK_DRAWS: usize = 200;

/// An episode's task as drawn: the start pose, the goal and the obstacles.
#[derive(Clone, Debug, PartialEq)]
pub struct DrawnTask {
    /// Start `(p_x, p_y, theta)`.
    pub start: [f64; 3],
    /// Goal `(p_x, p_y, theta)`.
    pub goal: [f64; 3],
    /// Obstacles (without the filter's margin).
    pub obstacles: Vec<CircularBarrier>,
}

fn uniform(r: [f64; 2], rng: &mut StdRng) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

fn sample(region: &Region, rng: &mut StdRng) -> [f64; 3] {
    [uniform(region.x, rng), uniform(region.y, rng), region.theta]
}

impl Scenario {
    /// The task of an episode from its generator: the start and goal drawn from their regions
    /// and, with an enabled `[tasks]` family, the whole task moved and its obstacles jittered as
    /// [`Tasks`] says.
    pub fn draw_task(&self, rng: &mut StdRng) -> DrawnTask {
        let Some(family) = self.tasks.as_ref().filter(|t| t.draws()) else {
            return self.own_task(rng);
        };
        for _ in 0..MAX_DRAWS {
            let task = self.draw_from(family, self.own_task(rng), rng);
            if self.is_clear(family, &task) {
                return task;
            }
        }
        self.own_task(rng)
    }

    /// The scenario's own task: start and goal drawn from their regions.
    fn own_task(&self, rng: &mut StdRng) -> DrawnTask {
        DrawnTask {
            start: sample(&self.start, rng),
            goal: sample(&self.goal, rng),
            obstacles: self.barriers(),
        }
    }

    /// `task` (the scenario's own, drawn) moved by a draw of `family`.
    fn draw_from(&self, family: &Tasks, mut task: DrawnTask, rng: &mut StdRng) -> DrawnTask {
        let turn = uniform(family.rotation_degrees, rng).to_radians();
        let shift = [
            uniform(family.translation[0], rng),
            uniform(family.translation[1], rng),
        ];
        let a = &self.arena;
        let centre = [0.5 * (a.x[0] + a.x[1]), 0.5 * (a.y[0] + a.y[1])];
        let (s, c) = turn.sin_cos();
        let place = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - centre[0], p[1] - centre[1]);
            [
                centre[0] + c * dx - s * dy + shift[0],
                centre[1] + s * dx + c * dy + shift[1],
            ]
        };
        let d = family.obstacle_shift;
        for o in &mut task.obstacles {
            let jitter = [uniform([-d, d], rng), uniform([-d, d], rng)];
            o.center = place([o.center[0] + jitter[0], o.center[1] + jitter[1]]);
            o.radius *= uniform(family.obstacle_scale, rng);
        }
        let start_turn = uniform(family.start_heading_degrees, rng).to_radians();
        let goal_turn = uniform(family.goal_heading_degrees, rng).to_radians();
        for (pose, extra) in [(&mut task.start, start_turn), (&mut task.goal, goal_turn)] {
            let p = place([pose[0], pose[1]]);
            *pose = [p[0], p[1], wrap_angle(pose[2] + turn + extra)];
        }
        task
    }

    /// Whether `task`'s start and goal are clear of every obstacle (with the filter's margin) and
    /// inside the arena (and its walls, when the filter has them) by the family's clearance.
    fn is_clear(&self, family: &Tasks, task: &DrawnTask) -> bool {
        let a = &self.arena;
        let inset = family.clearance
            + if self.filter.arena_walls {
                self.filter.wall_inset
            } else {
                0.0
            };
        let margin = self.filter.margin;
        [task.start, task.goal].iter().all(|p| {
            let inside = p[0] > a.x[0] + inset
                && p[0] < a.x[1] - inset
                && p[1] > a.y[0] + inset
                && p[1] < a.y[1] - inset;
            inside
                && task.obstacles.iter().all(|o| {
                    let d = (p[0] - o.center[0]).hypot(p[1] - o.center[1]);
                    d - (o.radius * o.radius + margin).sqrt() >= family.clearance
                })
        })
    }

    /// The share of [`CHECK_DRAWS`] draws of the `[tasks]` family (from a fixed generator) that
    /// are clear; 1 without a family.
    pub(crate) fn accepted_share(&self) -> f64 {
        let Some(family) = self.tasks.as_ref() else {
            return 1.0;
        };
        let mut rng = StdRng::seed_from_u64(0);
        let kept = (0..CHECK_DRAWS)
            .filter(|_| {
                let task = self.draw_from(family, self.own_task(&mut rng), &mut rng);
                self.is_clear(family, &task)
            })
            .count();
        kept as f64 / CHECK_DRAWS as f64
    }
}
