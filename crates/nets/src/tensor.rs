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

    /// The matrix, when `data` has `rows * cols` entries.
    pub fn to_mat(&self) -> Option<Mat<f64>> {
        (self.data.len() == self.rows * self.cols)
            .then(|| Mat::from_fn(self.rows, self.cols, |i, j| self.data[i + j * self.rows]))
    }
}
