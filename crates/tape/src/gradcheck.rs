use faer::Mat;

use crate::tape::{Tape, Var};

/// The outcome of [`check_gradients`]: the largest disagreement between the tape's gradient and
/// central finite differences, over all entries of all inputs, and for each input.
#[derive(Clone, Debug, PartialEq)]
pub struct GradCheck {
    /// Largest `|analytic - numeric|`.
    pub max_abs_error: f64,
    /// Largest `|analytic - numeric| / max(1, |numeric|)`.
    pub max_rel_error: f64,
    /// Each input's largest error and largest numeric gradient, in the order of the inputs.
    pub inputs: Vec<InputCheck>,
}

/// One input of [`check_gradients`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputCheck {
    /// Largest `|analytic - numeric|` over the input's entries.
    pub max_abs_error: f64,
    /// Largest `|numeric|` over the input's entries: how large its gradient is.
    pub max_abs_numeric: f64,
}

impl GradCheck {
    /// The inputs `range` taken together: their largest error divided by their largest numeric
    /// gradient (infinite when every numeric gradient there is zero but an error is not; 0 when
    /// both are), and that largest gradient. Unlike [`GradCheck::max_rel_error`], a gradient
    /// cannot pass by being small: an analytic gradient of zero where the numeric one is not
    /// gives 1.
    pub fn scaled_error(&self, range: std::ops::Range<usize>) -> (f64, f64) {
        let (err, largest) = self.inputs[range]
            .iter()
            .fold((0.0f64, 0.0f64), |(e, l), c| {
                (e.max(c.max_abs_error), l.max(c.max_abs_numeric))
            });
        let scaled = if err == 0.0 { 0.0 } else { err / largest };
        (scaled, largest)
    }
}

/// Compares the tape's gradient of a scalar function of `inputs` with central finite differences
/// of step `eps`. `build` records the function on the tape given the input variables and returns
/// the `1 x 1` output.
pub fn check_gradients(
    inputs: &[Mat<f64>],
    eps: f64,
    build: impl Fn(&mut Tape, &[Var]) -> Var,
) -> GradCheck {
    let eval = |values: &[Mat<f64>]| {
        let mut tape = Tape::inference();
        let vars: Vec<Var> = values.iter().map(|v| tape.leaf(v.clone())).collect();
        let out = build(&mut tape, &vars);
        tape.scalar(out)
    };
    let mut tape = Tape::new();
    let vars: Vec<Var> = inputs.iter().map(|v| tape.leaf(v.clone())).collect();
    let out = build(&mut tape, &vars);
    let grads = tape.backward(out);
    let mut check = GradCheck {
        max_abs_error: 0.0,
        max_rel_error: 0.0,
        inputs: Vec::with_capacity(inputs.len()),
    };
    let mut values = inputs.to_vec();
    for (k, var) in vars.iter().enumerate() {
        let analytic = grads.wrt(*var);
        let mut this = InputCheck {
            max_abs_error: 0.0,
            max_abs_numeric: 0.0,
        };
        for j in 0..inputs[k].ncols() {
            for i in 0..inputs[k].nrows() {
                let x = inputs[k][(i, j)];
                values[k][(i, j)] = x + eps;
                let up = eval(&values);
                values[k][(i, j)] = x - eps;
                let down = eval(&values);
                values[k][(i, j)] = x;
                let numeric = (up - down) / (2.0 * eps);
                let err = (analytic[(i, j)] - numeric).abs();
                check.max_abs_error = check.max_abs_error.max(err);
                check.max_rel_error = check.max_rel_error.max(err / numeric.abs().max(1.0));
                this.max_abs_error = this.max_abs_error.max(err);
                this.max_abs_numeric = this.max_abs_numeric.max(numeric.abs());
            }
        }
        check.inputs.push(this);
    }
    check
}
