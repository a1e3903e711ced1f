use rand::Rng;
use serde::{Deserialize, Serialize};

/// One stored transition `(s, u_RL, u_R, r, s', done)`; the state includes the episode's task
/// (its goal and obstacles), so that the update sees each transition in its own task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// System state `s`.
    pub x: Vec<f64>,
    /// Goal of the episode.
    pub goal: Vec<f64>,
    /// Obstacles of the episode, `(c_x, c_y, r)` each, one after another.
    pub obstacles: Vec<f64>,
    /// Proposed action `u_RL` (with exploration noise).
    pub u_rl: Vec<f64>,
    /// Applied (filtered) action `u_R`.
    pub u_r: Vec<f64>,
    /// Reward.
    pub r: f64,
    /// Next state `s'`.
    pub x_next: Vec<f64>,
    /// Whether `s'` is terminal (no bootstrap).
    pub done: bool,
}

/// A ring buffer of transitions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayBuffer {
    capacity: usize,
    next: usize,
    items: Vec<Transition>,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            next: 0,
            items: Vec::new(),
        }
    }

    /// Stores a transition, overwriting the oldest when full.
    pub fn push(&mut self, t: Transition) {
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample<'a>(&'a self, n: usize, rng: &mut impl Rng) -> Vec<&'a Transition> {
        (0..n)
            .map(|_| &self.items[rng.random_range(0..self.items.len())])
            .collect()
    }
}
