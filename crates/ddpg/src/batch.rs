//! A minibatch stacked for the networks: states, tasks, applied actions and next states as
//! columns, and the rewards and terminal flags.

use amcbf_tape::Mat;

use crate::replay::ReplayBuffer;

/// A minibatch as the update needs it: states, tasks (goal and obstacles, see
/// [`amcbf_envs::task_rows`]), applied actions and next states, stacked (`n x B`,
/// `task_dim x B`, `m x B`, `n x B`), and the rewards and terminal flags.
pub struct Minibatch {
    pub(crate) x: Mat<f64>,
    pub(crate) task: Mat<f64>,
    pub(crate) u: Mat<f64>,
    pub(crate) x_next: Mat<f64>,
    pub(crate) r: Vec<f64>,
    pub(crate) done: Vec<bool>,
}

/// Which actions a minibatch's critics score.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scored {
    /// The applied (filtered) actions `u_R`.
    Applied,
    /// The actor's proposals `u_RL` (for methods whose learner does not see the filter).
    Proposed,
}

impl Minibatch {
    /// The transitions at `indices` of `replay`, gathered straight from its arrays into the
    /// minibatch's matrices, with the `scored` actions as those the critics score.
    pub fn gather(replay: &ReplayBuffer, indices: &[usize], scored: Scored) -> Self {
        let w = replay
            .widths()
            .expect("a minibatch from a non-empty buffer");
        let c = replay.columns();
        let stack = |values: &[f64], width: usize| {
            let mut m = Mat::zeros(width, indices.len());
            for (j, &i) in indices.iter().enumerate() {
                m.col_as_slice_mut(j)
                    .copy_from_slice(&values[i * width..(i + 1) * width]);
            }
            m
        };
        Self {
            x: stack(&c.x, w.state),
            task: stack(&c.task, w.task),
            u: match scored {
                Scored::Applied => stack(&c.u_r, w.action),
                Scored::Proposed => stack(&c.u_rl, w.action),
            },
            x_next: stack(&c.x_next, w.state),
            r: indices.iter().map(|&i| c.r[i]).collect(),
            done: indices.iter().map(|&i| c.done[i] == 1).collect(),
        }
    }

    /// Every transition of `replay`, in storage order (see [`Minibatch::gather`]).
    pub fn all_of(replay: &ReplayBuffer, scored: Scored) -> Self {
        Self::gather(replay, &(0..replay.len()).collect::<Vec<_>>(), scored)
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
