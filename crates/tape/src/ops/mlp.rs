//! A whole network `W_L s(... s(W_1 x + b_1) ...) + b_L` as one node whose values stay `f32`
//! from its input to its output: with [`Products::F32`] and a batch wide enough for `f32`
//! products, the input is rounded once, every layer's product, bias and activation run in
//! `f32`, and only the output is widened; the backward pass runs in `f32` from the output's
//! gradient to the input's, widening only the parameters' and the input's gradients. Otherwise
//! (in `f64`, or on a narrow batch) it records the layers one by one with [`Tape::affine`], the
//! values and gradients of the layers recorded apart.

use faer::{Mat, MatMut, MatRef};

use crate::ops::affine::Activation;
use crate::ops::unary::Unary;
use crate::ops::Op;
use crate::products::{per_layer, NetworkMats, MAX_LAYERS};
use crate::products::{Factor, Products, Source, F32_MIN_MACS};
use crate::tape::{accumulate, Tape, Var};

/// What the backward pass of an `f32` network needs: its parameters (the first `2 * layers`),
/// its input, the hidden activation, and where the tape holds its `f32` matrices.
pub(crate) struct Network {
    params: [Var; 2 * MAX_LAYERS],
    layers: u32,
    slot: u32,
    x: Var,
    act: Unary,
}

impl Network {
    /// Where the tape holds the node's `f32` matrices.
    pub(crate) fn slot(&self) -> usize {
        self.slot as usize
    }

    /// Whether any input satisfies `f`.
    pub(crate) fn any_input(&self, mut f: impl FnMut(Var) -> bool) -> bool {
        f(self.x)
            || self.params[..2 * self.layers as usize]
                .iter()
                .any(|v| f(*v))
    }
}

impl Tape {
    /// The network `W_L s(... s(W_1 x + b_1) ...) + b_L` on the parameters `params`
    /// (`[W_1, b_1, W_2, b_2, ...]`, `W_k` of shape `out x in`, `b_k` of shape `out x 1`) and the
    /// input `x` (`in x batch`), with the activation `hidden` on every layer but the last
    /// (linear). With [`Products::F32`] and a layer product of at least [`F32_MIN_MACS`]
    /// multiply-adds it is one node computed in `f32` throughout (see the module's notes);
    /// otherwise the layers are recorded apart, as [`Tape::affine`] records them.
    #[track_caller]
    pub fn mlp(&mut self, params: &[Var], x: Var, hidden: Activation) -> Var {
        let n = params.len();
        check_count(n);
        // The parameters' values on the stack (a deeper network takes the layer path).
        let values: Option<[MatRef<'_, f64>; 2 * MAX_LAYERS]> = (n <= 2 * MAX_LAYERS)
            .then(|| std::array::from_fn(|k| self.value(params[k.min(n - 1)])));
        let act = values.and_then(|v| self.f32_network(&v[..n], x, hidden));
        let (Some(act), Some(values)) = (act, values) else {
            return self.layer_by_layer(n / 2, x, hidden, |tape, k, h, act| {
                tape.affine(params[2 * k], h, params[2 * k + 1], act)
            });
        };
        let weights = |k: usize| Factor::of(values[2 * k], Source::Node(params[2 * k].0));
        let (out, kept) = forward32(self, &values[..n], weights, x, act);
        let mut vars = [x; 2 * MAX_LAYERS];
        vars[..n].copy_from_slice(params);
        let network = Network {
            params: vars,
            layers: (n / 2) as u32,
            slot: self.scratch32.hold(kept) as u32,
            x,
            act,
        };
        self.push(out, Op::Mlp(network))
    }

    /// [`Tape::mlp`] with constant parameters read where they are: no gradient reaches them.
    /// When `x` carries no gradient (always on an inference tape) nothing is recorded and no
    /// parameter is copied; otherwise the parameters are recorded as constants first (the
    /// backward to `x` needs the weights). The values are those of [`Tape::mlp`].
    #[track_caller]
    pub fn mlp_frozen(&mut self, params: &[MatRef<'_, f64>], x: Var, hidden: Activation) -> Var {
        let n = params.len();
        check_count(n);
        if self.requires_grad(x) && n <= 2 * MAX_LAYERS {
            let mut vars = [x; 2 * MAX_LAYERS];
            for (v, p) in vars.iter_mut().zip(params) {
                *v = self.constant_from(*p);
            }
            return self.mlp(&vars[..n], x, hidden);
        }
        let act = (n <= 2 * MAX_LAYERS)
            .then(|| self.f32_network(params, x, hidden))
            .flatten();
        let Some(act) = act else {
            return self.layer_by_layer(params.len() / 2, x, hidden, |tape, k, h, act| {
                tape.affine_frozen(params[2 * k], h, params[2 * k + 1], act)
            });
        };
        let (out, mut kept) = forward32(self, params, |k| Factor::plain(params[2 * k]), x, act);
        for m in kept.take_all() {
            self.scratch32.keep_spare(m);
        }
        self.constant(out)
    }

    /// The hidden activation as the `f32` network computes it, when this network is computed
    /// in `f32`: with [`Products::F32`] and a layer product of at least [`F32_MIN_MACS`]
    /// multiply-adds on this batch.
    #[track_caller]
    fn f32_network(&self, params: &[MatRef<'_, f64>], x: Var, hidden: Activation) -> Option<Unary> {
        check_shapes(params, self.shape(x));
        let batch = self.shape(x).1;
        let widest = (0..params.len() / 2)
            .map(|k| params[2 * k].nrows() * params[2 * k].ncols() * batch)
            .max()
            .unwrap_or(0);
        // A bias given as a strided view (not a column of its own) takes the layer path.
        let contiguous = (0..params.len() / 2).all(|k| {
            let b = params[2 * k + 1];
            b.col(0).try_as_col_major().is_some()
        });
        let wide = self.products() == Products::F32 && widest >= F32_MIN_MACS && contiguous;
        // Identity has no unary: a network without hidden activation has a placeholder.
        wide.then(|| hidden.unary().unwrap_or(Unary::Scale(1.0)))
    }

    /// `layer(tape, k, h, act)` for every layer `k` of `layers` in turn from `h = x`, with the
    /// hidden activation on all layers but the last (linear).
    fn layer_by_layer(
        &mut self,
        layers: usize,
        x: Var,
        hidden: Activation,
        mut layer: impl FnMut(&mut Tape, usize, Var, Activation) -> Var,
    ) -> Var {
        (0..layers).fold(x, |h, k| {
            let act = if k + 1 < layers {
                hidden
            } else {
                Activation::Identity
            };
            layer(self, k, h, act)
        })
    }
}

/// Panics unless there are `[W_1, b_1, ...]`: a positive, even count (a programming error).
#[track_caller]
fn check_count(n: usize) {
    assert!(
        n > 0 && n.is_multiple_of(2),
        "mlp: want [W_1, b_1, ...], got {n} parameters"
    );
}

/// Panics naming the mismatch when `params` are not `[W_1, b_1, ...]` chained from an input of
/// `rows` rows: a programming error.
#[track_caller]
fn check_shapes(params: &[MatRef<'_, f64>], (rows, _): (usize, usize)) {
    let mut width = rows;
    for (k, pair) in params.chunks(2).enumerate() {
        let (w, b) = (pair[0], pair[1]);
        assert!(
            w.ncols() == width && b.nrows() == w.nrows() && b.ncols() == 1,
            "mlp: layer {k} has W {}x{} and b {}x{} on an input of {width} rows",
            w.nrows(),
            w.ncols(),
            b.nrows(),
            b.ncols()
        );
        width = w.nrows();
    }
}

/// The `f32` forward pass: the output (widened), every layer's input in `f32`, and the hidden
/// pre-activations the activation's derivative needs. `weights(k)` is layer `k`'s weight as a
/// factor (known node values are rounded once per recording).
fn forward32<'a>(
    tape: &Tape,
    params: &[MatRef<'a, f64>],
    weights: impl Fn(usize) -> Factor<'a>,
    x: Var,
    act: Unary,
) -> (Mat<f64>, NetworkMats) {
    let layers = params.len() / 2;
    let vx = tape.value(x);
    let batch = vx.ncols();
    let mut h = tape.scratch32.spare(vx.nrows(), batch);
    crate::products::convert(h.as_mut(), vx, |v| v as f32);
    let (mut inputs, mut pres) = (per_layer(), per_layer());
    for k in 0..layers {
        let mut z = tape.scratch32.spare(params[2 * k].nrows(), batch);
        tape.scratch32.with_f32(weights(k), |w| {
            product32(z.as_mut(), w, h.as_ref());
        });
        let bias = params[2 * k + 1].col(0);
        let bias = bias.try_as_col_major().map(|b| b.as_slice());
        let bias = bias.expect("a bias column is contiguous");
        inputs[k] = h;
        if k + 1 == layers {
            let mut out = tape.buffer(z.nrows(), batch);
            widen_with_bias(&mut out, &z, bias);
            tape.scratch32.keep_spare(z);
            return (out, NetworkMats { inputs, pres });
        }
        h = tape.scratch32.spare(z.nrows(), batch);
        bias_then(&mut z, bias, &mut h, act);
        if !matches!(act, Unary::Relu) {
            pres[k] = z;
        } else {
            tape.scratch32.keep_spare(z);
        }
    }
    unreachable!("a network has at least one layer")
}

/// `z += b` in every column, then `h = act(z)`, in `f32` (relu directly; the other activations
/// through their `f64` form, rounded), at the CPU's vector width (pulp's run-time dispatch;
/// IEEE arithmetic, so the bits of the plain loops).
fn bias_then(z: &mut Mat<f32>, bias: &[f64], h: &mut Mat<f32>, act: Unary) {
    pulp::Arch::new().dispatch(BiasThen { z, bias, h, act });
}

/// [`bias_then`]'s loops as a [`pulp::WithSimd`] operation.
struct BiasThen<'a> {
    z: &'a mut Mat<f32>,
    bias: &'a [f64],
    h: &'a mut Mat<f32>,
    act: Unary,
}

impl pulp::WithSimd for BiasThen<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { z, bias, h, act } = self;
        for j in 0..z.ncols() {
            let col = z.col_as_slice_mut(j);
            for (p, b) in col.iter_mut().zip(bias) {
                *p += *b as f32;
            }
            let out = h.col_as_slice_mut(j);
            if matches!(act, Unary::Relu) {
                for (o, p) in out.iter_mut().zip(col.iter()) {
                    *o = if *p > 0.0 { *p } else { 0.0 };
                }
            } else {
                for (o, p) in out.iter_mut().zip(col.iter()) {
                    *o = act.forward(f64::from(*p)) as f32;
                }
            }
        }
    }
}

/// `out = z + b` in every column, widened to `f64` (the network's last, linear layer), at the
/// CPU's vector width.
fn widen_with_bias(out: &mut Mat<f64>, z: &Mat<f32>, bias: &[f64]) {
    pulp::Arch::new().dispatch(WidenWithBias { out, z, bias });
}

/// [`widen_with_bias`]'s loop as a [`pulp::WithSimd`] operation.
struct WidenWithBias<'a> {
    out: &'a mut Mat<f64>,
    z: &'a Mat<f32>,
    bias: &'a [f64],
}

impl pulp::WithSimd for WidenWithBias<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { out, z, bias } = self;
        for j in 0..z.ncols() {
            let col = out.col_as_slice_mut(j).iter_mut().zip(z.col_as_slice(j));
            for ((o, v), b) in col.zip(bias) {
                *o = f64::from(*v + *b as f32);
            }
        }
    }
}

/// `sums[i] = sum_j g[i, j]` in `f64` from `0.0`, column after column, at the CPU's vector
/// width.
fn row_sums(sums: &mut [f64], g: &Mat<f32>) {
    pulp::Arch::new().dispatch(RowSums { sums, g });
}

/// [`row_sums`]' loop as a [`pulp::WithSimd`] operation.
struct RowSums<'a> {
    sums: &'a mut [f64],
    g: &'a Mat<f32>,
}

impl pulp::WithSimd for RowSums<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { sums, g } = self;
        sums.fill(0.0);
        for j in 0..g.ncols() {
            for (s, v) in sums.iter_mut().zip(g.col_as_slice(j)) {
                *s += f64::from(*v);
            }
        }
    }
}

/// `dst = a b` in `f32` (faer, on this thread), noted for [`crate::perf::log_products`].
fn product32(dst: MatMut<'_, f32>, a: MatRef<'_, f32>, b: MatRef<'_, f32>) {
    crate::products::note(a, b, true);
    crate::products::product32(dst, a, b);
    crate::vector_state::after_product();
}

/// The backward pass of an `f32` network, layer by layer from the output: `g_z` the gradient
/// of a layer's pre-activation (`f32`), then `db = sum_j g_z`, `dW = g_z h^T`, and
/// `g_h = W^T g_z` times the previous layer's activation slope; the parameters' and the
/// input's gradients widened into `grads`.
pub(crate) fn backward(
    tape: &Tape,
    net: &Network,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let layers = net.layers as usize;
    let held = tape.scratch32.held(net.slot());
    let batch = grad.ncols();
    let mut g = tape.scratch32.spare(grad.nrows(), batch);
    crate::products::convert(g.as_mut(), grad.as_ref(), |v| v as f32);
    for k in (0..layers).rev() {
        let (w, b) = (net.params[2 * k], net.params[2 * k + 1]);
        let h = &held.inputs[k];
        if tape.requires_grad(b) {
            let mut db = tape.buffer(g.nrows(), 1);
            let sums = db.col_as_slice_mut(0);
            row_sums(sums, &g);
            accumulate(tape, grads, b, db);
        }
        if tape.requires_grad(w) {
            let mut dw = tape.scratch32.spare(g.nrows(), h.nrows());
            product32(dw.as_mut(), g.as_ref(), h.as_ref().transpose());
            accumulate(tape, grads, w, widened(tape, dw.as_ref()));
            tape.scratch32.keep_spare(dw);
        }
        let wants_input = k > 0 || tape.requires_grad(net.x);
        if !wants_input {
            break;
        }
        let vw = tape.value(w);
        let mut gh = tape.scratch32.spare(vw.ncols(), batch);
        tape.scratch32
            .with_f32(Factor::of(vw, Source::Node(w.0)), |w32| {
                product32(gh.as_mut(), w32.transpose(), g.as_ref());
            });
        tape.scratch32.keep_spare(std::mem::replace(&mut g, gh));
        if k == 0 {
            accumulate(tape, grads, net.x, widened(tape, g.as_ref()));
            break;
        }
        // Through the activation of layer k - 1, whose output is layer k's input.
        times_slope(&mut g, (net.act, &held.pres[k - 1]), &held.inputs[k]);
    }
    tape.scratch32.keep_spare(g);
}

/// `g *= act'(z, y)` for a hidden layer of activation `act`, pre-activation `pre` (read
/// for activations other than relu) and output `y`, at the CPU's vector width.
fn times_slope(g: &mut Mat<f32>, (act, pre): (Unary, &Mat<f32>), y: &Mat<f32>) {
    let pre = (!matches!(act, Unary::Relu)).then_some(pre);
    pulp::Arch::new().dispatch(TimesSlope { g, y, pre, act });
}

/// [`times_slope`]'s loop as a [`pulp::WithSimd`] operation; `pre` is `None` for relu (whose
/// slope is read from its output).
struct TimesSlope<'a> {
    g: &'a mut Mat<f32>,
    y: &'a Mat<f32>,
    pre: Option<&'a Mat<f32>>,
    act: Unary,
}

impl pulp::WithSimd for TimesSlope<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { g, y, pre, act } = self;
        for j in 0..g.ncols() {
            let (gs, ys) = (g.col_as_slice_mut(j), y.col_as_slice(j));
            match pre {
                None => {
                    for (g, y) in gs.iter_mut().zip(ys) {
                        *g = if *y > 0.0 { *g } else { 0.0 };
                    }
                }
                Some(pre) => {
                    let zs = pre.col_as_slice(j);
                    for ((g, y), z) in gs.iter_mut().zip(ys).zip(zs) {
                        *g *= act.derivative(f64::from(*z), f64::from(*y)) as f32;
                    }
                }
            }
        }
    }
}

/// `m` widened to `f64`, in a recycled matrix.
fn widened(tape: &Tape, m: MatRef<'_, f32>) -> Mat<f64> {
    let mut out = tape.buffer(m.nrows(), m.ncols());
    crate::products::convert(out.as_mut(), m, f64::from);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(r: usize, c: usize, seed: usize) -> Mat<f64> {
        Mat::from_fn(r, c, |i, j| {
            (((i * 31 + j * 17 + seed * 7) % 23) as f64 / 23.0 - 0.5) * 0.8
        })
    }

    /// A 12 -> 48 -> 40 -> 2 network on a batch of 64 (the products are wide enough for `f32`).
    fn params(seed: usize) -> Vec<Mat<f64>> {
        let sizes = [12, 48, 40, 2];
        sizes
            .windows(2)
            .enumerate()
            .flat_map(|(k, w)| [filled(w[1], w[0], seed + k), filled(w[1], 1, seed + 9 + k)])
            .collect()
    }

    /// `sum(out .* weights)` through `mlp` on a tape of `products`, and its gradients with
    /// respect to every parameter and the input.
    fn run(products: Products, act: Activation) -> (Mat<f64>, Vec<Mat<f64>>) {
        let mut tape = Tape::new().with_products(products);
        let vars: Vec<Var> = params(1).into_iter().map(|p| tape.leaf(p)).collect();
        let x = tape.leaf(filled(12, 64, 3));
        let out = tape.mlp(&vars, x, act);
        let weights = tape.constant(filled(2, 64, 5));
        let prod = tape.mul(out, weights);
        let loss = tape.sum(prod);
        let grads = tape.backward(loss);
        let all = vars.iter().chain([&x]).map(|v| grads.wrt(*v)).collect();
        (tape.value(out).to_owned(), all)
    }

    fn max_rel(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        let scale = (0..b.ncols())
            .flat_map(|j| (0..b.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| b[(i, j)].abs())
            .fold(1e-3, f64::max);
        (0..b.ncols())
            .flat_map(|j| (0..b.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| (a[(i, j)] - b[(i, j)]).abs() / scale)
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_f32_network_gives_the_f64_layers_values_and_gradients_to_f32_precision() {
        for act in [
            Activation::Relu,
            Activation::Tanh,
            Activation::Softplus,
            Activation::Sigmoid,
        ] {
            let (out32, grads32) = run(Products::F32, act);
            let (out64, grads64) = run(Products::F64, act);
            assert!(max_rel(&out32, &out64) < 1e-5, "{act:?} values");
            for (k, (g32, g64)) in grads32.iter().zip(&grads64).enumerate() {
                assert!(
                    max_rel(g32, g64) < 1e-4,
                    "{act:?} gradient {k}: {}",
                    max_rel(g32, g64)
                );
            }
        }
    }

    #[test]
    fn in_f64_the_network_is_its_layers_bit_for_bit() {
        let mut tape = Tape::new().with_products(Products::F64);
        let vars: Vec<Var> = params(2).into_iter().map(|p| tape.leaf(p)).collect();
        let x = tape.leaf(filled(12, 64, 4));
        let fused = tape.mlp(&vars, x, Activation::Tanh);
        let mut h = x;
        for k in 0..3 {
            let act = if k < 2 {
                Activation::Tanh
            } else {
                Activation::Identity
            };
            h = tape.affine(vars[2 * k], h, vars[2 * k + 1], act);
        }
        let (a, b) = (tape.value(fused), tape.value(h));
        for j in 0..64 {
            for i in 0..2 {
                assert_eq!(a[(i, j)].to_bits(), b[(i, j)].to_bits());
            }
        }
    }

    #[test]
    fn the_frozen_network_has_the_recorded_networks_values() {
        let ps = params(3);
        let mut tape = Tape::new().with_products(Products::F32);
        let x = tape.constant(filled(12, 64, 6));
        let refs: Vec<MatRef<'_, f64>> = ps.iter().map(|p| p.as_ref()).collect();
        let frozen = tape.mlp_frozen(&refs, x, Activation::Relu);
        let vars: Vec<Var> = ps.iter().map(|p| tape.leaf_from(p.as_ref())).collect();
        let recorded = tape.mlp(&vars, x, Activation::Relu);
        let (a, b) = (tape.value(frozen), tape.value(recorded));
        for j in 0..64 {
            for i in 0..2 {
                assert_eq!(a[(i, j)].to_bits(), b[(i, j)].to_bits());
            }
        }
    }

    #[test]
    #[should_panic(expected = "mlp: want [W_1, b_1, ...], got 3 parameters")]
    fn an_odd_parameter_list_is_refused_naming_its_count() {
        let mut tape = Tape::new().with_products(Products::F32);
        let ps = params(5);
        let vars: Vec<Var> = ps[..3].iter().map(|p| tape.leaf_from(p.as_ref())).collect();
        let x = tape.constant(filled(12, 64, 8));
        tape.mlp(&vars, x, Activation::Relu);
    }

    #[test]
    fn a_bias_given_as_a_strided_view_takes_the_layer_path_with_its_values() {
        let ps = params(6);
        let rows: Vec<Mat<f64>> = ps.iter().map(|p| p.transpose().to_owned()).collect();
        let plain: Vec<MatRef<'_, f64>> = ps.iter().map(|p| p.as_ref()).collect();
        // The biases as columns of transposed row matrices: not contiguous.
        let strided: Vec<MatRef<'_, f64>> = (0..ps.len())
            .map(|k| {
                if k % 2 == 1 {
                    rows[k].transpose()
                } else {
                    ps[k].as_ref()
                }
            })
            .collect();
        let mut tape = Tape::new().with_products(Products::F32);
        let x = tape.constant(filled(12, 64, 9));
        let fused = tape.mlp_frozen(&strided, x, Activation::Relu);
        let mut h = x;
        for k in 0..3 {
            let act = if k < 2 {
                Activation::Relu
            } else {
                Activation::Identity
            };
            h = tape.affine_frozen(plain[2 * k], h, plain[2 * k + 1], act);
        }
        assert_eq!(tape.value(fused).to_owned(), tape.value(h).to_owned());
    }
}
