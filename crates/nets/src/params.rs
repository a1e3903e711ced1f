//! What every model with trainable parameters shares: its tensors in a fixed order, binding
//! them to a tape (trainable or frozen), and the in-place optimiser and target updates.

use amcbf_tape::{Gradients, Tape, Var};
use faer::Mat;

use crate::optim::Adam;

/// A model with parameter tensors in a fixed order (the order of checkpoints, of
/// [`Params::bind`] and of gradients).
pub trait Params {
    /// The parameter tensors.
    fn tensors(&self) -> Vec<&Mat<f64>>;
    /// The parameter tensors, mutable (same order).
    fn tensors_mut(&mut self) -> Vec<&mut Mat<f64>>;

    /// Records the parameters on the tape as leaves, to be trained.
    fn bind(&self, tape: &mut Tape) -> Vec<Var> {
        self.tensors()
            .into_iter()
            .map(|p| tape.leaf_from(p.as_ref()))
            .collect()
    }

    /// Records the parameters as constants: the model is used but not trained (no gradient is
    /// computed for it).
    fn bind_frozen(&self, tape: &mut Tape) -> Vec<Var> {
        self.tensors()
            .into_iter()
            .map(|p| tape.constant_from(p.as_ref()))
            .collect()
    }

    /// Replaces the parameters with `values`, in their order (e.g. those [`with_lent`] moved
    /// onto a tape).
    ///
    /// # Panics
    /// When `values` does not hold one matrix per parameter (a programming error).
    #[track_caller]
    fn restore(&mut self, values: Vec<Mat<f64>>) {
        let slots = self.tensors_mut();
        assert_eq!(
            slots.len(),
            values.len(),
            "restore: {} parameters, {} values",
            slots.len(),
            values.len()
        );
        for (slot, value) in slots.into_iter().zip(values) {
            *slot = value;
        }
    }
}

/// How a lent model's parameters go on the tape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lend {
    /// As leaves: the recording differentiates with respect to them.
    Trained,
    /// As constants: the model is used, not trained (no gradient is computed for it).
    Frozen,
}

/// Runs `f` with `model`'s parameters moved onto `tape` (no copy) as [`Bound`] variables, and
/// moves them back into the model when `f` returns: [`Params::bind`] without copying the
/// parameters, and the model is whole again outside `f`. The tape keeps its recording, with
/// the returned values emptied in it, until its next [`Tape::clear`]: read everything `f`
/// needs (values, gradients) inside `f`.
///
/// Calls nest, one per model: the inner one's parameters go back first.
pub fn with_lent<M: Params, R>(
    tape: &mut Tape,
    model: &mut M,
    lend: Lend,
    f: impl FnOnce(&mut Tape, &Bound<'_, M>) -> R,
) -> R {
    with_all_lent(tape, std::slice::from_mut(model), lend, |tape, bound| {
        f(tape, &bound[0])
    })
}

/// [`with_lent`] for several models of one kind at once (a run's critics): `f` gets one
/// [`Bound`] per model, in order.
pub fn with_all_lent<M: Params, R>(
    tape: &mut Tape,
    models: &mut [M],
    lend: Lend,
    f: impl FnOnce(&mut Tape, &[Bound<'_, M>]) -> R,
) -> R {
    let lent: Vec<Vec<Var>> = models
        .iter_mut()
        .map(|model| {
            model
                .tensors_mut()
                .into_iter()
                .map(|p| {
                    let value = std::mem::replace(p, Mat::new());
                    match lend {
                        Lend::Trained => tape.leaf(value),
                        Lend::Frozen => tape.constant(value),
                    }
                })
                .collect()
        })
        .collect();
    let (out, lent) = {
        let bound: Vec<Bound<'_, M>> = models
            .iter()
            .zip(lent)
            .map(|(model, vars)| Bound { model, vars })
            .collect();
        let out = f(tape, &bound);
        (out, bound.into_iter().map(|b| b.vars).collect::<Vec<_>>())
    };
    for (model, vars) in models.iter_mut().zip(lent) {
        model.restore(tape.take_values(&vars));
    }
    out
}

/// The gradient of `loss` with respect to each variable of each group in `of` (e.g. the
/// parameters of several models bound on `tape`): one backward pass, the gradients moved out of
/// it (zeros where `loss` does not depend on a variable), and the pass's other matrices kept by
/// the tape for its next one.
pub fn gradients<const N: usize>(
    tape: &mut Tape,
    loss: Var,
    of: [&[Var]; N],
) -> [Vec<Mat<f64>>; N] {
    let mut all = tape.backward(loss);
    let out = of.map(|vars| {
        vars.iter()
            .map(|v| all.take(*v).unwrap_or_else(|| all.wrt(*v)))
            .collect()
    });
    tape.recycle(all);
    out
}

/// A model and its variables on one tape: what a recorded computation needs to use the model,
/// and to read its gradients back.
pub struct Bound<'a, M: ?Sized> {
    /// The model.
    pub model: &'a M,
    /// Its parameters on the tape, in [`Params::tensors`] order.
    pub vars: Vec<Var>,
}

impl<'a, M: Params + ?Sized> Bound<'a, M> {
    /// `model` with trainable parameters on `tape`.
    pub fn trainable(model: &'a M, tape: &mut Tape) -> Self {
        let vars = model.bind(tape);
        Self { model, vars }
    }

    /// `model` with frozen parameters on `tape`.
    pub fn frozen(model: &'a M, tape: &mut Tape) -> Self {
        let vars = model.bind_frozen(tape);
        Self { model, vars }
    }

    /// The gradient with respect to each parameter.
    pub fn grads(&self, grads: &Gradients) -> Vec<Mat<f64>> {
        self.vars.iter().map(|v| grads.wrt(*v)).collect()
    }

    /// The gradient with respect to each parameter, moved out of `grads` (no copy); zeros for
    /// a parameter the loss does not depend on. Hand them back with [`Tape::recycle_matrices`]
    /// once used.
    pub fn take_grads(&self, grads: &mut Gradients) -> Vec<Mat<f64>> {
        self.vars
            .iter()
            .map(|v| grads.take(*v).unwrap_or_else(|| grads.wrt(*v)))
            .collect()
    }
}

impl Adam {
    /// One step on `model`'s parameters in place (see [`Adam::step`]).
    ///
    /// # Panics
    /// When `grads` does not match the parameters (a programming error).
    #[track_caller]
    pub fn step_params(&mut self, model: &mut (impl Params + ?Sized), grads: &[Mat<f64>]) {
        let mut params = model.tensors_mut();
        self.step_refs(&mut params, grads);
    }
}

/// The Polyak (soft) target update `target <- tau * source + (1 - tau) * target`, in place;
/// `tau = 1` copies exactly.
///
/// # Panics
/// When the models' parameters differ in count or shapes (a programming error).
#[track_caller]
pub fn polyak(target: &mut (impl Params + ?Sized), source: &(impl Params + ?Sized), tau: f64) {
    let sources = source.tensors();
    let mut targets = target.tensors_mut();
    assert_eq!(
        targets.len(),
        sources.len(),
        "polyak: {} targets, {} sources",
        targets.len(),
        sources.len()
    );
    for (t, s) in targets.iter_mut().zip(sources) {
        crate::optim::polyak_one(t, s, tau);
    }
}
