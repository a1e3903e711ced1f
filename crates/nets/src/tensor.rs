use faer::Mat;
use serde::{Deserialize, Serialize};

/// A matrix in a serialisable form: shape and column-major entries.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tensor {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Entries, column-major.
    pub data: Vec<f64>,
}

impl Tensor {
    /// Copies a matrix.
    pub fn from_mat(m: &Mat<f64>) -> Self {
        let data = (0..m.ncols())
            .flat_map(|j| m.col_as_slice(j).to_vec())
            .collect();
        Self {
            rows: m.nrows(),
            cols: m.ncols(),
            data,
        }
    }

    /// The matrix (with zero padding, as parameters have), when `data` has `rows * cols`
    /// entries.
    pub fn to_mat(&self) -> Option<Mat<f64>> {
        (self.data.len() == self.rows * self.cols).then(|| {
            let mut m = amcbf_tape::perf::padded_zeros(self.rows, self.cols);
            for j in 0..self.cols {
                m.col_as_slice_mut(j)
                    .copy_from_slice(&self.data[j * self.rows..(j + 1) * self.rows]);
            }
            m
        })
    }
}
