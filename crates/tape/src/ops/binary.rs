use faer::Mat;

use crate::ops::{zip_map, Op};
use crate::tape::{accumulate, Tape, Var};

/// Elementwise operations on two matrices of one shape.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Binary {
    Add,
    Sub,
    Mul,
}

impl Tape {
    #[track_caller]
    fn binary(&mut self, kind: Binary, a: Var, b: Var) -> Var {
        let (va, vb) = (&self.nodes[a.0].value, &self.nodes[b.0].value);
        assert!(
            va.nrows() == vb.nrows() && va.ncols() == vb.ncols(),
            "{kind:?}: lhs is {}x{} and rhs is {}x{}",
            va.nrows(),
            va.ncols(),
            vb.nrows(),
            vb.ncols()
        );
        let out = match kind {
            Binary::Add => zip_map(self, va, vb, |x, y| x + y),
            Binary::Sub => zip_map(self, va, vb, |x, y| x - y),
            Binary::Mul => zip_map(self, va, vb, |x, y| x * y),
        };
        self.push(out, Op::Binary(kind, a, b))
    }

    /// Elementwise `a + b`.
    #[track_caller]
    pub fn add(&mut self, a: Var, b: Var) -> Var {
        self.binary(Binary::Add, a, b)
    }

    /// Elementwise `a - b`.
    #[track_caller]
    pub fn sub(&mut self, a: Var, b: Var) -> Var {
        self.binary(Binary::Sub, a, b)
    }

    /// Elementwise (Hadamard) product `a * b`.
    #[track_caller]
    pub fn mul(&mut self, a: Var, b: Var) -> Var {
        self.binary(Binary::Mul, a, b)
    }
}

pub(crate) fn backward(
    tape: &Tape,
    kind: Binary,
    a: Var,
    b: Var,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let (va, vb) = (&tape.nodes[a.0].value, &tape.nodes[b.0].value);
    // The gradient of one side: `other` is the value of the other side (for the product).
    let grad_of = |other: &Mat<f64>, minus: bool| match kind {
        Binary::Add => tape.copy_of(grad.as_ref()),
        Binary::Sub if minus => tape.filled_with(grad.nrows(), grad.ncols(), |i, j| -grad[(i, j)]),
        Binary::Sub => tape.copy_of(grad.as_ref()),
        Binary::Mul => zip_map(tape, grad, other, |g, y| g * y),
    };
    if tape.requires_grad(a) {
        let ga = grad_of(vb, false);
        accumulate(tape, grads, a, ga);
    }
    if tape.requires_grad(b) {
        let gb = grad_of(va, true);
        accumulate(tape, grads, b, gb);
    }
}
