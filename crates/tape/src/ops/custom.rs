use faer::{Mat, MatRef};

use crate::ops::Op;
use crate::tape::{accumulate, Tape, Var};

/// An operation that brings its own forward and vector-Jacobian product, such as a QP layer or
/// a dynamics step. The struct carries whatever state its backward needs (solutions, Jacobians),
/// filled in by `forward`.
pub trait CustomOp: Send {
    /// A short name for messages.
    fn name(&self) -> &str;

    /// Computes the output from the input values, keeping what backward will need.
    fn forward(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64>;

    /// [`CustomOp::forward`] for a node no gradient will pass through (on an inference tape, or
    /// when every input is a constant): the op may skip what only `backward` needs, such as its
    /// Jacobians. It must return the same values as `forward`, bit for bit. The default calls
    /// `forward`.
    fn forward_values(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        self.forward(inputs)
    }

    /// Given `grad_output = dL/d(output)`, returns `dL/d(input)` for each input in order (same
    /// shapes as the inputs), or `None` for an input the output does not depend on.
    fn backward(
        &self,
        inputs: &[MatRef<'_, f64>],
        output: MatRef<'_, f64>,
        grad_output: MatRef<'_, f64>,
    ) -> Vec<Option<Mat<f64>>>;
}

impl Tape {
    /// Applies a custom operation to `inputs` and records it. When no gradient can pass through
    /// the node (see [`CustomOp::forward_values`]), only its values are computed.
    #[track_caller]
    pub fn custom(&mut self, mut op: Box<dyn CustomOp>, inputs: &[Var]) -> Var {
        let values: Vec<MatRef<'_, f64>> = inputs.iter().map(|v| self.value(*v)).collect();
        // On an inference tape no node requires a gradient.
        let out = if inputs.iter().any(|v| self.requires_grad(*v)) {
            op.forward(&values)
        } else {
            op.forward_values(&values)
        };
        self.push(out, Op::Custom(op, inputs.to_vec()))
    }
}

#[track_caller]
pub(crate) fn backward(
    tape: &Tape,
    op: &dyn CustomOp,
    inputs: &[Var],
    out: &Mat<f64>,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let values: Vec<MatRef<'_, f64>> = inputs.iter().map(|v| tape.value(*v)).collect();
    let input_grads = op.backward(&values, out.as_ref(), grad.as_ref());
    assert!(
        input_grads.len() == inputs.len(),
        "custom op {}: backward returned {} gradients for {} inputs",
        op.name(),
        input_grads.len(),
        inputs.len()
    );
    for (k, (var, g)) in inputs.iter().zip(input_grads).enumerate() {
        let Some(g) = g else { continue };
        let (r, c) = tape.shape(*var);
        assert!(
            g.nrows() == r && g.ncols() == c,
            "custom op {}: gradient of input {k} is {}x{} but the input is {r}x{c}",
            op.name(),
            g.nrows(),
            g.ncols()
        );
        if tape.requires_grad(*var) {
            accumulate(tape, grads, *var, g);
        }
    }
}
