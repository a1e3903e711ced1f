//! `Products::F32`: large products in `f32` (within `f32`'s rounding of the `f64` result),
//! small ones exactly `f64`, and the default exactly `f64`.

use amcbf_tape::perf::F32_MIN_MACS;
use amcbf_tape::{Activation, Mat, Products, Tape};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn random(rng: &mut StdRng, r: usize, c: usize) -> Mat<f64> {
    Mat::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

/// A layer `tanh(W x + b)` and a weighted sum of it, its value and the gradients with respect
/// to `W`, `x` and `b`, on a tape with `products`.
fn layer(products: Products, w: &Mat<f64>, x: &Mat<f64>, b: &Mat<f64>) -> [Mat<f64>; 4] {
    let mut tape = Tape::new().with_products(products);
    let (vw, vx, vb) = (
        tape.leaf_from(w.as_ref()),
        tape.leaf_from(x.as_ref()),
        tape.leaf_from(b.as_ref()),
    );
    let y = tape.affine(vw, vx, vb, Activation::Tanh);
    // A second product with y as its right factor: its backward takes y's transpose.
    let r = Mat::from_fn(1, w.nrows(), |_, i| 1.0 + 0.01 * i as f64);
    let vr = tape.constant(r);
    let z = tape.matmul(vr, y);
    let loss = tape.sum(z);
    let value = tape.value(y).to_owned();
    let g = tape.backward(loss);
    [
        value,
        g.wrt(vw).to_owned(),
        g.wrt(vx).to_owned(),
        g.wrt(vb).to_owned(),
    ]
}

fn largest_gap(a: &Mat<f64>, b: &Mat<f64>) -> (f64, f64) {
    let mut gap: f64 = 0.0;
    let mut scale: f64 = 0.0;
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            gap = gap.max((a[(i, j)] - b[(i, j)]).abs());
            scale = scale.max(a[(i, j)].abs());
        }
    }
    (gap, scale)
}

#[test]
fn large_products_in_f32_agree_with_f64_to_f32_rounding() {
    let mut rng = StdRng::seed_from_u64(3);
    // 128 x 64 weights on a batch of 64: 524,288 multiply-adds, above the threshold.
    let (w, x, b) = (
        random(&mut rng, 128, 64),
        random(&mut rng, 64, 64),
        random(&mut rng, 128, 1),
    );
    const { assert!(128 * 64 * 64 >= F32_MIN_MACS) };
    let exact = layer(Products::F64, &w, &x, &b);
    let rounded = layer(Products::F32, &w, &x, &b);
    for (k, (e, r)) in exact.iter().zip(&rounded).enumerate() {
        let (gap, scale) = largest_gap(e, r);
        // A 64-term dot product of factors each rounded by 2^-24 relative: a few 1e-7 of
        // the terms' size (at most 64 here), far below 1e-4.
        assert!(gap <= 1e-4 * scale.max(1.0), "output {k}: gap {gap}");
        // And rounding happened: the f32 path is not the f64 one.
        if k < 2 {
            assert!(gap > 0.0, "output {k} is bit-identical to f64");
        }
    }
}

#[test]
fn small_products_and_the_default_stay_f64_bit_for_bit() {
    let mut rng = StdRng::seed_from_u64(5);
    // 16 x 16 weights on a batch of 64: 16,384 multiply-adds, below the threshold.
    let (w, x, b) = (
        random(&mut rng, 16, 16),
        random(&mut rng, 16, 64),
        random(&mut rng, 16, 1),
    );
    const { assert!(16 * 16 * 64 < F32_MIN_MACS) };
    let exact = layer(Products::F64, &w, &x, &b);
    assert_eq!(exact, layer(Products::F32, &w, &x, &b));
    assert_eq!(Tape::new().products(), Products::F64);
    assert_eq!(Tape::inference().products(), Products::F64);
}

#[test]
fn f32_products_give_the_same_bits_on_a_recycled_tape() {
    let mut rng = StdRng::seed_from_u64(8);
    let (w, x) = (random(&mut rng, 128, 64), random(&mut rng, 64, 64));
    let mut tape = Tape::inference().with_products(Products::F32);
    let mut first = None;
    for _ in 0..3 {
        tape.clear();
        let (vw, vx) = (
            tape.constant_from(w.as_ref()),
            tape.constant_from(x.as_ref()),
        );
        let y = tape.matmul(vw, vx);
        let v = tape.value(y).to_owned();
        match &first {
            None => first = Some(v),
            Some(f) => assert_eq!(f, &v),
        }
    }
}

#[test]
fn the_product_log_holds_each_product_with_its_shape_layout_and_precision() {
    use amcbf_tape::perf::{log_products, ProductReplay, ProductShape};
    let mut rng = StdRng::seed_from_u64(4);
    let (w, x, b) = (
        random(&mut rng, 128, 64),
        random(&mut rng, 64, 64),
        random(&mut rng, 128, 1),
    );
    let shape = |m, k, n, lhs_transposed, rhs_transposed, f32| ProductShape {
        m,
        k,
        n,
        lhs_transposed,
        rhs_transposed,
        f32,
    };
    // Forward W x and r y; backward d(r) = dz y^T (1x64 by 64x128), d(y) = r^T dz,
    // dW = g x^T, dx = W^T g: in the order the tape computes them.
    let (_, f64s) = log_products(|| layer(Products::F64, &w, &x, &b));
    let expected = |big_f32| {
        vec![
            shape(128, 64, 64, false, false, big_f32),
            shape(1, 128, 64, false, false, false),
            shape(128, 1, 64, true, false, false),
            shape(128, 64, 64, false, true, big_f32),
            shape(64, 128, 64, true, false, big_f32),
        ]
    };
    assert_eq!(f64s, expected(false));
    // In f32, the three large ones are the f32 ones; nothing is logged outside the call.
    let (_, f32s) = log_products(|| layer(Products::F32, &w, &x, &b));
    assert_eq!(f32s, expected(true));
    let _ = layer(Products::F64, &w, &x, &b);
    let (_, nested) = log_products(|| {
        let (_, inner) = log_products(|| layer(Products::F64, &w, &x, &b));
        assert_eq!(inner.len(), 5);
        layer(Products::F64, &w, &x, &b)
    });
    assert_eq!(nested.len(), 5, "the inner call takes its own products");
    assert_eq!(
        f64s.iter().map(ProductShape::macs).sum::<usize>(),
        3 * 128 * 64 * 64 + 2 * 128 * 64
    );
    // The replay runs the same products on matrices of those shapes.
    let mut replay = ProductReplay::new(&f64s);
    replay.run_f64();
    replay.run_f32();
}

/// A three-step rollout `x_{k+1} = tanh(W x_k + b)` and the gradients of its sum with respect to
/// `W`, `x_0` and `b`, on an `f32` tape: `W` shared by every step (one node), or a fresh copy of
/// it recorded for each step (a node of its own), and the same values for `new`'s weights after
/// a first recording with `old`'s on the same tape.
fn rollout(
    tape: &mut Tape,
    shared: bool,
    w: &Mat<f64>,
    x: &Mat<f64>,
    b: &Mat<f64>,
) -> Vec<Mat<f64>> {
    tape.clear();
    let (vw, vx, vb) = (
        tape.leaf_from(w.as_ref()),
        tape.leaf_from(x.as_ref()),
        tape.leaf_from(b.as_ref()),
    );
    let mut h = vx;
    let mut copies = Vec::new();
    for _ in 0..3 {
        let wk = if shared {
            vw
        } else {
            let c = tape.leaf_from(w.as_ref());
            copies.push(c);
            c
        };
        h = tape.affine(wk, h, vb, Activation::Tanh);
    }
    let loss = tape.sum(h);
    let g = tape.backward(loss);
    let gw = if shared {
        g.wrt(vw).to_owned()
    } else {
        let mut sum = g.wrt(copies[0]).to_owned();
        for c in &copies[1..] {
            sum += g.wrt(*c);
        }
        sum
    };
    vec![
        tape.value(h).to_owned(),
        gw,
        g.wrt(vx).to_owned(),
        g.wrt(vb).to_owned(),
    ]
}

#[test]
fn an_f32_factor_used_by_several_products_is_rounded_as_each_alone_would_round_it() {
    let mut rng = StdRng::seed_from_u64(9);
    let (w, x, b) = (
        random(&mut rng, 64, 64),
        random(&mut rng, 64, 64),
        random(&mut rng, 64, 1),
    );
    const { assert!(64 * 64 * 64 >= F32_MIN_MACS) };
    let mut tape = Tape::new().with_products(Products::F32);
    // The shared weight's copy serves three forward and three backward products; the copies
    // each serve one of each. Same bits (the gradients of the copies summed in the order the
    // shared node's accumulate: last step first).
    let shared = rollout(&mut tape, true, &w, &x, &b);
    let mut fresh = Tape::new().with_products(Products::F32);
    let apart = rollout(&mut fresh, false, &w, &x, &b);
    assert_eq!(shared[0], apart[0], "values");
    assert_eq!(shared[2], apart[2], "gradient wrt x_0");
    assert_eq!(shared[3], apart[3], "gradient wrt b");
    let (gap, scale) = largest_gap(&shared[1], &apart[1]);
    assert!(gap <= 1e-15 * scale.max(1.0), "gradient wrt W: {gap}");
    // And far from f64: the products did run in f32.
    let mut exact = Tape::new();
    let f64s = rollout(&mut exact, true, &w, &x, &b);
    assert_ne!(shared[0], f64s[0]);
    // A later recording on the same tape, other weights at the same node indices, gives what a
    // fresh tape gives: no rounded copy outlives its recording.
    let w2 = random(&mut rng, 64, 64);
    let again = rollout(&mut tape, true, &w2, &x, &b);
    let fresh2 = rollout(
        &mut Tape::new().with_products(Products::F32),
        true,
        &w2,
        &x,
        &b,
    );
    assert_eq!(again, fresh2);
}
