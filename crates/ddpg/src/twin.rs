//! The critic side of an update on a thread of its own ([`Trainer::with_threads`]).
//!
//! An update has two sides that meet twice. The critic side ([`CriticSide`]: every critic's
//! values, TD targets, loss, gradient, Adam step and Polyak target) needs the target action at
//! the next states; the policy side (the target action, the policy step through `J_H`, the
//! actor's and class-K's Adam and Polyak steps) needs nothing of the critics but the first
//! critic as it was before the update. Both must know whether every loss and gradient is
//! finite before any weight moves. With a helper thread, the helper does the critic side while
//! the update's own thread does the policy side:
//!
//! | update's thread | helper |
//! | --- | --- |
//! | samples the minibatch, lends the critics | copies the first critic for the policy step, records every critic's values |
//! | target action -> | TD targets, losses, gradients |
//! | policy step | (waits) |
//! | <- both sides finite? -> | |
//! | Adam and Polyak: actor, class-K | Adam and Polyak: critics |
//!
//! On the updates without a policy step (every other one, with TD3's delay of 2) the update's
//! thread would only wait, so it keeps the first critic and the helper takes the others
//! ([`Share::Last`]): each side records its critics' values, the sides swap their target
//! critics' values for the shared minimum, and each differentiates and steps its own critics.
//! On `linear` (optimality, batch 64) this took an update from 358-378 to 347-350 us on this
//! 2-core machine, less than the work split promises: the first critic's weights and moments
//! then move between the cores twice every two updates.
//!
//! The helper is lent the critics, their targets and their optimisers for one update (moved, not
//! copied) and hands them back at its end, so between updates the [`Trainer`] holds every
//! network as usual (checkpoints and accessors see no difference). What crosses between the
//! threads is a few `n x 64` matrices, and one copy of the first critic on a policy step. Every
//! value is computed by the same code on the same data as on one thread, and the minimum over
//! the target critics is taken in their order, so the results are bit-identical for any thread
//! count (tested).
//!
//! The threads hand messages through mailboxes, spinning while they wait (a hand-over takes well
//! under a microsecond; waking a parked thread takes tens on this kind of machine). A thread that
//! has waited longer than [`SPIN`] parks, so an idle helper (during evaluation episodes, or after
//! training) costs nothing.
//!
//! [`Trainer`]: crate::Trainer
//! [`Trainer::with_threads`]: crate::Trainer::with_threads

use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use amcbf_envs::Features;
use amcbf_nets::Critic;
use amcbf_tape::{Mat, Tape};

use crate::critics::{CriticBatch, CriticSide, TdScales};

/// How long a waiting thread spins before it parks: longer than the gaps between the messages
/// of an update and between the updates of a training loop (an environment step), shorter than
/// anything a user would notice.
const SPIN: Duration = Duration::from_millis(2);

/// What the helper is lent for one update.
pub(crate) struct Lent {
    /// Every critic ([`Share::All`]) or the last ones ([`Share::Last`]).
    pub(crate) side: CriticSide,
    pub(crate) batch: CriticBatch,
    pub(crate) scales: TdScales,
    pub(crate) share: Share,
}

/// The helper's share of an update's critics.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Share {
    /// Every critic; the TD targets are computed on the helper. `copy_first`: the policy steps
    /// this update and needs a copy of the first critic.
    All { copy_first: bool },
    /// The last critics (the first stay with the main thread, on an update without a policy
    /// step, when it would otherwise wait): the TD targets come from the main thread.
    Last,
}

/// From the main thread to the helper, in this order every update.
enum Job {
    /// An update starts: what is lent, and the thread to reply to.
    Start(Box<(Lent, Thread)>),
    /// The observations (`obs x B`) and the target action (`m x B`) at the next states.
    TargetAction(Mat<f64>, Mat<f64>),
    /// The TD targets (`1 x B`), with [`Share::Last`].
    Targets(Mat<f64>),
    /// Whether to apply the gradients, and the Polyak rate when the targets move too; then
    /// hand the side back.
    Finish { apply: bool, tau: Option<f64> },
    /// The trainer is gone.
    Stop,
}

/// From the helper to the main thread.
enum Reply {
    /// Its target critics' values at the target action (`1 x B` each), with [`Share::Last`].
    TargetValues(Vec<Mat<f64>>),
    /// The first critic as it was at the start of the update (on a policy step).
    FirstCritic(Critic),
    /// Whether every critic's loss and gradient is finite.
    CriticsFinite(bool),
    /// The side, stepped or not.
    Done(CriticSide),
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
                .expect("spawning the critics' thread")
        };
        Self {
            worker: thread.thread().clone(),
            thread: Some(thread),
            boxes,
        }
    }

    /// Lends the helper its share of the critics for one update. It copies the first critic
    /// (when asked) and records its critics' values, and replies to the calling thread until
    /// the update ends.
    pub(crate) fn start(&self, lent: Lent) {
        self.send(Job::Start(Box::new((lent, std::thread::current()))));
    }

    /// Hands over the observations and the target action at the next states.
    pub(crate) fn target_action(&self, o1: Mat<f64>, u_r: Mat<f64>) {
        self.send(Job::TargetAction(o1, u_r));
    }

    /// Its target critics' values (with [`Share::Last`]).
    pub(crate) fn target_values(&self) -> Vec<Mat<f64>> {
        match self.receive() {
            Reply::TargetValues(q) => q,
            _ => panic!("the critics' thread replied out of order"),
        }
    }

    /// Hands over the TD targets (with [`Share::Last`]).
    pub(crate) fn targets(&self, y: Mat<f64>) {
        self.send(Job::Targets(y));
    }

    /// The first critic as it was when the update started (only on a policy step).
    pub(crate) fn first_critic(&self) -> Critic {
        match self.receive() {
            Reply::FirstCritic(c) => c,
            _ => panic!("the critics' thread replied out of order"),
        }
    }

    /// Whether every critic's loss and gradient is finite.
    pub(crate) fn critics_finite(&self) -> bool {
        match self.receive() {
            Reply::CriticsFinite(ok) => ok,
            _ => panic!("the critics' thread replied out of order"),
        }
    }

    /// Ends the update: the gradients applied or not, the targets moved with rate `tau` or
    /// not. The helper does so while the main thread steps its own networks.
    pub(crate) fn finish(&self, apply: bool, tau: Option<f64>) {
        self.send(Job::Finish { apply, tau });
    }

    /// The critic side, back after [`Helper::finish`].
    pub(crate) fn side(&self) -> CriticSide {
        match self.receive() {
            Reply::Done(side) => side,
            _ => panic!("the critics' thread replied out of order"),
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
            None => panic!("the critics' thread stopped during an update"),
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
        let (lent, main) = *start;
        let Lent {
            mut side,
            batch,
            scales,
            share,
        } = lent;
        let reply = |r: Reply| boxes.replies.put(r, &main);
        if share == (Share::All { copy_first: true }) {
            reply(Reply::FirstCritic(side.nets[0].clone()));
        }
        // The critics' values on the minibatch do not need the targets: they are recorded
        // while the main thread computes the target action.
        let rec = side.record_values(&mut record, features, &batch);
        let Some(Job::TargetAction(o1, u_r)) = next() else {
            return;
        };
        inference.clear();
        let (o1, u_r) = (inference.constant(o1), inference.constant(u_r));
        let y = match share {
            Share::All { .. } => side.td_targets(&mut inference, o1, u_r, &batch, scales),
            Share::Last => {
                reply(Reply::TargetValues(side.target_values(
                    &mut inference,
                    o1,
                    u_r,
                )));
                let Some(Job::Targets(y)) = next() else {
                    return;
                };
                y
            }
        };
        let grads = side.gradients(&mut record, rec, y);
        reply(Reply::CriticsFinite(grads.finite));
        let Some(Job::Finish { apply, tau }) = next() else {
            return;
        };
        if apply {
            side.step(&record, grads.grads, tau);
        }
        reply(Reply::Done(side));
    }
}
