//! Gradients through operations whose other input is a constant (the case every model has: a
//! weight times fixed data), and the shape checks of the broadcasts.

use amcbf_tape::{check_gradients, Activation, Mat, Tape};

#[test]
fn a_gradient_flows_through_an_operation_with_a_constant_input() {
    let x = Mat::from_fn(3, 2, |i, j| 0.3 * i as f64 - 0.7 * j as f64 + 0.1);
    let check = check_gradients(std::slice::from_ref(&x), 1e-6, |t, v| {
        let c = t.constant(Mat::from_fn(3, 2, |i, j| 1.0 + 0.5 * (i + j) as f64));
        let col = t.constant(Mat::from_fn(3, 1, |i, _| 0.2 * i as f64 - 0.1));
        let w = t.constant(Mat::from_fn(2, 3, |i, j| (i as f64 - j as f64) * 0.4));
        let a = t.mul(v[0], c); // binary, constant second
        let b = t.add_col(a, col); // broadcast, constant vector
        let m = t.matmul(w, b); // matmul, constant first
        let extra = t.constant(Mat::from_fn(1, 2, |_, j| j as f64 - 0.5));
        let s = t.concat_rows(&[m, extra]); // a shape op with a constant part
                                            // A layer with fixed weights and bias: only its input carries a gradient.
        let fixed_w = t.constant(Mat::from_fn(2, 3, |i, j| 0.3 * (i + 2 * j) as f64 - 0.4));
        let fixed_b = t.constant(Mat::from_fn(2, 1, |i, _| 0.1 * i as f64));
        let l = t.affine(fixed_w, b, fixed_b, Activation::Tanh);
        let sq = t.square(s);
        let total = t.sum(sq);
        let tl = t.sum(l);
        t.add(total, tl)
    });
    let (err, largest) = check.scaled_error(0..1);
    assert!(largest > 0.1, "no gradient reached x: {check:?}");
    assert!(err < 1e-6, "{check:?}");
}

#[test]
#[should_panic(expected = "AddCol: matrix is 3x2, so the vector must be 3x1, got 2x1")]
fn a_column_of_the_wrong_length_is_refused() {
    let mut t = Tape::new();
    let a = t.leaf(Mat::zeros(3, 2));
    let b = t.leaf(Mat::zeros(2, 1));
    t.add_col(a, b);
}

#[test]
#[should_panic(expected = "MulRow: matrix is 3x2, so the vector must be 1x2, got 1x3")]
fn a_row_of_the_wrong_length_is_refused() {
    let mut t = Tape::new();
    let a = t.leaf(Mat::zeros(3, 2));
    let b = t.leaf(Mat::zeros(1, 3));
    t.mul_row(a, b);
}
