use std::cell::RefCell;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use faer::{Mat, MatRef};

use crate::ops::Op;
use crate::products::{Products, Scratch32};

/// A handle to a value recorded on a [`Tape`]. Cheap to copy; valid for the tape that made it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var(pub(crate) usize);

/// Whether a tape records operations for a backward pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Mode {
    /// Record every operation so that [`Tape::backward`] can run.
    #[default]
    Record,
    /// Compute values only; nothing is recorded and `backward` is not available.
    Inference,
}

pub(crate) struct Node {
    pub(crate) value: Mat<f64>,
    pub(crate) op: Op,
    pub(crate) requires_grad: bool,
}

/// The record of a computation: its values and, in [`Mode::Record`], how to differentiate it.
///
/// A tape recycles its memory: [`Tape::clear`] keeps every recorded matrix for reuse, and
/// [`Tape::recycle`] takes back the matrices of a backward pass, so a loop that records the same
/// computation again and again allocates nothing after its first round, whatever the allocator.
pub struct Tape {
    pub(crate) nodes: Vec<Node>,
    mode: Mode,
    pool: RefCell<Pool>,
    products: Products,
    pub(crate) scratch32: Scratch32,
}

/// Matrices kept for reuse, by shape. Each shape keeps at most as many free matrices as were
/// ever out of the pool at once, so matrices of a shape that no operation asks for (outputs of
/// custom operations, say) cannot pile up, and the pool never holds more than the busiest moment
/// needed.
#[derive(Default)]
struct Pool {
    shapes: HashMap<(usize, usize), Shelf, BuildHasherDefault<ShapeHasher>>,
    /// The gradient slots and shapes of the last backward pass, for the next one.
    slots: Vec<Option<Mat<f64>>>,
    grad_shapes: Vec<(usize, usize)>,
}

/// A hasher for the pool's `(rows, cols)` keys: one multiply and rotate a word (the default
/// SipHash, made for untrusted keys, took about 1 % of a training update).
#[derive(Default)]
struct ShapeHasher(u64);

impl Hasher for ShapeHasher {
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.write_u64(u64::from(*b));
        }
    }

    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }

    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// The matrices of one shape.
#[derive(Default)]
struct Shelf {
    free: Vec<Mat<f64>>,
    /// Matrices of this shape taken from the pool and not yet given back.
    out: usize,
    /// The most ever out at once: the most this shelf keeps.
    peak: usize,
}

impl Pool {
    fn take(&mut self, r: usize, c: usize) -> Option<Mat<f64>> {
        let shelf = self.shapes.entry((r, c)).or_default();
        shelf.out += 1;
        shelf.peak = shelf.peak.max(shelf.out);
        shelf.free.pop()
    }

    fn give(&mut self, m: Mat<f64>) {
        // A shape never asked for is not kept.
        if let Some(shelf) = self.shapes.get_mut(&(m.nrows(), m.ncols())) {
            shelf.out = shelf.out.saturating_sub(1);
            if shelf.free.len() < shelf.peak {
                shelf.free.push(m);
            }
        }
    }
}

/// Rows a column of `nrows` occupies in memory: faer aligns every column to 64 bytes.
fn padded_rows(nrows: usize) -> usize {
    nrows.next_multiple_of(8)
}

/// A matrix of zeros whose padding is zeros too.
///
/// faer pads each column of a matrix to 64 bytes and leaves the padding rows uninitialised:
/// whatever the allocator's memory held before. Its product kernels load and multiply whole
/// vectors of a column, padding included, and store only the rows that exist. When the stale
/// padding holds subnormal numbers, every such multiply takes a microcode assist of about 100
/// cycles, which makes products with few output rows (the actor's 3) several times slower.
/// Zero padding keeps those lanes at full speed.
pub fn padded_zeros(nrows: usize, ncols: usize) -> Mat<f64> {
    let mut m = Mat::zeros(padded_rows(nrows), ncols);
    m.truncate(nrows, ncols);
    m
}

/// Sets the padding rows of `m` (see [`padded_zeros`]) to zero, in place: for matrices made
/// elsewhere, before they join a tape (and later its pool).
pub fn zero_padding(m: &mut Mat<f64>) {
    let (r, c) = (m.nrows(), m.ncols());
    let padded = padded_rows(r);
    if padded > r {
        m.resize_with(padded, c, |_, _| 0.0);
        m.truncate(r, c);
    }
}

/// A copy of `m` whose padding is zeros (see [`padded_zeros`]; `to_owned` and `clone` leave
/// it uninitialised).
pub fn padded_copy(m: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = padded_zeros(m.nrows(), m.ncols());
    copy_into(out.as_mut(), m);
    out
}

impl Default for Tape {
    fn default() -> Self {
        Self::new()
    }
}

impl Tape {
    /// A recording tape.
    pub fn new() -> Self {
        Self {
            nodes: Vec::new(),
            mode: Mode::Record,
            pool: RefCell::default(),
            products: Products::default(),
            scratch32: Scratch32::default(),
        }
    }

    /// A tape that only computes values (for acting and evaluation).
    pub fn inference() -> Self {
        Self {
            mode: Mode::Inference,
            ..Self::new()
        }
    }

    /// Runs `f` on this thread's inference tape ([`Tape::inference`], `f64` products), which
    /// keeps its matrices between calls: the plain evaluations that run at every environment step
    /// (acting, a class-K function at a state's barrier values) allocate nothing after their first
    /// round. The values are those of a fresh inference tape. The tape is cleared before and
    /// after `f`; a call inside `f` gets a fresh tape of its own.
    pub fn with_inference<R>(f: impl FnOnce(&mut Tape) -> R) -> R {
        thread_local! {
            static INFERENCE: RefCell<Tape> = RefCell::new(Tape::inference());
        }
        INFERENCE.with(|cell| match cell.try_borrow_mut() {
            Ok(mut tape) => {
                tape.clear();
                let r = f(&mut tape);
                tape.clear();
                r
            }
            Err(_) => f(&mut Tape::inference()),
        })
    }

    /// The same tape with its matrix products in `products`' precision (see [`Products`]).
    pub fn with_products(mut self, products: Products) -> Self {
        self.products = products;
        self
    }

    /// This tape's mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The precision of this tape's matrix products.
    pub fn products(&self) -> Products {
        self.products
    }

    /// Forgets every recorded value, keeping the matrices for the next recording.
    pub fn clear(&mut self) {
        let pool = self.pool.get_mut();
        for node in self.nodes.drain(..) {
            pool.give(node.value);
            if let Some(m) = node.op.into_kept(&self.scratch32) {
                pool.give(m);
            }
        }
        self.scratch32.clear();
    }

    /// Clears the tape as [`Tape::clear`] does, but hands back the values of `vars` (in their
    /// order) instead of keeping them: how values moved onto the tape without a copy (with
    /// [`Tape::leaf`] or [`Tape::constant`], a model's parameters say) return to their owner.
    ///
    /// # Panics
    /// When a variable is not on this tape (a programming error). A variable listed twice gets
    /// an empty matrix the second time.
    #[track_caller]
    pub fn clear_returning(&mut self, vars: &[Var]) -> Vec<Mat<f64>> {
        let values = self.take_values(vars);
        self.clear();
        values
    }

    /// Hands back the values of `vars` (in their order), leaving empty matrices on the tape in
    /// their place: [`Tape::clear_returning`] without the clear, for values moved onto the tape
    /// that return to their owner before the tape's next [`Tape::clear`]. The recording must
    /// not be read again until then.
    ///
    /// # Panics
    /// When a variable is not on this tape (a programming error). A variable listed twice gets
    /// an empty matrix the second time.
    #[track_caller]
    pub fn take_values(&mut self, vars: &[Var]) -> Vec<Mat<f64>> {
        vars.iter()
            .map(|v| std::mem::replace(&mut self.nodes[v.0].value, Mat::new()))
            .collect()
    }

    /// Takes back the matrices of a backward pass (after their gradients have been read), for
    /// the next pass on this tape.
    pub fn recycle(&self, gradients: Gradients) {
        let mut pool = self.pool.borrow_mut();
        let mut slots = gradients.grads;
        for g in slots.iter_mut().filter_map(Option::take) {
            pool.give(g);
        }
        pool.slots = slots;
        pool.grad_shapes = gradients.shapes;
    }

    /// Keeps matrices taken out of this tape's results (e.g. with [`Gradients::take`]) for its
    /// next recording.
    pub fn recycle_matrices(&self, matrices: impl IntoIterator<Item = Mat<f64>>) {
        let mut pool = self.pool.borrow_mut();
        for m in matrices {
            pool.give(m);
        }
    }

    /// Records a differentiable input, copied from `value` into a recycled matrix.
    pub fn leaf_from(&mut self, value: MatRef<'_, f64>) -> Var {
        let m = self.copy_of(value);
        self.leaf(m)
    }

    /// Records a constant, copied from `value` into a recycled matrix.
    pub fn constant_from(&mut self, value: MatRef<'_, f64>) -> Var {
        let m = self.copy_of(value);
        self.constant(m)
    }

    /// A matrix of shape `r x c` with unspecified entries: recycled when one is free.
    pub(crate) fn buffer(&self, r: usize, c: usize) -> Mat<f64> {
        self.pool
            .borrow_mut()
            .take(r, c)
            .unwrap_or_else(|| padded_zeros(r, c))
    }

    /// A matrix of zeros.
    pub(crate) fn zeros(&self, r: usize, c: usize) -> Mat<f64> {
        let mut m = self.buffer(r, c);
        m.fill(0.0);
        m
    }

    /// `Mat::from_fn` into a recycled matrix.
    pub(crate) fn filled_with(
        &self,
        r: usize,
        c: usize,
        mut f: impl FnMut(usize, usize) -> f64,
    ) -> Mat<f64> {
        let mut m = self.buffer(r, c);
        for j in 0..c {
            for (i, v) in m.col_as_slice_mut(j).iter_mut().enumerate() {
                *v = f(i, j);
            }
        }
        m
    }

    /// A copy of `value` in a recycled matrix.
    pub(crate) fn copy_of(&self, value: MatRef<'_, f64>) -> Mat<f64> {
        let mut m = self.buffer(value.nrows(), value.ncols());
        copy_into(m.as_mut(), value);
        m
    }

    /// Keeps `m` for reuse.
    pub(crate) fn give(&self, m: Mat<f64>) {
        self.pool.borrow_mut().give(m);
    }

    /// Entries of the matrices this tape keeps for reuse (its memory between recordings).
    pub fn kept_entries(&self) -> usize {
        let pool = self.pool.borrow();
        let shelves: usize = pool
            .shapes
            .iter()
            .map(|(&(r, c), shelf)| r * c * shelf.free.len())
            .sum();
        let slots: usize = pool
            .slots
            .iter()
            .flatten()
            .map(|m| m.nrows() * m.ncols())
            .sum();
        shelves + slots
    }

    /// Number of recorded nodes.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Records a differentiable input (a parameter or a data tensor whose gradient is wanted).
    pub fn leaf(&mut self, mut value: Mat<f64>) -> Var {
        let requires_grad = self.mode == Mode::Record;
        // It joins the pool when the tape is cleared: its padding is zeroed first.
        zero_padding(&mut value);
        self.push_node(value, Op::Leaf, requires_grad)
    }

    /// Records a constant: no gradient flows to it.
    pub fn constant(&mut self, mut value: Mat<f64>) -> Var {
        zero_padding(&mut value);
        self.push_node(value, Op::Leaf, false)
    }

    /// The value of a recorded variable.
    #[track_caller]
    pub fn value(&self, var: Var) -> MatRef<'_, f64> {
        self.node(var).value.as_ref()
    }

    /// `(rows, cols)` of a recorded variable.
    #[track_caller]
    pub fn shape(&self, var: Var) -> (usize, usize) {
        let v = &self.node(var).value;
        (v.nrows(), v.ncols())
    }

    /// The single entry of a `1 x 1` variable.
    #[track_caller]
    pub fn scalar(&self, var: Var) -> f64 {
        let v = &self.node(var).value;
        assert!(
            v.nrows() == 1 && v.ncols() == 1,
            "scalar(): expected a 1x1 value, got {}x{}",
            v.nrows(),
            v.ncols()
        );
        v[(0, 0)]
    }

    #[track_caller]
    fn node(&self, var: Var) -> &Node {
        self.nodes.get(var.0).unwrap_or_else(|| {
            panic!(
                "Var({}) is not on this tape ({} nodes)",
                var.0,
                self.nodes.len()
            )
        })
    }

    fn push_node(&mut self, value: Mat<f64>, op: Op, requires_grad: bool) -> Var {
        self.nodes.push(Node {
            value,
            op,
            requires_grad,
        });
        Var(self.nodes.len() - 1)
    }

    /// Records the result of an operation on `inputs`; in inference mode the operation is dropped.
    pub(crate) fn push(&mut self, value: Mat<f64>, op: Op) -> Var {
        let requires_grad =
            self.mode == Mode::Record && op.any_input(|v| self.nodes[v.0].requires_grad);
        let op = if requires_grad {
            op
        } else {
            // The op is not kept, but a matrix it holds goes back to the pool.
            if let Some(m) = op.into_kept(&self.scratch32) {
                self.give(m);
            }
            Op::Leaf
        };
        self.push_node(value, op, requires_grad)
    }

    /// Gradients of the `1 x 1` variable `loss` with respect to every recorded variable.
    #[track_caller]
    pub fn backward(&self, loss: Var) -> Gradients {
        let (r, c) = self.shape(loss);
        assert!(
            r == 1 && c == 1,
            "backward(): the loss must be 1x1, got {r}x{c}; use backward_with for a seed"
        );
        let seed = self.filled_with(1, 1, |_, _| 1.0);
        self.backward_with(loss, seed)
    }

    /// Vector-Jacobian product: gradients of `<seed, output>` with respect to every recorded variable.
    #[track_caller]
    pub fn backward_with(&self, output: Var, seed: Mat<f64>) -> Gradients {
        assert!(
            self.mode == Mode::Record,
            "backward(): this tape was made with Tape::inference()"
        );
        let (r, c) = self.shape(output);
        assert!(
            seed.nrows() == r && seed.ncols() == c,
            "backward_with(): seed is {}x{} but the output is {r}x{c}",
            seed.nrows(),
            seed.ncols()
        );
        let mut grads = std::mem::take(&mut self.pool.borrow_mut().slots);
        grads.clear();
        grads.resize_with(self.nodes.len(), || None);
        grads[output.0] = Some(seed);
        for i in (0..=output.0).rev() {
            let node = &self.nodes[i];
            if !node.requires_grad || matches!(node.op, Op::Leaf) {
                continue;
            }
            let Some(grad) = grads[i].take() else {
                continue;
            };
            node.op.backward(self, &node.value, &grad, &mut grads);
            grads[i] = Some(grad);
        }
        let mut shapes = std::mem::take(&mut self.pool.borrow_mut().grad_shapes);
        shapes.clear();
        shapes.extend(
            self.nodes
                .iter()
                .map(|n| (n.value.nrows(), n.value.ncols())),
        );
        Gradients { grads, shapes }
    }

    pub(crate) fn requires_grad(&self, var: Var) -> bool {
        self.nodes[var.0].requires_grad
    }
}

/// `dst = src` (same shapes), a column at a time where the columns are contiguous: faer's generic
/// copy costs several times more on the tape's short columns (a `1 x B` row is `B` columns of
/// one entry).
pub(crate) fn copy_into(mut dst: faer::MatMut<'_, f64>, src: MatRef<'_, f64>) {
    use faer::reborrow::ReborrowMut;
    if src.row_stride() != 1 || dst.row_stride() != 1 {
        dst.copy_from(src);
        return;
    }
    for j in 0..src.ncols() {
        let from = src.col(j).try_as_col_major().expect("unit row stride");
        let mut col = dst.rb_mut().col_mut(j);
        let to = col
            .rb_mut()
            .try_as_col_major_mut()
            .expect("unit row stride");
        to.as_slice_mut().copy_from_slice(from.as_slice());
    }
}

/// The result of a backward pass.
pub struct Gradients {
    grads: Vec<Option<Mat<f64>>>,
    shapes: Vec<(usize, usize)>,
}

impl Gradients {
    /// `dL/dvar`, or `None` when the loss does not depend on `var`.
    pub fn get(&self, var: Var) -> Option<MatRef<'_, f64>> {
        self.grads
            .get(var.0)
            .and_then(|g| g.as_ref())
            .map(|g| g.as_ref())
    }

    /// `dL/dvar`, zeros of `var`'s shape when the loss does not depend on it.
    #[track_caller]
    pub fn wrt(&self, var: Var) -> Mat<f64> {
        match self.get(var) {
            Some(g) => g.to_owned(),
            None => {
                let (r, c) = self.shapes[var.0];
                Mat::zeros(r, c)
            }
        }
    }

    /// Takes `dL/dvar` out of this result without copying.
    pub fn take(&mut self, var: Var) -> Option<Mat<f64>> {
        self.grads.get_mut(var.0).and_then(Option::take)
    }
}

/// Adds `contribution` to the gradient slot of `var` (a value used several times accumulates);
/// a matrix no longer needed goes back to `tape`'s pool.
pub(crate) fn accumulate(
    tape: &Tape,
    grads: &mut [Option<Mat<f64>>],
    var: Var,
    contribution: Mat<f64>,
) {
    match &mut grads[var.0] {
        Some(g) => {
            for j in 0..g.ncols() {
                for (a, b) in g
                    .col_as_slice_mut(j)
                    .iter_mut()
                    .zip(contribution.col_as_slice(j))
                {
                    *a += b;
                }
            }
            tape.give(contribution);
        }
        slot @ None => *slot = Some(contribution),
    }
}

/// Adds `block` into rows `row..` and columns `col..` of the gradient of `var` (of shape
/// `shape`), starting it at zeros when it has none: what [`accumulate`] does with `block`
/// padded by zeros to `shape`, without the padded matrix.
pub(crate) fn accumulate_block(
    tape: &Tape,
    grads: &mut [Option<Mat<f64>>],
    var: Var,
    (rows, cols): (usize, usize),
    (row, col): (usize, usize),
    block: MatRef<'_, f64>,
) {
    let Some(g) = &mut grads[var.0] else {
        // A first contribution: the block, copied, in zeros.
        let mut g = if block.nrows() == rows && block.ncols() == cols {
            tape.buffer(rows, cols)
        } else {
            tape.zeros(rows, cols)
        };
        copy_into(
            g.as_mut()
                .submatrix_mut(row, col, block.nrows(), block.ncols()),
            block,
        );
        grads[var.0] = Some(g);
        return;
    };
    for j in 0..block.ncols() {
        let to = &mut g.col_as_slice_mut(col + j)[row..row + block.nrows()];
        match block.col(j).try_as_col_major() {
            Some(from) => {
                for (a, b) in to.iter_mut().zip(from.as_slice()) {
                    *a += b;
                }
            }
            None => {
                for (i, a) in to.iter_mut().enumerate() {
                    *a += block[(i, j)];
                }
            }
        }
    }
}
