use faer::Mat;

use crate::ops::Op;
use crate::tape::{accumulate, Tape, Var};

/// A matrix combined with a vector repeated along one axis.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Broadcast {
    /// `a (r x c) + b (r x 1)`, `b` added to every column.
    AddCol,
    /// `a (r x c) + b (1 x c)`, `b` added to every row.
    AddRow,
    /// `a (r x c) * b (r x 1)`, row `i` scaled by `b_i`.
    MulCol,
    /// `a (r x c) * b (1 x c)`, column `j` scaled by `b_j`.
    MulRow,
}

impl Broadcast {
    fn is_col(self) -> bool {
        matches!(self, Broadcast::AddCol | Broadcast::MulCol)
    }
}

impl Tape {
    #[track_caller]
    fn broadcast(&mut self, kind: Broadcast, a: Var, b: Var) -> Var {
        let (va, vb) = (&self.nodes[a.0].value, &self.nodes[b.0].value);
        let ok = if kind.is_col() {
            vb.ncols() == 1 && vb.nrows() == va.nrows()
        } else {
            vb.nrows() == 1 && vb.ncols() == va.ncols()
        };
        assert!(
            ok,
            "{kind:?}: matrix is {}x{}, so the vector must be {}, got {}x{}",
            va.nrows(),
            va.ncols(),
            if kind.is_col() {
                format!("{}x1", va.nrows())
            } else {
                format!("1x{}", va.ncols())
            },
            vb.nrows(),
            vb.ncols()
        );
        let mut out = self.buffer(va.nrows(), va.ncols());
        for j in 0..va.ncols() {
            let (o, x) = (out.col_as_slice_mut(j), va.col_as_slice(j));
            match kind {
                Broadcast::AddCol => {
                    for ((o, x), v) in o.iter_mut().zip(x).zip(vb.col_as_slice(0)) {
                        *o = x + v;
                    }
                }
                Broadcast::MulCol => {
                    for ((o, x), v) in o.iter_mut().zip(x).zip(vb.col_as_slice(0)) {
                        *o = x * v;
                    }
                }
                Broadcast::AddRow => {
                    let v = vb[(0, j)];
                    for (o, x) in o.iter_mut().zip(x) {
                        *o = x + v;
                    }
                }
                Broadcast::MulRow => {
                    let v = vb[(0, j)];
                    for (o, x) in o.iter_mut().zip(x) {
                        *o = x * v;
                    }
                }
            }
        }
        self.push(out, Op::Broadcast(kind, a, b))
    }

    /// `a + b` with the column vector `b` (`r x 1`) added to every column of `a` (`r x c`): a bias.
    #[track_caller]
    pub fn add_col(&mut self, a: Var, b: Var) -> Var {
        self.broadcast(Broadcast::AddCol, a, b)
    }

    /// `a + b` with the row vector `b` (`1 x c`) added to every row of `a` (`r x c`).
    #[track_caller]
    pub fn add_row(&mut self, a: Var, b: Var) -> Var {
        self.broadcast(Broadcast::AddRow, a, b)
    }

    /// Row `i` of `a` (`r x c`) scaled by `b_i` (`b` is `r x 1`).
    #[track_caller]
    pub fn mul_col(&mut self, a: Var, b: Var) -> Var {
        self.broadcast(Broadcast::MulCol, a, b)
    }

    /// Column `j` of `a` (`r x c`) scaled by `b_j` (`b` is `1 x c`).
    #[track_caller]
    pub fn mul_row(&mut self, a: Var, b: Var) -> Var {
        self.broadcast(Broadcast::MulRow, a, b)
    }
}

pub(crate) fn backward(
    tape: &Tape,
    kind: Broadcast,
    a: Var,
    b: Var,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let (va, vb) = (&tape.nodes[a.0].value, &tape.nodes[b.0].value);
    let (r, c) = (va.nrows(), va.ncols());
    let mul = matches!(kind, Broadcast::MulCol | Broadcast::MulRow);
    if tape.requires_grad(a) {
        let ga = if mul {
            let mut ga = tape.buffer(r, c);
            for j in 0..c {
                let (o, g) = (ga.col_as_slice_mut(j), grad.col_as_slice(j));
                if kind.is_col() {
                    for ((o, g), v) in o.iter_mut().zip(g).zip(vb.col_as_slice(0)) {
                        *o = g * v;
                    }
                } else {
                    let v = vb[(0, j)];
                    for (o, g) in o.iter_mut().zip(g) {
                        *o = g * v;
                    }
                }
            }
            ga
        } else {
            tape.copy_of(grad.as_ref())
        };
        accumulate(tape, grads, a, ga);
    }
    if tape.requires_grad(b) {
        // Sums in the order of `Iterator::sum` (from -0.0, index by index), column by column.
        let gb = if kind.is_col() && !mul {
            row_sums(tape, grad)
        } else if kind.is_col() {
            let mut gb = tape.buffer(r, 1);
            gb.fill(-0.0);
            for j in 0..c {
                let (g, x) = (grad.col_as_slice(j), va.col_as_slice(j));
                for ((s, g), x) in gb.col_as_slice_mut(0).iter_mut().zip(g).zip(x) {
                    *s += g * x;
                }
            }
            gb
        } else {
            tape.filled_with(1, c, |_, j| {
                let g = grad.col_as_slice(j);
                if mul {
                    g.iter().zip(va.col_as_slice(j)).map(|(g, x)| g * x).sum()
                } else {
                    g.iter().sum()
                }
            })
        };
        accumulate(tape, grads, b, gb);
    }
}

/// The sum of each row of `g` (`r x 1`), in the order of `Iterator::sum` (from -0.0, column
/// after column): the gradient of a bias added to every column.
pub(crate) fn row_sums(tape: &Tape, g: &Mat<f64>) -> Mat<f64> {
    let mut sums = tape.buffer(g.nrows(), 1);
    sums.fill(-0.0);
    for j in 0..g.ncols() {
        for (s, v) in sums.col_as_slice_mut(0).iter_mut().zip(g.col_as_slice(j)) {
            *s += v;
        }
    }
    sums
}
