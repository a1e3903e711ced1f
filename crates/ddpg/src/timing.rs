//! Where an update's time goes: a guard around each step of [`Trainer::update`] adds its wall
//! time to that phase, when the trainer is asked to time (benchmarks); otherwise it reads no
//! clock.
//!
//! [`Trainer::update`]: crate::Trainer::update

use std::cell::Cell;
use std::time::Instant;

/// The steps of an update, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Sampling the minibatch and the TD targets (target actor, filter, target critics).
    Targets,
    /// Every critic's loss, forward and backward.
    Critics,
    /// Recording `J_H` (actor, filter, dynamics and critic through the horizon).
    ObjectiveForward,
    /// Its backward pass and reading the gradients.
    ObjectiveBackward,
    /// Adam on every network and the Polyak target updates.
    Optimiser,
}

impl Phase {
    /// Every phase, in the order of an update.
    pub const ALL: [Phase; 5] = [
        Phase::Targets,
        Phase::Critics,
        Phase::ObjectiveForward,
        Phase::ObjectiveBackward,
        Phase::Optimiser,
    ];

    /// The phase's name in bench rows.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Targets => "targets",
            Phase::Critics => "critics",
            Phase::ObjectiveForward => "objective_forward",
            Phase::ObjectiveBackward => "objective_backward",
            Phase::Optimiser => "optimiser",
        }
    }
}

/// Microseconds spent in each [`Phase`] (see [`crate::Trainer::update_timed`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateTimes([f64; 5]);

impl UpdateTimes {
    /// The time of one phase.
    pub fn get(&self, phase: Phase) -> f64 {
        self.0[phase as usize]
    }

    /// Every phase with its time, in the order of an update.
    pub fn phases(&self) -> [(Phase, f64); 5] {
        Phase::ALL.map(|p| (p, self.get(p)))
    }
}

/// Accumulates phase times while on.
#[derive(Default)]
pub(crate) struct PhaseClock {
    on: bool,
    sums: [Cell<f64>; 5],
}

impl PhaseClock {
    /// Starts timing, from zero.
    pub(crate) fn start(&mut self) {
        self.on = true;
        self.sums.iter().for_each(|s| s.set(0.0));
    }

    /// Stops timing and returns what was timed.
    pub(crate) fn stop(&mut self) -> UpdateTimes {
        self.on = false;
        UpdateTimes(self.sums.each_ref().map(Cell::get))
    }

    /// A guard that adds the time until it is dropped to `phase` (reads no clock when off).
    pub(crate) fn phase(&self, phase: Phase) -> PhaseGuard<'_> {
        PhaseGuard {
            into: &self.sums[phase as usize],
            since: self.on.then(Instant::now),
        }
    }
}

/// See [`PhaseClock::phase`].
pub(crate) struct PhaseGuard<'a> {
    into: &'a Cell<f64>,
    since: Option<Instant>,
}

impl Drop for PhaseGuard<'_> {
    fn drop(&mut self) {
        if let Some(t0) = self.since {
            self.into
                .set(self.into.get() + t0.elapsed().as_secs_f64() * 1e6);
        }
    }
}
