//! A minibatch stacked for the networks: states, tasks, applied actions and next states as
//! columns, and the rewards and terminal flags.

use amcbf_envs::{task_dim, GOAL_DIM, OBSTACLE_ROWS};
use amcbf_tape::Mat;

use crate::replay::Transition;

/// A minibatch as the update needs it: states, tasks (goal and obstacles, see
/// [`amcbf_envs::task_rows`]), applied actions and next states, stacked (`n x B`,
/// `task_dim x B`, `m x B`, `n x B`), and the rewards and terminal flags.
pub(crate) struct Minibatch {
    pub(crate) x: Mat<f64>,
    pub(crate) task: Mat<f64>,
    pub(crate) u: Mat<f64>,
    pub(crate) x_next: Mat<f64>,
    pub(crate) r: Vec<f64>,
    pub(crate) done: Vec<bool>,
}

impl Minibatch {
    /// The transitions `batch`, stacked, with the applied actions `u_R` (or, with `proposed`,
    /// the actor's proposals `u_RL`) as the actions the critics score.
    pub(crate) fn of(batch: &[&Transition], proposed: bool) -> Self {
        let (x, task) = stack_states(batch, false);
        Self {
            x,
            task,
            u: if proposed {
                Mat::from_fn(batch[0].u_rl.len(), batch.len(), |i, j| batch[j].u_rl[i])
            } else {
                stack_actions(batch)
            },
            x_next: Mat::from_fn(batch[0].x_next.len(), batch.len(), |i, j| {
                batch[j].x_next[i]
            }),
            r: batch.iter().map(|t| t.r).collect(),
            done: batch.iter().map(|t| t.done).collect(),
        }
    }

    /// The TD targets `r + gamma (1 - done) qmin` (`1 x B`), for the minimum `qmin` of the
    /// target critics.
    pub(crate) fn td_values(&self, qmin: &[f64], gamma: f64, reward_scale: f64) -> Mat<f64> {
        Mat::from_fn(1, qmin.len(), |_, j| {
            let bootstrap = if self.done[j] { 0.0 } else { gamma * qmin[j] };
            reward_scale * self.r[j] + bootstrap
        })
    }
}

/// States (`n x B`) and tasks (`task_dim x B`: goal, then obstacles) of a minibatch: the states
/// before the step, or after it with `next`.
pub fn stack_states(batch: &[&Transition], next: bool) -> (Mat<f64>, Mat<f64>) {
    let n = batch[0].x.len();
    let x = Mat::from_fn(n, batch.len(), |i, j| {
        if next {
            batch[j].x_next[i]
        } else {
            batch[j].x[i]
        }
    });
    let rows = task_dim(batch[0].obstacles.len() / OBSTACLE_ROWS);
    let task = Mat::from_fn(rows, batch.len(), |i, j| {
        let t = batch[j];
        if i < GOAL_DIM {
            t.goal[i]
        } else {
            t.obstacles[i - GOAL_DIM]
        }
    });
    (x, task)
}

/// The applied actions (`m x B`) of a minibatch.
pub(crate) fn stack_actions(batch: &[&Transition]) -> Mat<f64> {
    Mat::from_fn(batch[0].u_r.len(), batch.len(), |i, j| batch[j].u_r[i])
}
