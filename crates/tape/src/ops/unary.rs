use faer::Mat;

use crate::ops::{grad_times, map, Op};
use crate::tape::{accumulate, Tape, Var};

/// Elementwise functions of one matrix.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Unary {
    Scale(f64),
    Offset(f64),
    Neg,
    Relu,
    Tanh,
    Softplus,
    Sigmoid,
    Abs,
    Exp,
    Square,
    Sin,
    Cos,
    Sqrt,
    Recip,
    Ln,
    Clamp(f64, f64),
}

/// `1 / (1 + e^-x)` as the tape computes it (without overflow), for code that must give a
/// tape's values without one.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

impl Unary {
    // Inlined everywhere, so that a call on a spelled-out variant folds to its one expression.
    #[inline(always)]
    pub(crate) fn forward(self, x: f64) -> f64 {
        match self {
            Unary::Scale(s) => s * x,
            Unary::Offset(c) => x + c,
            Unary::Neg => -x,
            Unary::Relu => x.max(0.0),
            Unary::Tanh => x.tanh(),
            // log(1 + e^x) without overflow.
            Unary::Softplus => x.max(0.0) + (-x.abs()).exp().ln_1p(),
            Unary::Sigmoid => sigmoid(x),
            Unary::Abs => x.abs(),
            Unary::Exp => x.exp(),
            Unary::Square => x * x,
            Unary::Sin => x.sin(),
            Unary::Cos => x.cos(),
            Unary::Sqrt => x.sqrt(),
            Unary::Recip => 1.0 / x,
            Unary::Ln => x.ln(),
            Unary::Clamp(lo, hi) => {
                if x.is_nan() {
                    0.0
                } else {
                    x.clamp(lo, hi)
                }
            }
        }
    }

    /// `dy/dx` from the input `x` and the output `y`.
    #[inline(always)]
    pub(crate) fn derivative(self, x: f64, y: f64) -> f64 {
        match self {
            Unary::Scale(s) => s,
            Unary::Offset(_) => 1.0,
            Unary::Neg => -1.0,
            Unary::Relu => {
                if x > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Unary::Tanh => 1.0 - y * y,
            Unary::Softplus => sigmoid(x),
            Unary::Sigmoid => y * (1.0 - y),
            Unary::Abs => {
                if x > 0.0 {
                    1.0
                } else if x < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Unary::Exp => y,
            Unary::Square => 2.0 * x,
            Unary::Sin => x.cos(),
            Unary::Cos => -x.sin(),
            Unary::Sqrt => 0.5 / y,
            Unary::Recip => -y * y,
            Unary::Ln => 1.0 / x,
            Unary::Clamp(lo, hi) => {
                if x > lo && x < hi {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

impl Tape {
    fn unary(&mut self, kind: Unary, a: Var) -> Var {
        let x = &self.nodes[a.0].value;
        // The cheap kinds get a loop of their own, each with its variant spelled out so that
        // `forward` folds to one expression and the loop vectorises; the rest share one loop.
        let out = match kind {
            Unary::Scale(s) => map(self, x, |v| Unary::Scale(s).forward(v)),
            Unary::Offset(c) => map(self, x, |v| Unary::Offset(c).forward(v)),
            Unary::Neg => map(self, x, |v| Unary::Neg.forward(v)),
            Unary::Relu => map(self, x, |v| Unary::Relu.forward(v)),
            Unary::Abs => map(self, x, |v| Unary::Abs.forward(v)),
            Unary::Square => map(self, x, |v| Unary::Square.forward(v)),
            Unary::Clamp(lo, hi) => map(self, x, |v| Unary::Clamp(lo, hi).forward(v)),
            _ => map(self, x, |v| kind.forward(v)),
        };
        self.push(out, Op::Unary(kind, a))
    }

    /// `s * a`.
    pub fn scale(&mut self, a: Var, s: f64) -> Var {
        self.unary(Unary::Scale(s), a)
    }
    /// `a + c` for a constant `c` in every entry.
    pub fn offset(&mut self, a: Var, c: f64) -> Var {
        self.unary(Unary::Offset(c), a)
    }
    /// `-a`.
    pub fn neg(&mut self, a: Var) -> Var {
        self.unary(Unary::Neg, a)
    }
    /// `max(a, 0)`; its derivative at 0 is taken as 0.
    pub fn relu(&mut self, a: Var) -> Var {
        self.unary(Unary::Relu, a)
    }
    /// `tanh(a)`.
    pub fn tanh(&mut self, a: Var) -> Var {
        self.unary(Unary::Tanh, a)
    }
    /// `log(1 + exp(a))`, computed without overflow.
    pub fn softplus(&mut self, a: Var) -> Var {
        self.unary(Unary::Softplus, a)
    }
    /// `1 / (1 + exp(-a))`.
    pub fn sigmoid(&mut self, a: Var) -> Var {
        self.unary(Unary::Sigmoid, a)
    }
    /// `|a|`; its derivative at 0 is taken as 0.
    pub fn abs(&mut self, a: Var) -> Var {
        self.unary(Unary::Abs, a)
    }
    /// `exp(a)`.
    pub fn exp(&mut self, a: Var) -> Var {
        self.unary(Unary::Exp, a)
    }
    /// `a^2`.
    pub fn square(&mut self, a: Var) -> Var {
        self.unary(Unary::Square, a)
    }
    /// `sin(a)`.
    pub fn sin(&mut self, a: Var) -> Var {
        self.unary(Unary::Sin, a)
    }
    /// `cos(a)`.
    pub fn cos(&mut self, a: Var) -> Var {
        self.unary(Unary::Cos, a)
    }
    /// `sqrt(a)`.
    pub fn sqrt(&mut self, a: Var) -> Var {
        self.unary(Unary::Sqrt, a)
    }
    /// `1 / a`.
    pub fn recip(&mut self, a: Var) -> Var {
        self.unary(Unary::Recip, a)
    }
    /// `ln(a)`.
    pub fn ln(&mut self, a: Var) -> Var {
        self.unary(Unary::Ln, a)
    }
    /// `a` clamped to `[lo, hi]` (a NaN becomes 0); the derivative is 1 strictly inside, 0 outside.
    pub fn clamp(&mut self, a: Var, lo: f64, hi: f64) -> Var {
        self.unary(Unary::Clamp(lo, hi), a)
    }
}

pub(crate) fn backward(
    tape: &Tape,
    kind: Unary,
    a: Var,
    out: &Mat<f64>,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let x = &tape.nodes[a.0].value;
    // One pass: g * dy/dx, entry by entry; the cheap kinds with their variant spelled out, as in
    // the forward pass.
    let mut g = tape.buffer(x.nrows(), x.ncols());
    match kind {
        Unary::Scale(s) => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Scale(s).derivative(x, y)
        }),
        Unary::Offset(c) => {
            grad_times(&mut g, None, x, out, grad, |x, y| {
                Unary::Offset(c).derivative(x, y)
            });
        }
        Unary::Neg => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Neg.derivative(x, y)
        }),
        Unary::Relu => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Relu.derivative(x, y)
        }),
        Unary::Abs => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Abs.derivative(x, y)
        }),
        Unary::Square => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Square.derivative(x, y)
        }),
        Unary::Sigmoid => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Sigmoid.derivative(x, y)
        }),
        Unary::Tanh => grad_times(&mut g, None, x, out, grad, |x, y| {
            Unary::Tanh.derivative(x, y)
        }),
        Unary::Clamp(lo, hi) => {
            grad_times(&mut g, None, x, out, grad, |x, y| {
                Unary::Clamp(lo, hi).derivative(x, y)
            });
        }
        _ => grad_times(&mut g, None, x, out, grad, |x, y| kind.derivative(x, y)),
    }
    accumulate(tape, grads, a, g);
}
