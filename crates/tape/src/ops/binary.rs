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
            Binary::Add => zip_map(va, vb, |x, y| x + y),
            Binary::Sub => zip_map(va, vb, |x, y| x - y),
            Binary::Mul => zip_map(va, vb, |x, y| x * y),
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
    let (ga, gb) = match kind {
        Binary::Add => (grad.clone(), grad.clone()),
        Binary::Sub => (grad.clone(), -grad),
        Binary::Mul => (
            zip_map(grad, vb, |g, y| g * y),
            zip_map(grad, va, |g, x| g * x),
        ),
    };
    if tape.requires_grad(a) {
        accumulate(grads, a, ga);
    }
    if tape.requires_grad(b) {
        accumulate(grads, b, gb);
    }
}
