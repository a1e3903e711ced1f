use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use crate::ops::Op;
use crate::products::{Factor, Products, Source, F32_MIN_MACS};
use crate::tape::{accumulate, Tape, Var};

impl Tape {
    /// Matrix product `a b`.
    #[track_caller]
    pub fn matmul(&mut self, a: Var, b: Var) -> Var {
        let (va, vb) = (&self.nodes[a.0].value, &self.nodes[b.0].value);
        assert!(
            va.ncols() == vb.nrows(),
            "matmul: lhs is {}x{} and rhs is {}x{}",
            va.nrows(),
            va.ncols(),
            vb.nrows(),
            vb.ncols()
        );
        let out = product(
            self,
            Factor::of(va.as_ref(), Source::Node(a.0)),
            Factor::of(vb.as_ref(), Source::Node(b.0)),
        );
        self.push(out, Op::MatMul(a, b))
    }
}

/// `a b` in a recycled matrix (`Accum::Replace` overwrites the destination: no zeroing needed).
pub(crate) fn product(tape: &Tape, a: Factor<'_>, b: Factor<'_>) -> Mat<f64> {
    let mut out = tape.buffer(a.m.nrows(), b.m.ncols());
    gemm(tape, out.as_mut(), a, b);
    out
}

/// `dst = a b` (faer, on this thread) in the tape's precision of products, leaving the vector
/// registers clean ([`crate::vector_state`]). In `f32`, a factor whose values are known
/// ([`Factor::of`]) is rounded once for all its products.
fn gemm(tape: &Tape, dst: MatMut<'_, f64>, a: Factor<'_>, b: Factor<'_>) {
    let macs = a.m.nrows() * a.m.ncols() * b.m.ncols();
    match tape.products() {
        Products::F32 if macs >= F32_MIN_MACS => {
            crate::products::note(a.m, b.m, true);
            tape.scratch32.product(dst, a, b);
            crate::vector_state::after_product();
        }
        _ => product_f64(dst, a.m, b.m),
    }
}

/// `dst = a b` as a tape's `f64` products compute it (faer, on this thread), for code that must
/// give a tape's values without one.
pub fn product_f64(dst: MatMut<'_, f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    crate::products::note(a, b, false);
    matmul(dst, Accum::Replace, a, b, 1.0, Par::Seq);
    crate::vector_state::after_product();
}

/// `dA = dC B^T`, `dB = A^T dC`.
pub(crate) fn backward(
    tape: &Tape,
    a: Var,
    b: Var,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let (va, vb) = (&tape.nodes[a.0].value, &tape.nodes[b.0].value);
    let g = Factor::of(grad.as_ref(), Source::Grad);
    if tape.requires_grad(a) {
        let mut ga = tape.buffer(va.nrows(), va.ncols());
        let vb_t = Factor::of(vb.transpose(), Source::Node(b.0));
        gemm(tape, ga.as_mut(), g, vb_t);
        accumulate(tape, grads, a, ga);
    }
    if tape.requires_grad(b) {
        let mut gb = tape.buffer(vb.nrows(), vb.ncols());
        let va_t = Factor::of(va.transpose(), Source::Node(a.0));
        gemm(tape, gb.as_mut(), va_t, g);
        accumulate(tape, grads, b, gb);
    }
    if tape.products() == Products::F32 {
        tape.scratch32.forget_grad(grad.as_ref());
    }
}
