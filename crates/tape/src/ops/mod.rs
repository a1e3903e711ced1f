//! The recorded operations. Each module holds one family: its `Tape` methods (forward), its
//! backward, and its gradient tests.

pub(crate) mod affine;
pub(crate) mod binary;
pub(crate) mod broadcast;
pub(crate) mod custom;
pub(crate) mod matmul;
pub(crate) mod mlp;
pub(crate) mod reduce;
pub(crate) mod shape;
pub(crate) mod unary;

use faer::Mat;

use crate::tape::{Tape, Var};

/// A recorded operation: which inputs it read and which rule sends the gradient back.
pub(crate) enum Op {
    Leaf,
    MatMul(Var, Var),
    Binary(binary::Binary, Var, Var),
    Broadcast(broadcast::Broadcast, Var, Var),
    Unary(unary::Unary, Var),
    Reduce(reduce::Reduce, Var),
    Shape(shape::Shape),
    Custom(Box<dyn custom::CustomOp>, Vec<Var>),
    Affine(affine::Affine),
    Mlp(mlp::Network),
}

impl Op {
    /// A matrix the operation keeps for its backward pass (the fused layer's pre-activation),
    /// to be recycled with the node's value; the `f32` matrices of a network go to `scratch`'s
    /// spare `f32` memory.
    pub(crate) fn into_kept(self, scratch: &crate::products::Scratch32) -> Option<Mat<f64>> {
        match self {
            Op::Affine(layer) => Some(layer.pre),
            Op::Mlp(net) => {
                scratch.release(net.slot());
                None
            }
            _ => None,
        }
    }

    /// Whether any input satisfies `f` (without collecting them).
    pub(crate) fn any_input(&self, mut f: impl FnMut(Var) -> bool) -> bool {
        match self {
            Op::Leaf => false,
            Op::MatMul(a, b) | Op::Binary(_, a, b) | Op::Broadcast(_, a, b) => f(*a) || f(*b),
            Op::Unary(_, a) | Op::Reduce(_, a) => f(*a),
            Op::Shape(s) => s.any_input(f),
            Op::Custom(_, inputs) => inputs.iter().any(|v| f(*v)),
            Op::Affine(l) => f(l.w) || f(l.x) || f(l.b),
            Op::Mlp(net) => net.any_input(f),
        }
    }

    /// Sends `grad` (the gradient of this node's output) back to its inputs.
    pub(crate) fn backward(
        &self,
        tape: &Tape,
        out: &Mat<f64>,
        grad: &Mat<f64>,
        grads: &mut [Option<Mat<f64>>],
    ) {
        match self {
            Op::Leaf => {}
            Op::MatMul(a, b) => matmul::backward(tape, *a, *b, grad, grads),
            Op::Binary(kind, a, b) => binary::backward(tape, *kind, *a, *b, grad, grads),
            Op::Broadcast(kind, a, b) => broadcast::backward(tape, *kind, *a, *b, grad, grads),
            Op::Unary(kind, a) => unary::backward(tape, *kind, *a, out, grad, grads),
            Op::Reduce(kind, a) => reduce::backward(tape, *kind, *a, grad, grads),
            Op::Shape(s) => s.backward(tape, grad, grads),
            Op::Custom(op, inputs) => custom::backward(tape, op.as_ref(), inputs, out, grad, grads),
            Op::Affine(l) => affine::backward(tape, l, out, grad, grads),
            Op::Mlp(net) => mlp::backward(tape, net, grad, grads),
        }
    }
}

/// Elementwise map into a new matrix of the same shape.
pub(crate) fn map(tape: &Tape, x: &Mat<f64>, f: impl Fn(f64) -> f64) -> Mat<f64> {
    let mut out = tape.buffer(x.nrows(), x.ncols());
    for j in 0..x.ncols() {
        for (o, v) in out.col_as_slice_mut(j).iter_mut().zip(x.col_as_slice(j)) {
            *o = f(*v);
        }
    }
    out
}

/// `g = grad * d(x, y)` entry by entry, for an elementwise function with input `x` and output
/// `y`; with `sums`, each finished column of `g` is also added into it (the order of
/// `broadcast::row_sums`), while it is in cache. At the CPU's vector width (pulp's run-time
/// dispatch; IEEE arithmetic, so the bits of the plain loop).
pub(crate) fn grad_times(
    g: &mut Mat<f64>,
    sums: Option<&mut [f64]>,
    x: &Mat<f64>,
    y: &Mat<f64>,
    grad: &Mat<f64>,
    d: impl Fn(f64, f64) -> f64,
) {
    pulp::Arch::new().dispatch(GradTimes {
        g,
        sums,
        x,
        y,
        grad,
        d,
    });
}

/// [`grad_times`]' loops as a [`pulp::WithSimd`] operation.
struct GradTimes<'a, D> {
    g: &'a mut Mat<f64>,
    sums: Option<&'a mut [f64]>,
    x: &'a Mat<f64>,
    y: &'a Mat<f64>,
    grad: &'a Mat<f64>,
    d: D,
}

impl<D: Fn(f64, f64) -> f64> pulp::WithSimd for GradTimes<'_, D> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self {
            g,
            mut sums,
            x,
            y,
            grad,
            d,
        } = self;
        for j in 0..grad.ncols() {
            let (xs, ys, gs) = (x.col_as_slice(j), y.col_as_slice(j), grad.col_as_slice(j));
            let col = g.col_as_slice_mut(j);
            for (((o, x), y), g) in col.iter_mut().zip(xs).zip(ys).zip(gs) {
                *o = g * d(*x, *y);
            }
            if let Some(s) = sums.as_deref_mut() {
                for (s, v) in s.iter_mut().zip(col.iter()) {
                    *s += v;
                }
            }
        }
    }
}

/// Elementwise combination of two matrices of the same shape.
pub(crate) fn zip_map(
    tape: &Tape,
    a: &Mat<f64>,
    b: &Mat<f64>,
    f: impl Fn(f64, f64) -> f64,
) -> Mat<f64> {
    let mut out = tape.buffer(a.nrows(), a.ncols());
    for j in 0..a.ncols() {
        let (ca, cb) = (a.col_as_slice(j), b.col_as_slice(j));
        for ((o, x), y) in out.col_as_slice_mut(j).iter_mut().zip(ca).zip(cb) {
            *o = f(*x, *y);
        }
    }
    out
}
