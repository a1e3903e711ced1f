//! The precision of a tape's matrix products.
//!
//! The tape's values and gradients are `f64`. With [`Products::F32`] a network recorded with
//! [`crate::Tape::mlp`] on a wide batch is one node computed in `f32` from its input to its
//! output (see `ops::mlp`), and every other large product (forward and both backward products,
//! at least [`F32_MIN_MACS`] multiply-adds) rounds its two factors to `f32`, multiplies them
//! with faer's `f32` kernels, which hold twice as many lanes per vector, and widens the result
//! back. Smaller products stay `f64`: rounding their factors costs more than the narrower kernel
//! saves.

use std::cell::RefCell;
use std::collections::HashMap;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// The smallest product (`m k n` multiply-adds) that [`Products::F32`] computes in `f32`: a
/// 64-wide batch through a 32 x 32 layer. Measured on a batch of 64, fewer multiply-adds
/// (a class-K network's 16-wide layers, an output row) ran slower in `f32` than in `f64`.
pub const F32_MIN_MACS: usize = 1 << 16;

/// How a [`crate::Tape`] multiplies matrices.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Products {
    /// In `f64` (the default: every value exactly as the tape's arithmetic gives it).
    #[default]
    F64,
    /// Networks ([`crate::Tape::mlp`]) in `f32` on a wide batch; other products of at least
    /// [`F32_MIN_MACS`] multiply-adds with their factors rounded to `f32`, multiplied in `f32`,
    /// the result widened to `f64`; smaller ones in `f64`.
    F32,
}

/// Which factor of a product a scratch matrix holds.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Lhs,
    Rhs,
    Out,
}

/// Whose values a factor of a product views, so that its `f32` copy can serve again.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Source {
    /// The whole value of the tape's node with this index: fixed until the tape is cleared.
    Node(usize),
    /// The gradient that both backward products of one node multiply, kept for that pair only
    /// ([`Scratch32::forget_grad`]).
    Grad,
}

/// A factor of a product: the matrix, and whose values it is when they can be narrowed once
/// for several products.
#[derive(Clone, Copy)]
pub(crate) struct Factor<'a> {
    pub(crate) m: MatRef<'a, f64>,
    pub(crate) source: Option<Source>,
}

impl<'a> Factor<'a> {
    /// A factor narrowed anew for its product.
    pub(crate) fn plain(m: MatRef<'a, f64>) -> Self {
        Self { m, source: None }
    }

    /// A factor with known values.
    pub(crate) fn of(m: MatRef<'a, f64>, source: Source) -> Self {
        Self {
            m,
            source: Some(source),
        }
    }
}

/// The `f32` copy of a factor as it lies in memory: whose values and its stored shape (a
/// product may take it or its transpose).
type Key = (Source, usize, usize);

/// Spare `f32` matrices by shape.
type Shelves = HashMap<(usize, usize), Vec<Mat<f32>>>;

/// Where a taken scratch matrix goes back.
enum Held {
    Role(Role),
    Kept(Key),
}

/// The `f32` matrices of [`Products::F32`]: scratch kept by role and shape, so that a loop that
/// records the same computation allocates nothing after its first round, and the `f32` copies
/// of the recording's node values and of a backward pair's gradient, so that a value multiplied
/// several times (a weight in every step of a rollout and in the backward products, a layer's
/// input in its forward and its weight gradient) is rounded once. The copies are exactly what
/// rounding anew gives: the products' bits do not depend on them. Each matrix is allocated with
/// zero padding (see [`crate::perf::padded_zeros`]: stale subnormal padding slows the kernels).
#[derive(Default)]
pub(crate) struct Scratch32 {
    mats: RefCell<HashMap<(Role, usize, usize), Mat<f32>>>,
    kept: RefCell<HashMap<Key, Mat<f32>>>,
    /// Copies of cleared recordings, by shape, for the next.
    free: RefCell<Shelves>,
    /// The `f32` matrices of the recording's network nodes, by slot ([`Scratch32::hold`]).
    networks: RefCell<Vec<NetworkMats>>,
}

impl Scratch32 {
    /// `dst = a b` with both factors rounded to `f32`.
    pub(crate) fn product(&self, mut dst: MatMut<'_, f64>, a: Factor<'_>, b: Factor<'_>) {
        let (sa, a_t, ha) = self.take(a, Role::Lhs);
        let (sb, b_t, hb) = self.take(b, Role::Rhs);
        let mut out = self.take_role(Role::Out, dst.nrows(), dst.ncols());
        // The stored matrix or its transpose, as the factor was given.
        let (fa, fb) = (as_given(sa.as_ref(), a_t), as_given(sb.as_ref(), b_t));
        product32(out.as_mut(), fa, fb);
        convert(dst.as_mut(), out.as_ref(), f64::from);
        self.put(sa, ha);
        self.put(sb, hb);
        self.put(out, Held::Role(Role::Out));
    }

    /// Forgets the copies of the node values and the network nodes' matrices (when the tape is
    /// cleared), keeping their memory.
    pub(crate) fn clear(&mut self) {
        let (kept, free) = (self.kept.get_mut(), self.free.get_mut());
        for (_, m) in kept.drain() {
            shelve(free, m);
        }
        for mut net in self.networks.get_mut().drain(..) {
            for m in net.take_all() {
                shelve(free, m);
            }
        }
    }

    /// Holds a network node's `f32` matrices until the tape is cleared; returns their slot.
    pub(crate) fn hold(&self, kept: NetworkMats) -> usize {
        let mut networks = self.networks.borrow_mut();
        networks.push(kept);
        networks.len() - 1
    }

    /// The matrices held in `slot`.
    pub(crate) fn held(&self, slot: usize) -> std::cell::Ref<'_, NetworkMats> {
        std::cell::Ref::map(self.networks.borrow(), |n| &n[slot])
    }

    /// Gives the matrices held in `slot` back to the spare memory (a node not kept).
    pub(crate) fn release(&self, slot: usize) {
        let mut networks = self.networks.borrow_mut();
        let mut free = self.free.borrow_mut();
        for m in networks[slot].take_all() {
            shelve(&mut free, m);
        }
    }

    /// Forgets the copy of a backward pair's gradient `grad` (a tape buffer, stored as it is).
    pub(crate) fn forget_grad(&self, grad: MatRef<'_, f64>) {
        let key = (Source::Grad, grad.nrows(), grad.ncols());
        if let Some(m) = self.kept.borrow_mut().remove(&key) {
            shelve(&mut self.free.borrow_mut(), m);
        }
    }

    /// The `f32` copy of `f` as stored, whether the product takes its transpose, and where it
    /// goes back: a kept copy when there is one, else scratch rounded now.
    fn take(&self, f: Factor<'_>, role: Role) -> (Mat<f32>, bool, Held) {
        let (m, transposed) = stored(f.m);
        let Some(source) = f.source else {
            let mut s = self.take_role(role, m.nrows(), m.ncols());
            narrow(s.as_mut(), m);
            return (s, transposed, Held::Role(role));
        };
        let key = (source, m.nrows(), m.ncols());
        if let Some(s) = self.kept.borrow_mut().remove(&key) {
            return (s, transposed, Held::Kept(key));
        }
        let reused = self
            .free
            .borrow_mut()
            .get_mut(&(m.nrows(), m.ncols()))
            .and_then(Vec::pop);
        let mut s = reused.unwrap_or_else(|| padded_zeros32(m.nrows(), m.ncols()));
        narrow(s.as_mut(), m);
        (s, transposed, Held::Kept(key))
    }

    /// `f` on the `f32` copy of `factor` as stored (transposed back when it was given
    /// transposed): a kept copy of known values, else one rounded now.
    pub(crate) fn with_f32<R>(
        &self,
        factor: Factor<'_>,
        f: impl FnOnce(MatRef<'_, f32>) -> R,
    ) -> R {
        let (m, transposed, held) = self.take(factor, Role::Lhs);
        let out = f(as_given(m.as_ref(), transposed));
        self.put(m, held);
        out
    }

    /// A spare `f32` matrix of shape `r x c` with unspecified entries (its padding zeros).
    pub(crate) fn spare(&self, r: usize, c: usize) -> Mat<f32> {
        self.free
            .borrow_mut()
            .get_mut(&(r, c))
            .and_then(Vec::pop)
            .unwrap_or_else(|| padded_zeros32(r, c))
    }

    /// Keeps `m` as spare `f32` memory for [`Scratch32::spare`].
    pub(crate) fn keep_spare(&self, m: Mat<f32>) {
        shelve(&mut self.free.borrow_mut(), m);
    }

    /// Scratch of `role` and shape, taken out of the map (put back after the product).
    fn take_role(&self, role: Role, r: usize, c: usize) -> Mat<f32> {
        self.mats
            .borrow_mut()
            .remove(&(role, r, c))
            .unwrap_or_else(|| padded_zeros32(r, c))
    }

    fn put(&self, m: Mat<f32>, held: Held) {
        match held {
            Held::Role(role) => {
                self.mats
                    .borrow_mut()
                    .insert((role, m.nrows(), m.ncols()), m);
            }
            Held::Kept(key) => {
                // A product of a value with itself takes two copies; the second stays spare.
                if let Some(spare) = self.kept.borrow_mut().insert(key, m) {
                    shelve(&mut self.free.borrow_mut(), spare);
                }
            }
        }
    }
}

/// The most layers an `f32` network node holds (a deeper network is recorded layer by layer):
/// its parameters and matrices live in arrays, so that recording it allocates nothing.
pub(crate) const MAX_LAYERS: usize = 4;

/// One matrix per layer (empty where a layer has none).
pub(crate) type PerLayer = [Mat<f32>; MAX_LAYERS];

/// The `f32` matrices a network node ([`crate::Tape::mlp`]) keeps for its backward pass, held
/// by the tape ([`Scratch32::hold`]) so that the node stays small: each layer's input
/// (`inputs[k]` enters layer `k`) and each hidden layer's pre-activation where the activation's
/// derivative needs it (not for relu).
pub(crate) struct NetworkMats {
    pub(crate) inputs: PerLayer,
    pub(crate) pres: PerLayer,
}

impl NetworkMats {
    /// The matrices it holds, leaving it empty.
    pub(crate) fn take_all(&mut self) -> impl Iterator<Item = Mat<f32>> + '_ {
        let kept = |m: &Mat<f32>| m.nrows() * m.ncols() > 0;
        let (inputs, pres) = (&mut self.inputs, &mut self.pres);
        let take = |m: &mut Mat<f32>| std::mem::replace(m, Mat::new());
        inputs
            .iter_mut()
            .chain(pres.iter_mut())
            .map(take)
            .filter(kept)
    }
}

/// No matrix in any layer.
pub(crate) fn per_layer() -> PerLayer {
    std::array::from_fn(|_| Mat::new())
}

/// Keeps `m` for a later copy of its shape.
fn shelve(free: &mut Shelves, m: Mat<f32>) {
    free.entry((m.nrows(), m.ncols())).or_default().push(m);
}

/// The matrix as it lies in memory and whether `m` is its transpose: `m` itself when stored
/// column by column (unit row stride), else its transpose (a transposed view of a column-major
/// matrix, as the backward products pass them).
fn stored<T>(m: MatRef<'_, T>) -> (MatRef<'_, T>, bool) {
    if m.row_stride() == 1 || m.nrows() <= 1 {
        (m, false)
    } else {
        (m.transpose(), true)
    }
}

/// `m`, or its transpose when the factor was given transposed.
fn as_given(m: MatRef<'_, f32>, transposed: bool) -> MatRef<'_, f32> {
    if transposed {
        m.transpose()
    } else {
        m
    }
}

/// `dst = a b` in `f32` on this thread: faer's kernels, except for a product of one row (a
/// network's scalar output layer and its weight gradient), which faer's small-matrix kernels run
/// on a single lane; there every entry is a dot product, or the row an `axpy` over `b`'s rows,
/// at the CPU's vector width. The same routine for the tapes and for [`ProductReplay`].
pub(crate) fn product32(dst: MatMut<'_, f32>, a: MatRef<'_, f32>, b: MatRef<'_, f32>) {
    let rows = b.row_stride() == 1 || b.col_stride() == 1;
    let small = a.ncols() <= ROW_MAX && b.ncols() <= ROW_MAX;
    if a.nrows() == 1 && a.ncols() >= 8 && rows && small {
        pulp::Arch::new().dispatch(RowProduct { dst, a, b });
    } else {
        matmul(dst, Accum::Replace, a, b, 1.0f32, Par::Seq);
    }
}

/// The longest row [`product32`]'s one-row product takes (its work arrays live on the stack).
const ROW_MAX: usize = 256;

/// [`product32`]'s one-row product as a [`pulp::WithSimd`] operation.
struct RowProduct<'a> {
    dst: MatMut<'a, f32>,
    a: MatRef<'a, f32>,
    b: MatRef<'a, f32>,
}

impl pulp::WithSimd for RowProduct<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { mut dst, a, b } = self;
        let mut row = [0.0f32; ROW_MAX];
        for (r, v) in row.iter_mut().zip(a.row(0).iter()) {
            *r = *v;
        }
        let a = &row[..a.ncols()];
        if b.row_stride() == 1 {
            let col = |j: usize| {
                let c = b.col(j).try_as_col_major().expect("unit row stride");
                c.as_slice()
            };
            // Four columns at a time: four independent chains of sums.
            let blocks = b.ncols() / 4;
            for q in 0..blocks {
                let j = 4 * q;
                let sums = dot4(a, [col(j), col(j + 1), col(j + 2), col(j + 3)]);
                for (l, s) in sums.into_iter().enumerate() {
                    dst[(0, j + l)] = s;
                }
            }
            for j in 4 * blocks..b.ncols() {
                dst[(0, j)] = dot4(a, [col(j); 4])[0];
            }
            return;
        }
        let mut sums = [0.0f32; ROW_MAX];
        let acc = &mut sums[..b.ncols()];
        for (i, ai) in a.iter().enumerate() {
            let row = b.row(i).try_as_row_major().expect("unit column stride");
            for (s, v) in acc.iter_mut().zip(row.as_slice()) {
                *s += ai * v;
            }
        }
        for (j, s) in acc.iter().enumerate() {
            dst[(0, j)] = *s;
        }
    }
}

/// `sum_i a_i b_i` for four columns `b` at once, each in eight running sums (summed pairwise
/// at the end), then the tail.
#[inline(always)]
fn dot4(a: &[f32], b: [&[f32]; 4]) -> [f32; 4] {
    let mut acc = [[0.0f32; 8]; 4];
    let whole = a.len() / 8 * 8;
    for i in (0..whole).step_by(8) {
        let x = &a[i..i + 8];
        for (acc, col) in acc.iter_mut().zip(&b) {
            let y = &col[i..i + 8];
            for l in 0..8 {
                acc[l] += x[l] * y[l];
            }
        }
    }
    let mut out = [0.0f32; 4];
    for ((o, acc), col) in out.iter_mut().zip(&acc).zip(&b) {
        let mut s =
            ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        for i in whole..a.len() {
            s += a[i] * col[i];
        }
        *o = s;
    }
    out
}

/// `dst = src` rounded to `f32` (see [`convert`]).
fn narrow(dst: MatMut<'_, f32>, src: MatRef<'_, f64>) {
    convert(dst, src, |x| x as f32);
}

/// `dst = f(src)` entry by entry, column by column, at the CPU's vector width (pulp's run-time
/// dispatch; the conversions between `f64` and `f32` are IEEE's, so the bits are the plain
/// loop's). Columns that are contiguous on both sides run as slices.
pub(crate) fn convert<A: Copy, B>(dst: MatMut<'_, B>, src: MatRef<'_, A>, f: impl Fn(A) -> B) {
    pulp::Arch::new().dispatch(Convert { dst, src, f });
}

/// [`convert`]'s loop as a [`pulp::WithSimd`] operation.
struct Convert<'a, A, B, F> {
    dst: MatMut<'a, B>,
    src: MatRef<'a, A>,
    f: F,
}

impl<A: Copy, B, F: Fn(A) -> B> pulp::WithSimd for Convert<'_, A, B, F> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self { mut dst, src, f } = self;
        let slices = dst.row_stride() == 1 && src.row_stride() == 1;
        for j in 0..src.ncols() {
            let (d, s) = (dst.as_mut().col_mut(j), src.col(j));
            if slices {
                let d = d.try_as_col_major_mut().expect("unit row stride");
                let s = s.try_as_col_major().expect("unit row stride");
                for (d, s) in d.as_slice_mut().iter_mut().zip(s.as_slice()) {
                    *d = f(*s);
                }
            } else {
                for (d, s) in d.iter_mut().zip(s.iter()) {
                    *d = f(*s);
                }
            }
        }
    }
}

/// An `f32` matrix of zeros whose column padding (to 64 bytes) is zeros too.
fn padded_zeros32(nrows: usize, ncols: usize) -> Mat<f32> {
    let mut m = Mat::zeros(nrows.next_multiple_of(16), ncols);
    m.truncate(nrows, ncols);
    m
}

/// One matrix product a tape computed: `m x k` times `k x n`, how each factor lay in memory
/// (`true`: a transposed view of a column-major matrix, as the backward products pass them) and
/// whether it ran in `f32`. What [`log_products`] collects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProductShape {
    /// Rows of the product.
    pub m: usize,
    /// The inner dimension.
    pub k: usize,
    /// Columns of the product.
    pub n: usize,
    /// Whether the left factor was a transposed view.
    pub lhs_transposed: bool,
    /// Whether the right factor was a transposed view.
    pub rhs_transposed: bool,
    /// Whether it ran in `f32` ([`Products::F32`] at or above [`F32_MIN_MACS`]).
    pub f32: bool,
}

impl ProductShape {
    /// Multiply-adds: `m k n`.
    pub fn macs(&self) -> usize {
        self.m * self.k * self.n
    }
}

thread_local! {
    /// The products of this thread while [`log_products`] runs (`None` otherwise).
    static LOG: RefCell<Option<Vec<ProductShape>>> = const { RefCell::new(None) };
}

/// Runs `f` and returns with its result every matrix product that tapes on this thread computed
/// meanwhile (their own, [`crate::perf::product_f64`] and the `f32` ones), in order: what an update
/// costs in products, to replay with [`ProductReplay`] (nested calls: the inner one takes the
/// products of its `f`).
pub fn log_products<R>(f: impl FnOnce() -> R) -> (R, Vec<ProductShape>) {
    let outer = LOG.with(|log| log.borrow_mut().replace(Vec::new()));
    let out = f();
    let shapes = LOG.with(|log| std::mem::replace(&mut *log.borrow_mut(), outer));
    (out, shapes.unwrap_or_default())
}

/// Appends `shape` to this thread's record when [`log_products`] is running.
fn note_product(shape: ProductShape) {
    LOG.with(|log| {
        if let Some(shapes) = log.borrow_mut().as_mut() {
            shapes.push(shape);
        }
    });
}

/// Notes the product `a b` (of factors in either precision; `f32`: whether it ran in `f32`)
/// when [`log_products`] is running on this thread.
pub(crate) fn note<T>(a: MatRef<'_, T>, b: MatRef<'_, T>, f32: bool) {
    note_product(ProductShape {
        m: a.nrows(),
        k: a.ncols(),
        n: b.ncols(),
        lhs_transposed: stored(a).1,
        rhs_transposed: stored(b).1,
        f32,
    });
}

/// The products of a [`log_products`] record on matrices of their shapes and layouts, to time
/// them alone: faer's kernels (one thread, `Accum::Replace`) on the shapes an update runs,
/// without the tape, its elementwise work or anything else. In `f64`, or with every product in
/// `f32` (the factors already `f32`: no rounding counted) by the tapes' own `f32` routine.
pub struct ProductReplay {
    f64s: Vec<[Mat<f64>; 3]>,
    f32s: Vec<[Mat<f32>; 3]>,
    shapes: Vec<ProductShape>,
}

impl ProductReplay {
    /// Matrices for `shapes`, filled with small values (set up once, outside any timing).
    pub fn new(shapes: &[ProductShape]) -> Self {
        let fill = |r: usize, c: usize| {
            Mat::from_fn(r, c, |i, j| ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.5)
        };
        let f64s: Vec<[Mat<f64>; 3]> = shapes
            .iter()
            .map(|s| {
                // Each factor as it lay: a transposed factor is stored as its transpose.
                let lhs = if s.lhs_transposed {
                    fill(s.k, s.m)
                } else {
                    fill(s.m, s.k)
                };
                let rhs = if s.rhs_transposed {
                    fill(s.n, s.k)
                } else {
                    fill(s.k, s.n)
                };
                [lhs, rhs, Mat::zeros(s.m, s.n)]
            })
            .collect();
        let f32s = f64s
            .iter()
            .map(|mats| {
                mats.each_ref()
                    .map(|m| Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)] as f32))
            })
            .collect();
        Self {
            f64s,
            f32s,
            shapes: shapes.to_vec(),
        }
    }

    /// Every product once in `f64`.
    pub fn run_f64(&mut self) {
        run_all(&self.shapes, &mut self.f64s, |out, a, b| {
            matmul(out, Accum::Replace, a, b, 1.0, Par::Seq)
        });
    }

    /// Every product once in `f32`.
    pub fn run_f32(&mut self) {
        run_all(&self.shapes, &mut self.f32s, product32);
    }
}

/// Every product of `shapes` once, on its `[lhs, rhs, out]` matrices, in one precision.
fn run_all<T>(
    shapes: &[ProductShape],
    mats: &mut [[Mat<T>; 3]],
    product: impl Fn(MatMut<'_, T>, MatRef<'_, T>, MatRef<'_, T>),
) {
    for (s, [lhs, rhs, out]) in shapes.iter().zip(mats) {
        let a = if s.lhs_transposed {
            lhs.transpose()
        } else {
            lhs.as_ref()
        };
        let b = if s.rhs_transposed {
            rhs.transpose()
        } else {
            rhs.as_ref()
        };
        product(out.as_mut(), a, b);
    }
    crate::vector_state::after_product();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_one_row_product_is_faers_to_f32_precision_in_both_layouts() {
        let fill = |r: usize, c: usize, s: usize| {
            Mat::<f32>::from_fn(r, c, |i, j| ((i * 7 + j * 13 + s) % 17) as f32 / 17.0 - 0.5)
        };
        for (k, n) in [(64, 64), (13, 5), (130, 3), (8, 1)] {
            let a = fill(1, k, 1);
            let (cols, rows) = (fill(k, n, 2), fill(n, k, 3));
            for b in [cols.as_ref(), rows.transpose()] {
                let (mut ours, mut faers) = (Mat::<f32>::zeros(1, n), Mat::<f32>::zeros(1, n));
                product32(ours.as_mut(), a.as_ref(), b);
                matmul(
                    faers.as_mut(),
                    Accum::Replace,
                    a.as_ref(),
                    b,
                    1.0f32,
                    Par::Seq,
                );
                for j in 0..n {
                    let (x, y) = (ours[(0, j)], faers[(0, j)]);
                    assert!(
                        (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                        "{k}x{n} column {j}: {x} {y}"
                    );
                }
            }
        }
    }
}
