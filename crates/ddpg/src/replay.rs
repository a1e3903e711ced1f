use rand::Rng;

/// One stored transition `(s, u_RL, u_R, r, s', done)`; the state includes the episode's task
/// (its goal and obstacles), so that the update sees each transition in its own task.
#[derive(Clone, Debug, PartialEq)]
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

/// The widths of a buffer's transitions, fixed by its first one: the state, the task (goal then
/// obstacles) and the action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Widths {
    /// Entries of `x` and `x_next`.
    pub state: usize,
    /// Entries of the goal and obstacles together.
    pub task: usize,
    /// Entries of `u_RL` and `u_R`.
    pub action: usize,
}

/// A ring buffer of transitions, stored as one contiguous array per field (struct of arrays):
/// transition `i` is `x[i * state..(i + 1) * state]`, and so on. A minibatch is gathered from
/// these arrays straight into its matrices.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    next: usize,
    len: usize,
    widths: Option<Widths>,
    columns: Columns,
}

/// The stored fields, one array each, in transition order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Columns {
    /// States, `len x state`.
    pub x: Vec<f64>,
    /// Tasks (goal, then obstacles), `len x task`.
    pub task: Vec<f64>,
    /// Proposed actions, `len x action`.
    pub u_rl: Vec<f64>,
    /// Applied actions, `len x action`.
    pub u_r: Vec<f64>,
    /// Rewards, `len`.
    pub r: Vec<f64>,
    /// Next states, `len x state`.
    pub x_next: Vec<f64>,
    /// Terminal flags, `len` (0 or 1).
    pub done: Vec<u8>,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            next: 0,
            len: 0,
            widths: None,
            columns: Columns::default(),
        }
    }

    /// Stores a transition, overwriting the oldest when full.
    ///
    /// # Panics
    /// When the transition's widths differ from the first one's (every transition of a run has
    /// the same state, task and action sizes).
    #[track_caller]
    pub fn push(&mut self, t: Transition) {
        let widths = Widths {
            state: t.x.len(),
            task: t.goal.len() + t.obstacles.len(),
            action: t.u_rl.len(),
        };
        let w = *self.widths.get_or_insert(widths);
        assert!(
            w == widths && t.x_next.len() == w.state && t.u_r.len() == w.action,
            "ReplayBuffer::push: a transition of widths {widths:?} into a buffer of {w:?}"
        );
        let c = &mut self.columns;
        if self.len < self.capacity {
            c.x.extend_from_slice(&t.x);
            c.task.extend_from_slice(&t.goal);
            c.task.extend_from_slice(&t.obstacles);
            c.u_rl.extend_from_slice(&t.u_rl);
            c.u_r.extend_from_slice(&t.u_r);
            c.r.push(t.r);
            c.x_next.extend_from_slice(&t.x_next);
            c.done.push(u8::from(t.done));
            self.len += 1;
        } else {
            let i = self.next;
            let at = |width: usize| i * width..(i + 1) * width;
            c.x[at(w.state)].copy_from_slice(&t.x);
            let task = &mut c.task[at(w.task)];
            task[..t.goal.len()].copy_from_slice(&t.goal);
            task[t.goal.len()..].copy_from_slice(&t.obstacles);
            c.u_rl[at(w.action)].copy_from_slice(&t.u_rl);
            c.u_r[at(w.action)].copy_from_slice(&t.u_r);
            c.r[i] = t.r;
            c.x_next[at(w.state)].copy_from_slice(&t.x_next);
            c.done[i] = u8::from(t.done);
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The most transitions it holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Where the next transition goes (the oldest one once the buffer is full).
    pub fn next_slot(&self) -> usize {
        self.next
    }

    /// The widths of the stored transitions (`None` while empty).
    pub fn widths(&self) -> Option<Widths> {
        self.widths
    }

    /// The stored fields.
    pub fn columns(&self) -> &Columns {
        &self.columns
    }

    /// `n` indices of stored transitions drawn uniformly with replacement.
    ///
    /// # Panics
    /// When the buffer is empty.
    pub fn sample_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        (0..n).map(|_| rng.random_range(0..self.len)).collect()
    }

    /// A buffer from stored fields (as [`ReplayBuffer::columns`] gave them), checked against
    /// `capacity` and `widths`; the error names the first field that does not fit.
    pub fn from_columns(
        capacity: usize,
        next: usize,
        widths: Widths,
        columns: Columns,
    ) -> Result<Self, String> {
        let len = columns.r.len();
        let capacity = capacity.max(1);
        let fields: [(&str, usize, usize); 7] = [
            ("x", columns.x.len(), widths.state),
            ("task", columns.task.len(), widths.task),
            ("u_rl", columns.u_rl.len(), widths.action),
            ("u_r", columns.u_r.len(), widths.action),
            ("r", columns.r.len(), 1),
            ("x_next", columns.x_next.len(), widths.state),
            ("done", columns.done.len(), 1),
        ];
        if let Some((name, found, width)) = fields.iter().find(|(_, n, w)| *n != len * w) {
            return Err(format!(
                "replay field {name} holds {found} values, not {len} x {width}"
            ));
        }
        if len > capacity {
            return Err(format!(
                "replay holds {len} transitions, more than its capacity {capacity}"
            ));
        }
        // Until the buffer is full, the next slot is the end; after, any slot.
        if next >= capacity || (len < capacity && next != len) {
            return Err(format!(
                "replay's next slot {next} does not fit {len} transitions in a capacity of {capacity}"
            ));
        }
        if let Some(i) = columns.done.iter().position(|d| *d > 1) {
            return Err(format!(
                "replay's done flag {i} is {}, not 0 or 1",
                columns.done[i]
            ));
        }
        Ok(Self {
            capacity,
            next,
            len,
            widths: (len > 0).then_some(widths),
            columns,
        })
    }
}
