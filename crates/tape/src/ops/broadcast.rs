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
        let want = if kind.is_col() {
            format!("{}x1", va.nrows())
        } else {
            format!("1x{}", va.ncols())
        };
        assert!(
            ok,
            "{kind:?}: matrix is {}x{}, so the vector must be {want}, got {}x{}",
            va.nrows(),
            va.ncols(),
            vb.nrows(),
            vb.ncols()
        );
        let out = Mat::from_fn(va.nrows(), va.ncols(), |i, j| {
            let v = if kind.is_col() {
                vb[(i, 0)]
            } else {
                vb[(0, j)]
            };
            match kind {
                Broadcast::AddCol | Broadcast::AddRow => va[(i, j)] + v,
                Broadcast::MulCol | Broadcast::MulRow => va[(i, j)] * v,
            }
        });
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
    let vec_at = |i: usize, j: usize| {
        if kind.is_col() {
            vb[(i, 0)]
        } else {
            vb[(0, j)]
        }
    };
    if tape.requires_grad(a) {
        let ga = match kind {
            Broadcast::AddCol | Broadcast::AddRow => grad.clone(),
            Broadcast::MulCol | Broadcast::MulRow => {
                Mat::from_fn(r, c, |i, j| grad[(i, j)] * vec_at(i, j))
            }
        };
        accumulate(grads, a, ga);
    }
    if tape.requires_grad(b) {
        let term = |i: usize, j: usize| match kind {
            Broadcast::AddCol | Broadcast::AddRow => grad[(i, j)],
            Broadcast::MulCol | Broadcast::MulRow => grad[(i, j)] * va[(i, j)],
        };
        let gb = if kind.is_col() {
            Mat::from_fn(r, 1, |i, _| (0..c).map(|j| term(i, j)).sum())
        } else {
            Mat::from_fn(1, c, |_, j| (0..r).map(|i| term(i, j)).sum())
        };
        accumulate(grads, b, gb);
    }
}
