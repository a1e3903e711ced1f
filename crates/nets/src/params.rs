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

    /// [`Params::bind`] without a copy: moves the parameters onto the tape as leaves. Until
    /// [`Params::restore`] puts back what [`Tape::clear_returning`] hands back for these
    /// variables, the model holds empty matrices: use it only through the variables (its
    /// `forward` on them) meanwhile.
    fn lend(&mut self, tape: &mut Tape) -> Vec<Var> {
        self.tensors_mut()
            .into_iter()
            .map(|p| tape.leaf(std::mem::replace(p, Mat::new())))
            .collect()
    }

    /// [`Params::lend`] as constants (no gradient is computed for them).
    fn lend_frozen(&mut self, tape: &mut Tape) -> Vec<Var> {
        self.tensors_mut()
            .into_iter()
            .map(|p| tape.constant(std::mem::replace(p, Mat::new())))
            .collect()
    }

    /// Puts back parameters lent with [`Params::lend`] or [`Params::lend_frozen`], in their
    /// order.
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

/// Clears `tape` and gives each model back the parameters it lent to it ([`Params::lend`] or
/// [`Params::lend_frozen`]; `vars` as they returned them), by [`Tape::clear_returning`].
///
/// # Panics
/// When a model's variables do not match its parameters (a programming error).
#[track_caller]
pub fn give_back<'m>(
    tape: &mut Tape,
    lent: impl IntoIterator<Item = (&'m mut dyn Params, Vec<Var>)>,
) {
    let lent: Vec<_> = lent.into_iter().collect();
    let vars: Vec<Var> = lent.iter().flat_map(|(_, v)| v.iter().copied()).collect();
    let mut values = tape.clear_returning(&vars).into_iter();
    for (model, vars) in lent {
        model.restore(values.by_ref().take(vars.len()).collect());
    }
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
        take_grads(grads, &self.vars)
    }
}

/// The gradient with respect to each of `vars`, moved out of `grads` (no copy); zeros for a
/// variable the loss does not depend on ([`Bound::take_grads`] for variables without their
/// model, e.g. of a model lent to the tape).
pub fn take_grads(grads: &mut Gradients, vars: &[Var]) -> Vec<Mat<f64>> {
    vars.iter()
        .map(|v| grads.take(*v).unwrap_or_else(|| grads.wrt(*v)))
        .collect()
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

/// The Polyak (soft) target update `target <- tau * source + (1 - tau) * target`, in place
/// (see [`crate::polyak_update`]).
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
