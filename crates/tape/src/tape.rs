use faer::{Mat, MatRef};

use crate::ops::Op;

/// A handle to a value recorded on a [`Tape`]. Cheap to copy; valid for the tape that made it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var(pub(crate) usize);

/// Whether a tape records operations for a backward pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Mode {
    /// Record every operation so that [`Tape::backward`] can run.
    #[default]
    Record,
    /// Compute values only; nothing is recorded and `backward` is not available.
    Inference,
}

pub(crate) struct Node {
    pub(crate) value: Mat<f64>,
    pub(crate) op: Op,
    pub(crate) requires_grad: bool,
}

/// The record of a computation: its values and, in [`Mode::Record`], how to differentiate it.
pub struct Tape {
    pub(crate) nodes: Vec<Node>,
    mode: Mode,
}

impl Default for Tape {
    fn default() -> Self {
        Self::new()
    }
}

impl Tape {
    /// A recording tape.
    pub fn new() -> Self {
        Self {
            nodes: Vec::new(),
            mode: Mode::Record,
        }
    }

    /// A tape that only computes values (for acting and evaluation).
    pub fn inference() -> Self {
        Self {
            nodes: Vec::new(),
            mode: Mode::Inference,
        }
    }

    /// This tape's mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Forgets every recorded value, keeping the allocation for reuse.
    pub fn clear(&mut self) {
        self.nodes.clear();
    }

    /// Number of recorded nodes.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Records a differentiable input (a parameter or a data tensor whose gradient is wanted).
    pub fn leaf(&mut self, value: Mat<f64>) -> Var {
        let requires_grad = self.mode == Mode::Record;
        self.push_node(value, Op::Leaf, requires_grad)
    }

    /// Records a constant: no gradient flows to it.
    pub fn constant(&mut self, value: Mat<f64>) -> Var {
        self.push_node(value, Op::Leaf, false)
    }

    /// The value of a recorded variable.
    #[track_caller]
    pub fn value(&self, var: Var) -> MatRef<'_, f64> {
        self.node(var).value.as_ref()
    }

    /// `(rows, cols)` of a recorded variable.
    #[track_caller]
    pub fn shape(&self, var: Var) -> (usize, usize) {
        let v = &self.node(var).value;
        (v.nrows(), v.ncols())
    }

    /// The single entry of a `1 x 1` variable.
    #[track_caller]
    pub fn scalar(&self, var: Var) -> f64 {
        let v = &self.node(var).value;
        assert!(
            v.nrows() == 1 && v.ncols() == 1,
            "scalar(): expected a 1x1 value, got {}x{}",
            v.nrows(),
            v.ncols()
        );
        v[(0, 0)]
    }

    #[track_caller]
    fn node(&self, var: Var) -> &Node {
        self.nodes.get(var.0).unwrap_or_else(|| {
            panic!(
                "Var({}) is not on this tape ({} nodes)",
                var.0,
                self.nodes.len()
            )
        })
    }

    fn push_node(&mut self, value: Mat<f64>, op: Op, requires_grad: bool) -> Var {
        self.nodes.push(Node {
            value,
            op,
            requires_grad,
        });
        Var(self.nodes.len() - 1)
    }

    /// Records the result of an operation on `inputs`; in inference mode the operation is dropped.
    pub(crate) fn push(&mut self, value: Mat<f64>, op: Op) -> Var {
        let requires_grad =
            self.mode == Mode::Record && op.inputs().iter().any(|v| self.nodes[v.0].requires_grad);
        let op = if requires_grad { op } else { Op::Leaf };
        self.push_node(value, op, requires_grad)
    }

    /// Gradients of the `1 x 1` variable `loss` with respect to every recorded variable.
    #[track_caller]
    pub fn backward(&self, loss: Var) -> Gradients {
        let (r, c) = self.shape(loss);
        assert!(
            r == 1 && c == 1,
            "backward(): the loss must be 1x1, got {r}x{c}; use backward_with for a seed"
        );
        self.backward_with(loss, Mat::from_fn(1, 1, |_, _| 1.0))
    }

    /// Vector-Jacobian product: gradients of `<seed, output>` with respect to every recorded variable.
    #[track_caller]
    pub fn backward_with(&self, output: Var, seed: Mat<f64>) -> Gradients {
        assert!(
            self.mode == Mode::Record,
            "backward(): this tape was made with Tape::inference()"
        );
        let (r, c) = self.shape(output);
        assert!(
            seed.nrows() == r && seed.ncols() == c,
            "backward_with(): seed is {}x{} but the output is {r}x{c}",
            seed.nrows(),
            seed.ncols()
        );
        let mut grads: Vec<Option<Mat<f64>>> = (0..self.nodes.len()).map(|_| None).collect();
        grads[output.0] = Some(seed);
        for i in (0..=output.0).rev() {
            let node = &self.nodes[i];
            if !node.requires_grad || matches!(node.op, Op::Leaf) {
                continue;
            }
            let Some(grad) = grads[i].take() else {
                continue;
            };
            node.op.backward(self, &node.value, &grad, &mut grads);
            grads[i] = Some(grad);
        }
        let shapes = self
            .nodes
            .iter()
            .map(|n| (n.value.nrows(), n.value.ncols()))
            .collect();
        Gradients { grads, shapes }
    }

    pub(crate) fn requires_grad(&self, var: Var) -> bool {
        self.nodes[var.0].requires_grad
    }
}

/// The result of a backward pass.
pub struct Gradients {
    grads: Vec<Option<Mat<f64>>>,
    shapes: Vec<(usize, usize)>,
}

impl Gradients {
    /// `dL/dvar`, or `None` when the loss does not depend on `var`.
    pub fn get(&self, var: Var) -> Option<MatRef<'_, f64>> {
        self.grads
            .get(var.0)
            .and_then(|g| g.as_ref())
            .map(|g| g.as_ref())
    }

    /// `dL/dvar`, zeros of `var`'s shape when the loss does not depend on it.
    #[track_caller]
    pub fn wrt(&self, var: Var) -> Mat<f64> {
        match self.get(var) {
            Some(g) => g.to_owned(),
            None => {
                let (r, c) = self.shapes[var.0];
                Mat::zeros(r, c)
            }
        }
    }

    /// Takes `dL/dvar` out of this result without copying.
    pub fn take(&mut self, var: Var) -> Option<Mat<f64>> {
        self.grads.get_mut(var.0).and_then(Option::take)
    }
}

/// Adds `contribution` to the gradient slot of `var` (a value used several times accumulates).
pub(crate) fn accumulate(grads: &mut [Option<Mat<f64>>], var: Var, contribution: Mat<f64>) {
    match &mut grads[var.0] {
        Some(g) => *g += contribution,
        slot @ None => *slot = Some(contribution),
    }
}
