use faer::Mat;

use crate::ops::Op;
use crate::tape::{accumulate, accumulate_block, copy_into, Tape, Var};

/// Slices, concatenations and gathers: operations that move entries without arithmetic.
pub(crate) enum Shape {
    SliceRows {
        x: Var,
        start: usize,
        len: usize,
    },
    SliceCols {
        x: Var,
        start: usize,
        len: usize,
    },
    ConcatRows(Vec<Var>),
    ConcatCols(Vec<Var>),
    GatherCols {
        x: Var,
        index: Vec<usize>,
    },
    RowsSideBySide {
        x: Var,
        rows: Vec<usize>,
    },
    RowBlocks {
        x: Var,
        starts: Vec<usize>,
        len: usize,
    },
    FoldRow {
        x: Var,
        rows: usize,
    },
}

impl Shape {
    pub(crate) fn any_input(&self, mut f: impl FnMut(Var) -> bool) -> bool {
        match self {
            Shape::SliceRows { x, .. }
            | Shape::SliceCols { x, .. }
            | Shape::GatherCols { x, .. }
            | Shape::RowsSideBySide { x, .. }
            | Shape::RowBlocks { x, .. }
            | Shape::FoldRow { x, .. } => f(*x),
            Shape::ConcatRows(parts) | Shape::ConcatCols(parts) => parts.iter().any(|v| f(*v)),
        }
    }

    pub(crate) fn backward(&self, tape: &Tape, grad: &Mat<f64>, grads: &mut [Option<Mat<f64>>]) {
        let shape = |v: &Var| tape.shape(*v);
        match self {
            Shape::SliceRows { x, start, len } => {
                debug_assert_eq!(grad.nrows(), *len);
                accumulate_block(tape, grads, *x, shape(x), (*start, 0), grad.as_ref());
            }
            Shape::SliceCols { x, start, len } => {
                debug_assert_eq!(grad.ncols(), *len);
                accumulate_block(tape, grads, *x, shape(x), (0, *start), grad.as_ref());
            }
            Shape::ConcatRows(parts) => {
                let mut at = 0;
                for p in parts {
                    let (r, c) = shape(p);
                    if tape.requires_grad(*p) {
                        accumulate_block(tape, grads, *p, (r, c), (0, 0), grad.subrows(at, r));
                    }
                    debug_assert_eq!(c, grad.ncols());
                    at += r;
                }
            }
            Shape::ConcatCols(parts) => {
                let mut at = 0;
                for p in parts {
                    let (r, c) = shape(p);
                    if tape.requires_grad(*p) {
                        accumulate_block(tape, grads, *p, (r, c), (0, 0), grad.subcols(at, c));
                    }
                    at += c;
                }
            }
            Shape::RowsSideBySide { x, rows } => {
                // Last row first: the order in which the slices this op stands for (one a row,
                // recorded just before their concatenation) sent their gradients.
                let (r, c) = shape(x);
                for (k, &row) in rows.iter().enumerate().rev() {
                    accumulate_block(tape, grads, *x, (r, c), (row, 0), grad.subcols(k * c, c));
                }
            }
            Shape::RowBlocks { x, starts, len } => {
                // Last block first, as the slices this op stands for sent their gradients.
                for (k, &start) in starts.iter().enumerate().rev() {
                    let block = grad.subrows(k * len, *len);
                    accumulate_block(tape, grads, *x, shape(x), (start, 0), block);
                }
            }
            Shape::FoldRow { x, rows } => {
                let c = grad.ncols();
                for o in (0..*rows).rev() {
                    let block = grad.subrows(o, 1);
                    accumulate_block(tape, grads, *x, shape(x), (0, o * c), block);
                }
            }
            Shape::GatherCols { x, index } => {
                let (r, c) = shape(x);
                let mut g = tape.zeros(r, c);
                for (k, &j) in index.iter().enumerate() {
                    for i in 0..r {
                        g[(i, j)] += grad[(i, k)];
                    }
                }
                accumulate(tape, grads, *x, g);
            }
        }
    }
}

impl Tape {
    /// Rows `start .. start + len` of `x`.
    #[track_caller]
    pub fn slice_rows(&mut self, x: Var, start: usize, len: usize) -> Var {
        let v = &self.nodes[x.0].value;
        assert!(
            start + len <= v.nrows(),
            "slice_rows: rows {start}..{} of a {}x{} matrix",
            start + len,
            v.nrows(),
            v.ncols()
        );
        let out = self.copy_of(v.subrows(start, len));
        self.push(out, Op::Shape(Shape::SliceRows { x, start, len }))
    }

    /// Columns `start .. start + len` of `x`.
    #[track_caller]
    pub fn slice_cols(&mut self, x: Var, start: usize, len: usize) -> Var {
        let v = &self.nodes[x.0].value;
        assert!(
            start + len <= v.ncols(),
            "slice_cols: columns {start}..{} of a {}x{} matrix",
            start + len,
            v.nrows(),
            v.ncols()
        );
        let out = self.copy_of(v.subcols(start, len));
        self.push(out, Op::Shape(Shape::SliceCols { x, start, len }))
    }

    /// The parts stacked on top of each other (all with the same number of columns).
    #[track_caller]
    pub fn concat_rows(&mut self, parts: &[Var]) -> Var {
        assert!(!parts.is_empty(), "concat_rows: no parts");
        let c = self.shape(parts[0]).1;
        let mut rows = 0;
        for p in parts {
            let (pr, pc) = self.shape(*p);
            assert!(
                pc == c,
                "concat_rows: a part is {pr}x{pc} but the first has {c} columns"
            );
            rows += pr;
        }
        // Every row is copied over below.
        let mut out = self.buffer(rows, c);
        let mut at = 0;
        for p in parts {
            let v = &self.nodes[p.0].value;
            copy_into(out.as_mut().subrows_mut(at, v.nrows()), v.as_ref());
            at += v.nrows();
        }
        self.push(out, Op::Shape(Shape::ConcatRows(parts.to_vec())))
    }

    /// The parts side by side (all with the same number of rows).
    #[track_caller]
    pub fn concat_cols(&mut self, parts: &[Var]) -> Var {
        assert!(!parts.is_empty(), "concat_cols: no parts");
        let r = self.shape(parts[0]).0;
        let mut cols = 0;
        for p in parts {
            let (pr, pc) = self.shape(*p);
            assert!(
                pr == r,
                "concat_cols: a part is {pr}x{pc} but the first has {r} rows"
            );
            cols += pc;
        }
        // Every column is copied over below.
        let mut out = self.buffer(r, cols);
        let mut at = 0;
        for p in parts {
            let v = &self.nodes[p.0].value;
            copy_into(out.as_mut().subcols_mut(at, v.ncols()), v.as_ref());
            at += v.ncols();
        }
        self.push(out, Op::Shape(Shape::ConcatCols(parts.to_vec())))
    }

    /// Rows `rows[0], rows[1], ...` of `x` side by side, as one row (`1 x (rows.len() cols)`):
    /// the values and gradients of `concat_cols` over a `slice_rows` of each, in one node.
    #[track_caller]
    pub fn rows_side_by_side(&mut self, x: Var, rows: &[usize]) -> Var {
        let v = &self.nodes[x.0].value;
        let (r, c) = (v.nrows(), v.ncols());
        if let Some(bad) = rows.iter().find(|&&i| i >= r) {
            panic!("rows_side_by_side: row {bad} of a {r}x{c} matrix");
        }
        let mut out = self.buffer(1, rows.len() * c);
        for (k, &row) in rows.iter().enumerate() {
            for j in 0..c {
                out[(0, k * c + j)] = v[(row, j)];
            }
        }
        self.push(
            out,
            Op::Shape(Shape::RowsSideBySide {
                x,
                rows: rows.to_vec(),
            }),
        )
    }

    /// The blocks of `len` rows of `x` starting at `starts[0], starts[1], ...`, stacked
    /// (`starts.len() len x cols`): the values and gradients of `concat_rows` over a
    /// `slice_rows` of each, in one node.
    #[track_caller]
    pub fn row_blocks(&mut self, x: Var, starts: &[usize], len: usize) -> Var {
        let v = &self.nodes[x.0].value;
        let (r, c) = (v.nrows(), v.ncols());
        if let Some(bad) = starts.iter().find(|&&s| s + len > r) {
            panic!("row_blocks: rows {bad}..{} of a {r}x{c} matrix", bad + len);
        }
        let mut out = self.buffer(starts.len() * len, c);
        for (k, &start) in starts.iter().enumerate() {
            copy_into(
                out.as_mut().subrows_mut(k * len, len),
                v.as_ref().subrows(start, len),
            );
        }
        self.push(
            out,
            Op::Shape(Shape::RowBlocks {
                x,
                starts: starts.to_vec(),
                len,
            }),
        )
    }

    /// A `1 x (rows c)` row as `rows x c`, its blocks of `c` one under another: the values and
    /// gradients of `concat_rows` over a `slice_cols` of each block, in one node.
    #[track_caller]
    pub fn fold_row(&mut self, x: Var, rows: usize) -> Var {
        let v = &self.nodes[x.0].value;
        assert!(
            v.nrows() == 1 && rows > 0 && v.ncols().is_multiple_of(rows),
            "fold_row: a {}x{} matrix into {rows} rows",
            v.nrows(),
            v.ncols()
        );
        let c = v.ncols() / rows;
        let out = self.filled_with(rows, c, |o, j| v[(0, o * c + j)]);
        self.push(out, Op::Shape(Shape::FoldRow { x, rows }))
    }

    /// Columns `index[0], index[1], ...` of `x` (repeats allowed; their gradients add up).
    #[track_caller]
    pub fn gather_cols(&mut self, x: Var, index: &[usize]) -> Var {
        let v = &self.nodes[x.0].value;
        if let Some(bad) = index.iter().find(|&&j| j >= v.ncols()) {
            panic!(
                "gather_cols: column {bad} of a {}x{} matrix",
                v.nrows(),
                v.ncols()
            );
        }
        let out = self.filled_with(v.nrows(), index.len(), |i, k| v[(i, index[k])]);
        self.push(
            out,
            Op::Shape(Shape::GatherCols {
                x,
                index: index.to_vec(),
            }),
        )
    }
}
