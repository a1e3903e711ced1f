//! The precision of a tape's matrix products.
//!
//! Values, gradients and everything elementwise stay `f64`. With [`Products::F32`] each large
//! product (forward and both backward products, at least [`F32_MIN_MACS`] multiply-adds) rounds
//! its two factors to `f32`, multiplies them with faer's `f32` kernels, which hold twice as many
//! lanes per vector, and widens the result back: a mixed-precision setting for the networks'
//! wide layers, where the products are most of an update. Smaller products stay `f64`: rounding
//! their factors costs more than the narrower kernel saves.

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
    /// Factors rounded to `f32`, multiplied in `f32`, the result widened to `f64`, for products
    /// of at least [`F32_MIN_MACS`] multiply-adds; smaller ones in `f64`.
    F32,
}

/// Which factor of a product a scratch matrix holds.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Lhs,
    Rhs,
    Out,
}

/// The `f32` matrices of [`Products::F32`], kept by role and shape, so that a loop that records
/// the same computation allocates nothing after its first round. Each is allocated with zero
/// padding (see [`crate::padded_zeros`]: stale subnormal padding slows the kernels).
#[derive(Default)]
pub(crate) struct Scratch32 {
    mats: RefCell<HashMap<(Role, usize, usize), Mat<f32>>>,
}

impl Scratch32 {
    /// `dst = a b` with both factors rounded to `f32`.
    pub(crate) fn product(&self, mut dst: MatMut<'_, f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
        let mut mats = self.mats.borrow_mut();
        // Take the three scratch matrices out of the map (put back below), so that they can be
        // borrowed at once.
        let mut take = |role, r, c| {
            mats.remove(&(role, r, c))
                .unwrap_or_else(|| padded_zeros32(r, c))
        };
        let ((ta, a_t), (tb, b_t)) = (stored(a), stored(b));
        let (mut sa, mut sb) = (
            take(Role::Lhs, ta.nrows(), ta.ncols()),
            take(Role::Rhs, tb.nrows(), tb.ncols()),
        );
        let mut out = take(Role::Out, dst.nrows(), dst.ncols());
        narrow(sa.as_mut(), ta);
        narrow(sb.as_mut(), tb);
        // The stored matrix or its transpose, as the factor was given.
        let (fa, fb) = (as_given(sa.as_ref(), a_t), as_given(sb.as_ref(), b_t));
        matmul(out.as_mut(), Accum::Replace, fa, fb, 1.0f32, Par::Seq);
        for j in 0..dst.ncols() {
            let src = out.col_as_slice(j);
            for (d, s) in dst.as_mut().col_mut(j).iter_mut().zip(src) {
                *d = f64::from(*s);
            }
        }
        for (role, m) in [(Role::Lhs, sa), (Role::Rhs, sb), (Role::Out, out)] {
            mats.insert((role, m.nrows(), m.ncols()), m);
        }
    }
}

/// The matrix as it lies in memory and whether `m` is its transpose: `m` itself when stored
/// column by column (unit row stride), else its transpose (a transposed view of a column-major
/// matrix, as the backward products pass them).
fn stored(m: MatRef<'_, f64>) -> (MatRef<'_, f64>, bool) {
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

/// `dst = src` rounded to `f32`, column by column.
fn narrow(mut dst: MatMut<'_, f32>, src: MatRef<'_, f64>) {
    for j in 0..src.ncols() {
        let d = dst.as_mut().col_mut(j);
        match src.col(j).try_as_col_major() {
            Some(s) => {
                let d = d
                    .try_as_col_major_mut()
                    .expect("scratch columns are contiguous");
                for (d, s) in d.as_slice_mut().iter_mut().zip(s.as_slice()) {
                    *d = *s as f32;
                }
            }
            None => {
                for (d, s) in d.iter_mut().zip(src.col(j).iter()) {
                    *d = *s as f32;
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
