//! Every tape operation against central finite differences, on random shapes and values.

use amcbf_tape::{check_gradients, CustomOp, Mat, MatRef, Tape, Var};
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const EPS: f64 = 1e-6;
const TOL: f64 = 1e-6;

/// A random `r x c` matrix with entries in `[-2, 2]`, kept at least 0.05 away from zero so that
/// kinks (relu, abs) are not straddled by the finite difference.
fn random(rng: &mut StdRng, r: usize, c: usize) -> Mat<f64> {
    Mat::from_fn(r, c, |_, _| {
        let v: f64 = rng.random_range(0.05..2.0);
        if rng.random_bool(0.5) {
            v
        } else {
            -v
        }
    })
}

/// Every entry's bits, column after column.
fn bits(m: MatRef<'_, f64>) -> Vec<u64> {
    (0..m.ncols())
        .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)].to_bits()))
        .collect()
}

/// A scalar loss that weights every entry differently, so that no gradient is hidden by symmetry.
fn weighted_sum(tape: &mut Tape, x: Var) -> Var {
    let (r, c) = tape.shape(x);
    let w = tape.constant(Mat::from_fn(r, c, |i, j| {
        0.3 + 0.7 * ((i * 7 + j * 3) % 5) as f64
    }));
    let p = tape.mul(x, w);
    tape.sum(p)
}

fn assert_close(name: &str, inputs: &[Mat<f64>], build: impl Fn(&mut Tape, &[Var]) -> Var) {
    let check = check_gradients(inputs, EPS, build);
    assert!(check.max_rel_error < TOL, "{name}: {check:?}");
}

type UnaryFn = fn(&mut Tape, Var) -> Var;

proptest! {
    // A fixed seed: the same cases on every run (and in CI), like every other generator here.
    #![proptest_config(ProptestConfig {
        rng_seed: proptest::test_runner::RngSeed::Fixed(4),
        ..ProptestConfig::with_cases(24)
    })]

    #[test]
    fn unary_ops(seed in any::<u64>(), r in 1usize..5, c in 1usize..5) {
        let mut rng = StdRng::seed_from_u64(seed);
        let x = random(&mut rng, r, c);
        let ops: [(&str, UnaryFn); 17] = [
            ("sqrt", |t, x| { let a = t.abs(x); t.sqrt(a) }),
            ("recip", Tape::recip),
            ("ln", |t, x| { let a = t.abs(x); t.ln(a) }),
            ("clamp", |t, x| t.clamp(x, -1.0, 1.0)),
            ("scale", |t, x| t.scale(x, -1.7)),
            ("offset", |t, x| t.offset(x, 0.4)),
            ("neg", Tape::neg),
            ("relu", Tape::relu),
            ("tanh", Tape::tanh),
            ("softplus", Tape::softplus),
            ("sigmoid", Tape::sigmoid),
            ("abs", Tape::abs),
            ("exp", Tape::exp),
            ("square", Tape::square),
            ("sin", Tape::sin),
            ("cos", Tape::cos),
            ("sum_then_square", |t, x| { let s = t.sum(x); t.square(s) }),
        ];
        for (name, op) in ops {
            assert_close(name, std::slice::from_ref(&x), |t, v| { let y = op(t, v[0]); weighted_sum(t, y) });
        }
    }

    #[test]
    fn binary_ops(seed in any::<u64>(), r in 1usize..5, c in 1usize..5) {
        let mut rng = StdRng::seed_from_u64(seed);
        let (a, b) = (random(&mut rng, r, c), random(&mut rng, r, c));
        assert_close("add", &[a.clone(), b.clone()], |t, v| { let y = t.add(v[0], v[1]); weighted_sum(t, y) });
        assert_close("sub", &[a.clone(), b.clone()], |t, v| { let y = t.sub(v[0], v[1]); weighted_sum(t, y) });
        assert_close("mul", &[a, b], |t, v| { let y = t.mul(v[0], v[1]); weighted_sum(t, y) });
    }

    #[test]
    fn matmul(seed in any::<u64>(), r in 1usize..5, k in 1usize..5, c in 1usize..5) {
        let mut rng = StdRng::seed_from_u64(seed);
        let (a, b) = (random(&mut rng, r, k), random(&mut rng, k, c));
        assert_close("matmul", &[a, b], |t, v| { let y = t.matmul(v[0], v[1]); weighted_sum(t, y) });
    }

    #[test]
    fn broadcasts(seed in any::<u64>(), r in 1usize..5, c in 1usize..5) {
        let mut rng = StdRng::seed_from_u64(seed);
        let a = random(&mut rng, r, c);
        let (col, row) = (random(&mut rng, r, 1), random(&mut rng, 1, c));
        assert_close("add_col", &[a.clone(), col.clone()], |t, v| { let y = t.add_col(v[0], v[1]); weighted_sum(t, y) });
        assert_close("mul_col", &[a.clone(), col], |t, v| { let y = t.mul_col(v[0], v[1]); weighted_sum(t, y) });
        assert_close("add_row", &[a.clone(), row.clone()], |t, v| { let y = t.add_row(v[0], v[1]); weighted_sum(t, y) });
        assert_close("mul_row", &[a, row], |t, v| { let y = t.mul_row(v[0], v[1]); weighted_sum(t, y) });
    }

    #[test]
    fn reductions(seed in any::<u64>(), r in 1usize..5, c in 1usize..5) {
        let mut rng = StdRng::seed_from_u64(seed);
        let a = random(&mut rng, r, c);
        let ops: [(&str, UnaryFn); 6] = [
            ("sum", Tape::sum), ("mean", Tape::mean),
            ("sum_rows", Tape::sum_rows), ("mean_rows", Tape::mean_rows),
            ("sum_cols", Tape::sum_cols), ("mean_cols", Tape::mean_cols),
        ];
        for (name, op) in ops {
            assert_close(name, std::slice::from_ref(&a), |t, v| { let y = op(t, v[0]); let y = t.square(y); weighted_sum(t, y) });
        }
    }

    #[test]
    fn shapes(seed in any::<u64>(), r in 2usize..6, c in 2usize..6) {
        let mut rng = StdRng::seed_from_u64(seed);
        let a = random(&mut rng, r, c);
        let b = random(&mut rng, r, c);
        assert_close("slice_rows", std::slice::from_ref(&a), |t, v| { let y = t.slice_rows(v[0], 1, r - 1); weighted_sum(t, y) });
        assert_close("slice_cols", std::slice::from_ref(&a), |t, v| { let y = t.slice_cols(v[0], 1, c - 1); weighted_sum(t, y) });
        assert_close("concat_rows", &[a.clone(), b.clone()], |t, v| { let y = t.concat_rows(&[v[0], v[1], v[0]]); weighted_sum(t, y) });
        assert_close("concat_cols", &[a.clone(), b], |t, v| { let y = t.concat_cols(&[v[1], v[0]]); weighted_sum(t, y) });
        // Slices of one input whose gradients overlap and add up with a full use of it (the
        // backward adds each slice's block into the input's gradient in place).
        assert_close("overlapping slices", std::slice::from_ref(&a), |t, v| {
            let top = t.slice_rows(v[0], 0, r - 1);
            let bottom = t.slice_rows(v[0], 1, r - 1);
            let rows = t.mul(top, bottom);
            let left = t.slice_cols(v[0], 0, c - 1);
            let right = t.slice_cols(v[0], 1, c - 1);
            let cols = t.concat_cols(&[left, right]);
            let whole = t.square(v[0]);
            let (rows, cols, whole) = (weighted_sum(t, rows), weighted_sum(t, cols), weighted_sum(t, whole));
            let sum = t.add(rows, cols);
            t.add(sum, whole)
        });
        let rows: Vec<usize> = (0..r + 1).map(|k| (k * 5 + seed as usize) % r).collect();
        assert_close("rows_side_by_side", std::slice::from_ref(&a), |t, v| {
            let y = t.rows_side_by_side(v[0], &rows);
            let y = t.square(y);
            weighted_sum(t, y)
        });
        let starts: Vec<usize> = (0..3).map(|k| (k * 3 + seed as usize) % (r - 1)).collect();
        assert_close("row_blocks", std::slice::from_ref(&a), |t, v| {
            let y = t.row_blocks(v[0], &starts, 2);
            let y = t.square(y);
            weighted_sum(t, y)
        });
        let row = random(&mut rng, 1, r * c);
        assert_close("fold_row", std::slice::from_ref(&row), |t, v| {
            let y = t.fold_row(v[0], r);
            let y = t.square(y);
            weighted_sum(t, y)
        });
        let index: Vec<usize> = (0..c + 2).map(|k| (k * 3 + seed as usize) % c).collect();
        assert_close("gather_cols", &[a], |t, v| { let y = t.gather_cols(v[0], &index); let y = t.square(y); weighted_sum(t, y) });
    }

    #[test]
    fn mlp_loss(seed in any::<u64>(), batch in 1usize..6) {
        // 3 -> 5 (tanh) -> 4 (softplus) -> 2, squared error against a target.
        let mut rng = StdRng::seed_from_u64(seed);
        let inputs = vec![
            random(&mut rng, 3, batch),
            random(&mut rng, 5, 3), random(&mut rng, 5, 1),
            random(&mut rng, 4, 5), random(&mut rng, 4, 1),
            random(&mut rng, 2, 4), random(&mut rng, 2, 1),
            random(&mut rng, 2, batch),
        ];
        assert_close("mlp", &inputs, |t, v| {
            let h = t.matmul(v[1], v[0]);
            let h = t.add_col(h, v[2]);
            let h = t.tanh(h);
            let h = t.matmul(v[3], h);
            let h = t.add_col(h, v[4]);
            let h = t.softplus(h);
            let y = t.matmul(v[5], h);
            let y = t.add_col(y, v[6]);
            let e = t.sub(y, v[7]);
            let e = t.square(e);
            t.mean(e)
        });
    }
}

#[test]
fn reused_node_accumulates_its_gradient() {
    // L = sum(x * x + 3 x) uses x three times: dL/dx = 2 x + 3.
    let mut tape = Tape::new();
    let x = tape.leaf(Mat::from_fn(2, 3, |i, j| i as f64 - j as f64 * 0.5));
    let xx = tape.mul(x, x);
    let x3 = tape.scale(x, 3.0);
    let s = tape.add(xx, x3);
    let loss = tape.sum(s);
    let g = tape.backward(loss).wrt(x);
    for i in 0..2 {
        for j in 0..3 {
            let xv = i as f64 - j as f64 * 0.5;
            assert_eq!(g[(i, j)], 2.0 * xv + 3.0);
        }
    }
}

#[test]
fn constants_receive_no_gradient_and_inference_records_nothing() {
    let mut tape = Tape::new();
    let x = tape.leaf(Mat::from_fn(1, 1, |_, _| 2.0));
    let c = tape.constant(Mat::from_fn(1, 1, |_, _| 5.0));
    let y = tape.mul(x, c);
    let grads = tape.backward(y);
    assert_eq!(grads.wrt(x)[(0, 0)], 5.0);
    assert!(grads.get(c).is_none());

    let mut inference = Tape::inference();
    let x = inference.leaf(Mat::from_fn(1, 1, |_, _| 2.0));
    let y = inference.square(x);
    assert_eq!(inference.scalar(y), 4.0);
    assert_eq!(inference.mode(), amcbf_tape::Mode::Inference);
}

/// `y = A x` per column with a fixed matrix `A`, differentiated by its own vector-Jacobian product.
struct FixedLinear {
    a: Mat<f64>,
}

impl CustomOp for FixedLinear {
    fn name(&self) -> &str {
        "fixed_linear"
    }
    fn forward(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        &self.a * inputs[0]
    }
    fn backward(
        &self,
        _inputs: &[MatRef<'_, f64>],
        _output: MatRef<'_, f64>,
        grad: MatRef<'_, f64>,
    ) -> Vec<Option<Mat<f64>>> {
        vec![Some(self.a.transpose() * grad)]
    }
}

#[test]
fn custom_operation_brings_its_own_vjp() {
    let mut rng = StdRng::seed_from_u64(7);
    let a = random(&mut rng, 3, 2);
    let x = random(&mut rng, 2, 4);
    assert_close("custom", &[x], |t, v| {
        let y = t.custom(Box::new(FixedLinear { a: a.clone() }), &[v[0]]);
        let y = t.tanh(y);
        weighted_sum(t, y)
    });
}

/// Counts which forward a node got (shared with the test through an `Arc`).
struct Counted {
    full: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    values: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl CustomOp for Counted {
    fn name(&self) -> &str {
        "counted"
    }
    fn forward(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        self.full.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        inputs[0].to_owned()
    }
    fn forward_values(&mut self, inputs: &[MatRef<'_, f64>]) -> Mat<f64> {
        self.values
            .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        inputs[0].to_owned()
    }
    fn backward(
        &self,
        _inputs: &[MatRef<'_, f64>],
        _output: MatRef<'_, f64>,
        grad: MatRef<'_, f64>,
    ) -> Vec<Option<Mat<f64>>> {
        vec![Some(grad.to_owned())]
    }
}

#[test]
fn a_custom_op_computes_values_only_where_no_gradient_can_pass() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;
    let (full, values) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let op = || {
        Box::new(Counted {
            full: Arc::clone(&full),
            values: Arc::clone(&values),
        })
    };
    let counts = || (full.load(Ordering::SeqCst), values.load(Ordering::SeqCst));
    let x = Mat::from_fn(2, 3, |i, j| (i + 2 * j) as f64);
    // Recording, on a leaf: the full forward, and the gradient passes.
    let mut tape = Tape::new();
    let leaf = tape.leaf(x.clone());
    let y = tape.custom(op(), &[leaf]);
    let loss = tape.sum(y);
    assert!(tape.backward(loss).get(leaf).is_some());
    assert_eq!(counts(), (1, 0));
    // Recording, on a constant, and on an inference tape: values only.
    let c = tape.constant(x.clone());
    tape.custom(op(), &[c]);
    assert_eq!(counts(), (1, 1));
    let mut inference = Tape::inference();
    let leaf = inference.leaf(x);
    inference.custom(op(), &[leaf]);
    assert_eq!(counts(), (1, 2));
}

#[test]
fn the_pool_keeps_no_more_than_a_round_asks_for() {
    // Each round a custom op brings a fresh matrix of a shape no operation asks for; the tanh
    // and the sum ask for theirs. What the tape keeps must not grow from round to round.
    let x = Mat::from_fn(3, 5, |i, j| 0.1 * (i + j) as f64);
    let a = Mat::from_fn(7, 3, |i, j| 0.2 * i as f64 - 0.1 * j as f64);
    let mut tape = Tape::new();
    let mut kept = Vec::new();
    for _ in 0..6 {
        tape.clear();
        let xv = tape.leaf_from(x.as_ref());
        let y = tape.custom(Box::new(FixedLinear { a: a.clone() }), &[xv]);
        let t = tape.tanh(y);
        let loss = tape.sum(t);
        let grads = tape.backward(loss);
        tape.recycle(grads);
        kept.push(tape.kept_entries());
    }
    assert!(kept[2..].windows(2).all(|w| w[0] == w[1]), "{kept:?}");
}

#[test]
#[should_panic(expected = "matmul: lhs is 2x3 and rhs is 2x3")]
fn shape_mismatch_names_both_shapes() {
    let mut tape = Tape::new();
    let a = tape.leaf(Mat::zeros(2, 3));
    let b = tape.leaf(Mat::zeros(2, 3));
    tape.matmul(a, b);
}

#[test]
fn rows_side_by_side_has_the_bits_of_slices_concatenated() {
    let mut rng = StdRng::seed_from_u64(31);
    let a = random(&mut rng, 5, 4);
    let rows = [3, 0, 4, 1];
    let run = |fused: bool| {
        let mut t = Tape::new();
        let x = t.leaf(a.clone());
        // Another use of x first, so that the rows' gradients add to an existing one.
        let sq = t.square(x);
        let y = if fused {
            t.rows_side_by_side(x, &rows)
        } else {
            let parts: Vec<Var> = rows.iter().map(|&i| t.slice_rows(x, i, 1)).collect();
            t.concat_cols(&parts)
        };
        let y3 = t.tanh(y);
        let (s1, s2) = (weighted_sum(&mut t, sq), weighted_sum(&mut t, y3));
        let loss = t.add(s1, s2);
        let g = t.backward(loss);
        (bits(t.value(y)), bits(g.wrt(x).as_ref()))
    };
    assert_eq!(run(true), run(false));
}

#[test]
fn row_blocks_and_fold_row_have_the_bits_of_slices_concatenated() {
    let mut rng = StdRng::seed_from_u64(32);
    let a = random(&mut rng, 7, 4);
    let starts = [4, 0, 2];
    let run = |fused: bool| {
        let mut t = Tape::new();
        let x = t.leaf(a.clone());
        let sq = t.square(x);
        let flat = t.rows_side_by_side(x, &[1, 5, 6]);
        let (blocks, folded) = if fused {
            (t.row_blocks(x, &starts, 3), t.fold_row(flat, 3))
        } else {
            let parts: Vec<Var> = starts.iter().map(|&s| t.slice_rows(x, s, 3)).collect();
            let cols: Vec<Var> = (0..3).map(|o| t.slice_cols(flat, o * 4, 4)).collect();
            (t.concat_rows(&parts), t.concat_rows(&cols))
        };
        let (b3, f3) = (t.tanh(blocks), t.sin(folded));
        let (s1, s2, s3) = (
            weighted_sum(&mut t, sq),
            weighted_sum(&mut t, b3),
            weighted_sum(&mut t, f3),
        );
        let s12 = t.add(s1, s2);
        let loss = t.add(s12, s3);
        let g = t.backward(loss);
        (
            bits(t.value(blocks)),
            bits(t.value(folded)),
            bits(g.wrt(x).as_ref()),
        )
    };
    assert_eq!(run(true), run(false));
}
