//! The fused layer `act(W x + b)`: one node instead of three (product, bias, activation), one
//! pass over the output for bias and activation, and a hand-written backward. Its values and
//! gradients are bit for bit those of `matmul`, `add_col` and the activation recorded apart.

use faer::{Mat, MatRef};

use crate::ops::unary::Unary;
use crate::ops::{broadcast, grad_times, matmul, Op};
use crate::products::{Factor, Source};
use crate::tape::{accumulate, Tape, Var};

/// The activation of [`Tape::affine`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// `W x + b`.
    Identity,
    /// `max(., 0)`.
    Relu,
    /// `tanh`.
    Tanh,
    /// `log(1 + e^.)`.
    Softplus,
    /// `1 / (1 + e^-.)`.
    Sigmoid,
}

impl Activation {
    pub(crate) fn unary(self) -> Option<Unary> {
        match self {
            Activation::Identity => None,
            Activation::Relu => Some(Unary::Relu),
            Activation::Tanh => Some(Unary::Tanh),
            Activation::Softplus => Some(Unary::Softplus),
            Activation::Sigmoid => Some(Unary::Sigmoid),
        }
    }
}

/// What the backward of one layer needs besides its inputs: the activation and the
/// pre-activation `W x + b` (empty without an activation).
pub(crate) struct Affine {
    pub(crate) w: Var,
    pub(crate) x: Var,
    pub(crate) b: Var,
    act: Option<Unary>,
    pub(crate) pre: Mat<f64>,
}

impl Tape {
    /// The layer `act(W x + b)` as one node: `w` is `out x in`, `x` is `in x batch`, `b` is
    /// `out x 1` (added to every column).
    #[track_caller]
    pub fn affine(&mut self, w: Var, x: Var, b: Var, act: Activation) -> Var {
        let (vw, vx, vb) = (
            self.nodes[w.0].value.as_ref(),
            self.nodes[x.0].value.as_ref(),
            self.nodes[b.0].value.as_ref(),
        );
        let (out, pre) = self.layer(
            Factor::of(vw, Source::Node(w.0)),
            Factor::of(vx, Source::Node(x.0)),
            vb,
            act,
        );
        let act = act.unary();
        self.push(out, Op::Affine(Affine { w, x, b, act, pre }))
    }

    /// [`Tape::affine`] with constant weights `w` and bias `b`, read where they are: no
    /// gradient reaches them. When `x` carries no gradient either (always on an inference
    /// tape), nothing is copied and the layer is a constant of the tape; otherwise `w` and `b`
    /// are recorded as constants first (the backward to `x` needs `w`). The values are those of
    /// [`Tape::affine`].
    #[track_caller]
    pub fn affine_frozen(
        &mut self,
        w: MatRef<'_, f64>,
        x: Var,
        b: MatRef<'_, f64>,
        act: Activation,
    ) -> Var {
        if self.requires_grad(x) {
            let (w, b) = (self.constant_from(w), self.constant_from(b));
            return self.affine(w, x, b, act);
        }
        let vx = Factor::of(self.nodes[x.0].value.as_ref(), Source::Node(x.0));
        let (out, pre) = self.layer(Factor::plain(w), vx, b, act);
        self.give(pre);
        self.constant(out)
    }

    /// `act(W x + b)` and, with an activation, the pre-activation `W x + b` (else empty).
    #[track_caller]
    fn layer(
        &self,
        w: Factor<'_>,
        x: Factor<'_>,
        vb: MatRef<'_, f64>,
        act: Activation,
    ) -> (Mat<f64>, Mat<f64>) {
        let (vw, vx) = (w.m, x.m);
        assert!(
            vw.ncols() == vx.nrows() && vb.nrows() == vw.nrows() && vb.ncols() == 1,
            "affine: W is {}x{}, x is {}x{} and b is {}x{} (want W out x in, x in x batch, b out x 1)",
            vw.nrows(),
            vw.ncols(),
            vx.nrows(),
            vx.ncols(),
            vb.nrows(),
            vb.ncols()
        );
        let (r, c) = (vw.nrows(), vx.ncols());
        let mut pre = matmul::product(self, w, x);
        let strided;
        let bias = match vb.col(0).try_as_col_major() {
            Some(bias) => bias.as_slice(),
            None => {
                strided = vb.col(0).iter().copied().collect::<Vec<f64>>();
                &strided
            }
        };
        // Without an activation the output is the pre-activation, and the backward needs neither.
        match act.unary() {
            None => {
                add_bias(&mut pre, bias, None, |p| p);
                (pre, Mat::new())
            }
            Some(kind) => {
                let mut out = self.buffer(r, c);
                // The bias and the activation in one pass; relu gets its own loop, its variant
                // spelled out so that `Unary::forward` folds to one expression.
                match kind {
                    Unary::Relu => {
                        add_bias(&mut pre, bias, Some(&mut out), |p| Unary::Relu.forward(p))
                    }
                    _ => add_bias(&mut pre, bias, Some(&mut out), |p| kind.forward(p)),
                }
                (out, pre)
            }
        }
    }
}

/// `g_pre = g act'(pre)`, then `db = sum_j g_pre`, `dW = g_pre x^T`, `dx = W^T g_pre`, sent in
/// the order the three separate nodes send them (bias, then W, then x).
pub(crate) fn backward(
    tape: &Tape,
    layer: &Affine,
    out: &Mat<f64>,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let (r, c) = (grad.nrows(), grad.ncols());
    let wants_b = tape.requires_grad(layer.b);
    let (g_act, gb) = match layer.act {
        None => (None, wants_b.then(|| broadcast::row_sums(tape, grad))),
        Some(kind) => {
            let mut g = tape.buffer(r, c);
            // The bias gradient, when wanted, is summed in the pass that makes g_pre (in the
            // order of `broadcast::row_sums`: from -0.0, column after column).
            let mut gb = wants_b.then(|| {
                let mut sums = tape.buffer(r, 1);
                sums.fill(-0.0);
                sums
            });
            let sums = gb.as_mut().map(|s| s.col_as_slice_mut(0));
            let pre = &layer.pre;
            // The common activations with their variant spelled out, so that
            // `Unary::derivative` folds to one expression (as in `unary`).
            match kind {
                Unary::Relu => grad_times(&mut g, sums, pre, out, grad, |p, y| {
                    Unary::Relu.derivative(p, y)
                }),
                Unary::Tanh => grad_times(&mut g, sums, pre, out, grad, |p, y| {
                    Unary::Tanh.derivative(p, y)
                }),
                _ => grad_times(&mut g, sums, pre, out, grad, |p, y| kind.derivative(p, y)),
            }
            (Some(g), gb)
        }
    };
    let g_pre = g_act.as_ref().unwrap_or(grad);
    if let Some(sums) = gb {
        accumulate(tape, grads, layer.b, sums);
    }
    // dW = g_pre x^T, dx = W^T g_pre, as the product node sends them.
    matmul::backward(tape, layer.w, layer.x, g_pre, grads);
    if let Some(g) = g_act {
        tape.give(g);
    }
}

/// `pre += bias` in every column and, with `out`, `out = f(pre)` on each finished column while
/// it is still in cache; at the CPU's vector width (pulp's run-time dispatch; IEEE arithmetic,
/// so the bits of the plain loop).
fn add_bias(pre: &mut Mat<f64>, bias: &[f64], out: Option<&mut Mat<f64>>, f: impl Fn(f64) -> f64) {
    pulp::Arch::new().dispatch(BiasThen { pre, bias, out, f });
}

/// [`add_bias`]'s loops as a [`pulp::WithSimd`] operation.
struct BiasThen<'a, F> {
    pre: &'a mut Mat<f64>,
    bias: &'a [f64],
    out: Option<&'a mut Mat<f64>>,
    f: F,
}

impl<F: Fn(f64) -> f64> pulp::WithSimd for BiasThen<'_, F> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self {
            pre,
            bias,
            mut out,
            f,
        } = self;
        for j in 0..pre.ncols() {
            let col = pre.col_as_slice_mut(j);
            for (p, b) in col.iter_mut().zip(bias) {
                *p += b;
            }
            if let Some(out) = out.as_deref_mut() {
                for (o, p) in out.col_as_slice_mut(j).iter_mut().zip(col.iter()) {
                    *o = f(*p);
                }
            }
        }
    }
}
