//! Clipped double-Q's second critic on a thread of its own ([`Trainer::with_threads`]).
//!
//! TD3's two critics meet twice in an update: their target values in `min(Q'_1, Q'_2)`, and
//! their losses and gradients in the check that skips a non-finite update. Between those points
//! each critic's work is its own. A helper thread does all of the second critic's: its target
//! value, its loss forward and backward, its Adam step and its Polyak target, while the main
//! thread does the rest of the update. For one update the helper is lent the critic, its target
//! and its optimiser (moved, not copied) and hands them back at its end, so between updates the
//! [`Trainer`] holds every network as usual (checkpoints and accessors see no difference).
//!
//! Only the helper touches the second critic's weights, gradients and moments, so they stay in
//! its core's cache; what crosses between the threads is a few `n x 64` matrices an update.
//! Every value is computed by the same code on the same data as on one thread, in the same
//! order, so the results are bit-identical for any thread count (tested).
//!
//! The threads hand messages through mailboxes, spinning while they wait (a hand-over
//! takes well under a microsecond; waking a parked thread takes tens on this kind of machine,
//! as long as a whole critic's forward pass). A thread that has waited longer than
//! [`SPIN`] parks, so an idle helper (during evaluation episodes, or after training) costs
//! nothing.
//!
//! [`Trainer`]: crate::Trainer
//! [`Trainer::with_threads`]: crate::Trainer::with_threads

use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use amcbf_envs::{observe_on_tape, Features};
use amcbf_nets::{give_back, polyak, Adam, Bound, Critic, Params};
use amcbf_tape::{Mat, Tape};

use crate::objective::{critic_inputs_from, td_loss};
use crate::update::all_finite;

/// How long a waiting thread spins before it parks: longer than the gaps between the messages
/// of an update and between the updates of a training loop (an environment step), shorter than
/// anything a user would notice.
const SPIN: Duration = Duration::from_millis(2);

/// A critic with its target and optimiser: what the helper is lent for one update.
pub(crate) struct CriticSlot {
    pub(crate) critic: Critic,
    pub(crate) target: Critic,
    pub(crate) opt: Adam,
}

/// The minibatch as a critic needs it: states, goals, applied actions and next states, stacked
/// (`n x B`, `3 x B`, `m x B`, `n x B`).
pub(crate) struct CriticBatch {
    pub(crate) x: Mat<f64>,
    pub(crate) goal: Mat<f64>,
    pub(crate) u: Mat<f64>,
    pub(crate) x_next: Mat<f64>,
}

/// From the main thread to the helper, in this order every update.
enum Job {
    /// An update starts: the lent critic, the minibatch, and the thread to reply to.
    Start(Box<(CriticSlot, CriticBatch, Thread)>),
    /// The target action at the next states (`m x B`): reply the target critic's values there.
    TargetAction(Mat<f64>),
    /// The TD targets (`1 x B`): finish the loss and its gradient, reply whether both are finite.
    Targets(Mat<f64>),
    /// Whether to apply the gradient, and the Polyak rate when the targets move too: then hand
    /// the slot back.
    Finish { apply: bool, tau: Option<f64> },
    /// The trainer is gone.
    Stop,
}

/// From the helper to the main thread, one reply a job but [`Job::Start`] and [`Job::Stop`].
enum Reply {
    TargetValues(Mat<f64>),
    LossFinite(bool),
    Done(CriticSlot),
}

/// A mailbox from one thread to another, first in, first out: the receiver spins on a count,
/// then parks until the sender unparks it. (The main thread sends the start of an update and
/// its target action back to back, so two messages may wait.)
struct Mailbox<T> {
    queue: Mutex<VecDeque<T>>,
    waiting: AtomicUsize,
}

impl<T> Mailbox<T> {
    fn new() -> Self {
        Self {
            queue: Mutex::new(VecDeque::with_capacity(4)),
            waiting: AtomicUsize::new(0),
        }
    }

    /// Leaves `value` for `receiver` and wakes it if it parked (cheap if it did not).
    fn put(&self, value: T, receiver: &Thread) {
        self.queue
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .push_back(value);
        self.waiting.fetch_add(1, Ordering::Release);
        receiver.unpark();
    }

    /// Waits for the next message; `None` once `alive` says the sender has gone.
    fn take(&self, alive: &dyn Fn() -> bool) -> Option<T> {
        let start = Instant::now();
        let mut rounds = 0u32;
        while self.waiting.load(Ordering::Acquire) == 0 {
            rounds = rounds.wrapping_add(1);
            if rounds % 256 == 0 {
                if !alive() {
                    return None;
                }
                if start.elapsed() > SPIN {
                    // A put unparks; the timeout only bounds the wait for `alive` to change.
                    std::thread::park_timeout(Duration::from_millis(50));
                    continue;
                }
            }
            std::hint::spin_loop();
        }
        self.waiting.fetch_sub(1, Ordering::Relaxed);
        self.queue
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop_front()
    }
}

/// The mailboxes both threads hold.
struct Mailboxes {
    jobs: Mailbox<Job>,
    replies: Mailbox<Reply>,
}

/// The helper thread, as the main thread sees it. Dropping it stops and joins the thread.
pub(crate) struct Helper {
    boxes: Arc<Mailboxes>,
    thread: Option<JoinHandle<()>>,
    worker: Thread,
}

impl Helper {
    /// Starts the helper thread; `features` are the environment's (to observe states).
    pub(crate) fn spawn(features: Features) -> Self {
        let boxes = Arc::new(Mailboxes {
            jobs: Mailbox::new(),
            replies: Mailbox::new(),
        });
        let thread = {
            let boxes = Arc::clone(&boxes);
            std::thread::Builder::new()
                .name("amcbf-critic".into())
                .spawn(move || serve(&features, &boxes))
                .expect("spawning the second critic's thread")
        };
        Self {
            worker: thread.thread().clone(),
            thread: Some(thread),
            boxes,
        }
    }

    /// Lends the helper `slot` for one update on `batch`; it starts the critic's forward pass,
    /// and replies to the calling thread until the update ends.
    pub(crate) fn start(&self, slot: CriticSlot, batch: CriticBatch) {
        self.send(Job::Start(Box::new((slot, batch, std::thread::current()))));
    }

    /// Hands over the target action (`m x B`).
    pub(crate) fn target_action(&self, u_r: Mat<f64>) {
        self.send(Job::TargetAction(u_r));
    }

    /// The lent target critic's values at the target action (`1 x B`).
    pub(crate) fn target_values(&self) -> Mat<f64> {
        match self.receive() {
            Reply::TargetValues(q) => q,
            _ => panic!("the second critic's thread replied out of order"),
        }
    }

    /// Hands over the TD targets (`1 x B`).
    pub(crate) fn targets(&self, y: Mat<f64>) {
        self.send(Job::Targets(y));
    }

    /// Whether the lent critic's loss and gradient are finite.
    pub(crate) fn loss_finite(&self) -> bool {
        match self.receive() {
            Reply::LossFinite(ok) => ok,
            _ => panic!("the second critic's thread replied out of order"),
        }
    }

    /// Ends the update: the gradient applied or not, the target moved with rate `tau` or not.
    /// The helper does so while the main thread steps its own networks.
    pub(crate) fn finish(&self, apply: bool, tau: Option<f64>) {
        self.send(Job::Finish { apply, tau });
    }

    /// The slot, back after [`Helper::finish`].
    pub(crate) fn slot(&self) -> CriticSlot {
        match self.receive() {
            Reply::Done(slot) => slot,
            _ => panic!("the second critic's thread replied out of order"),
        }
    }

    fn send(&self, job: Job) {
        self.boxes.jobs.put(job, &self.worker);
    }

    /// The next reply.
    ///
    /// # Panics
    /// When the helper thread has stopped (it panicked: a bug, reported there first).
    fn receive(&self) -> Reply {
        let alive = || self.thread.as_ref().is_some_and(|t| !t.is_finished());
        // The reply may have come just before the thread ended.
        match self.boxes.replies.take(&alive) {
            Some(reply) => reply,
            None => panic!("the second critic's thread stopped during an update"),
        }
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        self.send(Job::Stop);
        if let Some(thread) = self.thread.take() {
            // A panic of the helper was reported where it happened.
            let _ = thread.join();
        }
    }
}

/// The helper thread: one update after another until [`Job::Stop`] (or anything out of order,
/// which only a main thread that panicked mid-update sends).
fn serve(features: &Features, boxes: &Mailboxes) {
    let mut record = Tape::new();
    let mut inference = Tape::inference();
    let always = || true;
    let next = || boxes.jobs.take(&always);
    loop {
        let Some(Job::Start(start)) = next() else {
            return;
        };
        let (mut slot, batch, main) = *start;
        let reply = |r: Reply| boxes.replies.put(r, &main);
        // The critic's values on the minibatch do not need the targets: they are recorded
        // while the main thread computes the target action.
        record.clear();
        let (o, u) =
            critic_inputs_from(&mut record, features, batch.x, batch.goal.clone(), batch.u);
        let vars = slot.critic.lend(&mut record);
        let q = slot.critic.forward(&mut record, &vars, o, u);
        inference.clear();
        let (x1, g1) = (
            inference.constant(batch.x_next),
            inference.constant(batch.goal),
        );
        let o1 = observe_on_tape(&mut inference, features, x1, g1);
        let Some(Job::TargetAction(u_r)) = next() else {
            return;
        };
        let u_r = inference.constant(u_r);
        let q1 = slot.target.forward_frozen(&mut inference, o1, u_r);
        reply(Reply::TargetValues(inference.value(q1).to_owned()));
        let Some(Job::Targets(y)) = next() else {
            return;
        };
        let yv = record.constant(y);
        let loss = td_loss(&mut record, q, yv);
        let mut grads = record.backward(loss);
        let bound = Bound {
            model: &slot.critic,
            vars,
        };
        let g = bound.take_grads(&mut grads);
        let vars = bound.vars;
        record.recycle(grads);
        let finite = record.scalar(loss).is_finite() && all_finite(&g);
        give_back(&mut record, [(&mut slot.critic as &mut dyn Params, vars)]);
        reply(Reply::LossFinite(finite));
        let Some(Job::Finish { apply, tau }) = next() else {
            return;
        };
        if apply {
            slot.opt.step_params(&mut slot.critic, &g);
            if let Some(tau) = tau {
                polyak(&mut slot.target, &slot.critic, tau);
            }
        }
        record.recycle_matrices(g);
        reply(Reply::Done(slot));
    }
}
