use faer::Mat;

use crate::ops::Op;
use crate::tape::{accumulate, Tape, Var};

/// Sums and means over all entries, along rows or along columns.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Reduce {
    Sum,
    Mean,
    /// `r x c -> r x 1`.
    SumRows,
    /// `r x c -> r x 1`, divided by `c`.
    MeanRows,
    /// `r x c -> 1 x c`.
    SumCols,
    /// `r x c -> 1 x c`, divided by `r`.
    MeanCols,
}

impl Tape {
    fn reduce(&mut self, kind: Reduce, a: Var) -> Var {
        let x = &self.nodes[a.0].value;
        let (r, c) = (x.nrows(), x.ncols());
        let out = match kind {
            Reduce::Sum => self.filled_with(1, 1, |_, _| x.sum()),
            Reduce::Mean => self.filled_with(1, 1, |_, _| x.sum() / (r * c) as f64),
            Reduce::SumRows => self.filled_with(r, 1, |i, _| (0..c).map(|j| x[(i, j)]).sum()),
            Reduce::MeanRows => self.filled_with(r, 1, |i, _| {
                (0..c).map(|j| x[(i, j)]).sum::<f64>() / c as f64
            }),
            Reduce::SumCols => self.filled_with(1, c, |_, j| x.col_as_slice(j).iter().sum()),
            Reduce::MeanCols => self.filled_with(1, c, |_, j| {
                x.col_as_slice(j).iter().sum::<f64>() / r as f64
            }),
        };
        self.push(out, Op::Reduce(kind, a))
    }

    /// Sum of all entries (`1 x 1`).
    pub fn sum(&mut self, a: Var) -> Var {
        self.reduce(Reduce::Sum, a)
    }
    /// Mean of all entries (`1 x 1`).
    pub fn mean(&mut self, a: Var) -> Var {
        self.reduce(Reduce::Mean, a)
    }
    /// Sum of each row (`r x c -> r x 1`): over the batch, in this workspace's layout.
    pub fn sum_rows(&mut self, a: Var) -> Var {
        self.reduce(Reduce::SumRows, a)
    }
    /// Mean of each row (`r x c -> r x 1`).
    pub fn mean_rows(&mut self, a: Var) -> Var {
        self.reduce(Reduce::MeanRows, a)
    }
    /// Sum of each column (`r x c -> 1 x c`): over the features of each sample.
    pub fn sum_cols(&mut self, a: Var) -> Var {
        self.reduce(Reduce::SumCols, a)
    }
    /// Mean of each column (`r x c -> 1 x c`).
    pub fn mean_cols(&mut self, a: Var) -> Var {
        self.reduce(Reduce::MeanCols, a)
    }
}

pub(crate) fn backward(
    tape: &Tape,
    kind: Reduce,
    a: Var,
    grad: &Mat<f64>,
    grads: &mut [Option<Mat<f64>>],
) {
    let x = &tape.nodes[a.0].value;
    let (r, c) = (x.nrows(), x.ncols());
    let g = match kind {
        Reduce::Sum => tape.filled_with(r, c, |_, _| grad[(0, 0)]),
        Reduce::Mean => tape.filled_with(r, c, |_, _| grad[(0, 0)] / (r * c) as f64),
        Reduce::SumRows => tape.filled_with(r, c, |i, _| grad[(i, 0)]),
        Reduce::MeanRows => tape.filled_with(r, c, |i, _| grad[(i, 0)] / c as f64),
        Reduce::SumCols => tape.filled_with(r, c, |_, j| grad[(0, j)]),
        Reduce::MeanCols => tape.filled_with(r, c, |_, j| grad[(0, j)] / r as f64),
    };
    accumulate(tape, grads, a, g);
}
