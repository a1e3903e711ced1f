//! The fused layer `Tape::affine` against finite differences and against the same layer
//! recorded as three nodes (bit for bit), and the tape's recycled memory: a round recorded on a
//! cleared tape gives bit-identical values and gradients to a fresh tape.

use amcbf_tape::{check_gradients, Activation, Mat, Tape, Var};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Entries in `[-2, 2]`, at least 0.05 from zero (no kink is straddled by a finite difference).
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

const ACTIVATIONS: [Activation; 5] = [
    Activation::Identity,
    Activation::Relu,
    Activation::Tanh,
    Activation::Softplus,
    Activation::Sigmoid,
];

/// `act(W x + b)` as the three separate nodes.
fn unfused(tape: &mut Tape, w: Var, x: Var, b: Var, act: Activation) -> Var {
    let p = tape.matmul(w, x);
    let pre = tape.add_col(p, b);
    match act {
        Activation::Identity => pre,
        Activation::Relu => tape.relu(pre),
        Activation::Tanh => tape.tanh(pre),
        Activation::Softplus => tape.softplus(pre),
        Activation::Sigmoid => tape.sigmoid(pre),
    }
}

/// A loss that weights every entry differently.
fn weighted(tape: &mut Tape, y: Var) -> Var {
    let (r, c) = tape.shape(y);
    let w = tape.constant(Mat::from_fn(r, c, |i, j| {
        0.3 + 0.7 * ((i * 7 + j * 3) % 5) as f64
    }));
    let p = tape.mul(y, w);
    tape.sum(p)
}

fn bits(m: amcbf_tape::MatRef<'_, f64>) -> Vec<u64> {
    (0..m.ncols())
        .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)].to_bits()))
        .collect()
}

#[test]
fn affine_matches_finite_differences_for_every_activation() {
    let mut rng = StdRng::seed_from_u64(11);
    for act in ACTIVATIONS {
        for (out, inp, batch) in [(1, 1, 1), (4, 3, 5), (7, 2, 9)] {
            let inputs = [
                random(&mut rng, out, inp),
                random(&mut rng, inp, batch),
                random(&mut rng, out, 1),
            ];
            let check = check_gradients(&inputs, 1e-6, |t, v| {
                let y = t.affine(v[0], v[1], v[2], act);
                weighted(t, y)
            });
            assert!(
                check.max_rel_error < 1e-6,
                "{act:?} {out}x{inp}x{batch}: {check:?}"
            );
        }
    }
}

#[test]
fn affine_is_bit_identical_to_the_three_nodes_it_fuses() {
    let mut rng = StdRng::seed_from_u64(12);
    // A small layer, and the shapes of the actor's and critic's layers (their products run
    // other kernels, some with sums long enough that any reordering shows in the bits).
    let shapes = [(6, 4), (128, 8), (64, 128), (3, 64), (1, 64)];
    for (act, (out, inp)) in ACTIVATIONS
        .into_iter()
        .flat_map(|act| shapes.map(|shape| (act, shape)))
    {
        let (w, x, b) = (
            random(&mut rng, out, inp),
            random(&mut rng, inp, 64),
            random(&mut rng, out, 1),
        );
        let run = |fused: bool| {
            let mut tape = Tape::new();
            let (wv, xv, bv) = (
                tape.leaf(w.clone()),
                tape.leaf(x.clone()),
                tape.leaf(b.clone()),
            );
            let y = if fused {
                tape.affine(wv, xv, bv, act)
            } else {
                unfused(&mut tape, wv, xv, bv, act)
            };
            // x is used twice, so its gradient accumulates across two consumers.
            let y2 = tape.affine(wv, xv, bv, Activation::Tanh);
            let s = tape.add(y, y2);
            let loss = weighted(&mut tape, s);
            let g = tape.backward(loss);
            [
                bits(tape.value(y)),
                bits(g.get(wv).unwrap()),
                bits(g.get(xv).unwrap()),
                bits(g.get(bv).unwrap()),
            ]
        };
        assert_eq!(run(true), run(false), "{act:?} {out}x{inp}");
    }
}

#[test]
fn a_shape_mismatch_names_all_three_shapes() {
    let r = std::panic::catch_unwind(|| {
        let mut tape = Tape::new();
        let w = tape.leaf(Mat::zeros(3, 2));
        let x = tape.leaf(Mat::zeros(4, 5));
        let b = tape.leaf(Mat::zeros(3, 1));
        tape.affine(w, x, b, Activation::Relu);
    });
    let msg = *r.unwrap_err().downcast::<String>().unwrap();
    assert!(
        msg.contains("3x2") && msg.contains("4x5") && msg.contains("3x1"),
        "{msg}"
    );
}

/// Every kind of operation, so that each one's recycled buffers are exercised.
fn round(tape: &mut Tape, w: &Mat<f64>, x: &Mat<f64>, b: &Mat<f64>) -> Vec<Vec<u64>> {
    tape.clear();
    let (wv, bv) = (tape.leaf_from(w.as_ref()), tape.leaf_from(b.as_ref()));
    let xv = tape.constant_from(x.as_ref());
    let h = tape.affine(wv, xv, bv, Activation::Relu);
    let m = tape.matmul(wv, xv);
    let a = tape.add_col(m, bv);
    let t = tape.tanh(a);
    let top = tape.slice_rows(t, 0, 2);
    let rest = tape.slice_rows(h, 2, 4);
    let both = tape.concat_rows(&[top, rest]);
    let left = tape.slice_cols(both, 0, 3);
    let right = tape.slice_cols(both, 3, 5);
    let side = tape.concat_cols(&[right, left]);
    let g = tape.gather_cols(side, &[1, 1, 0, 7]);
    let p = tape.mul(side, both);
    let s = tape.sub(p, h);
    let r = tape.sum_rows(s);
    let sc = tape.mul_col(s, r);
    let cs = tape.sum_cols(sc);
    let rw = tape.mul_row(sc, cs);
    let e = tape.square(rw);
    let total = tape.mean(e);
    let gs = tape.sum(g);
    let loss = tape.add(total, gs);
    let grads = tape.backward(loss);
    let out = vec![
        bits(tape.value(loss)),
        bits(grads.get(wv).unwrap()),
        bits(grads.get(bv).unwrap()),
    ];
    tape.recycle(grads);
    out
}

#[test]
fn recycled_memory_gives_the_same_bits_as_a_fresh_tape() {
    let mut rng = StdRng::seed_from_u64(13);
    let (w, x, b) = (
        random(&mut rng, 6, 4),
        random(&mut rng, 4, 8),
        random(&mut rng, 6, 1),
    );
    let fresh = round(&mut Tape::new(), &w, &x, &b);
    let mut tape = Tape::new();
    for k in 0..5 {
        assert_eq!(round(&mut tape, &w, &x, &b), fresh, "round {k}");
    }
    // Other values on the same recycled buffers: still what a fresh tape computes.
    let w2 = random(&mut rng, 6, 4);
    assert_eq!(
        round(&mut tape, &w2, &x, &b),
        round(&mut Tape::new(), &w2, &x, &b)
    );
}

#[test]
fn a_frozen_layer_gives_the_bits_of_the_bound_one_and_its_input_gradient() {
    let mut rng = StdRng::seed_from_u64(17);
    let w = random(&mut rng, 5, 4);
    let b = random(&mut rng, 5, 1);
    // A bias read through a strided view (a row of a matrix, transposed) takes the other path.
    let b_row = random(&mut rng, 1, 5);
    let x = random(&mut rng, 4, 6);
    for act in ACTIVATIONS {
        for bias in [b.as_ref(), b_row.as_ref().transpose()] {
            let owned = Mat::from_fn(5, 1, |i, _| bias[(i, 0)]);
            // The reference: bound as constants, the input differentiable.
            let mut bound = Tape::new();
            let (wv, bv) = (bound.constant(w.clone()), bound.constant(owned));
            let xv = bound.leaf(x.clone());
            let y = bound.affine(wv, xv, bv, act);
            let loss = weighted(&mut bound, y);
            let g = bound.backward(loss);
            // Frozen with a differentiable input, with a constant one, and on an inference tape.
            let mut tape = Tape::new();
            let xv2 = tape.leaf(x.clone());
            let y2 = tape.affine_frozen(w.as_ref(), xv2, bias, act);
            let loss2 = weighted(&mut tape, y2);
            let g2 = tape.backward(loss2);
            assert_eq!(bits(tape.value(y2)), bits(bound.value(y)), "{act:?}");
            assert_eq!(
                bits(g2.wrt(xv2).as_ref()),
                bits(g.wrt(xv).as_ref()),
                "{act:?}"
            );
            for mut t in [Tape::new(), Tape::inference()] {
                let xc = t.constant(x.clone());
                let y3 = t.affine_frozen(w.as_ref(), xc, bias, act);
                assert_eq!(bits(t.value(y3)), bits(bound.value(y)), "{act:?}");
            }
        }
    }
}

#[test]
fn clear_returning_hands_back_the_values_moved_onto_the_tape() {
    let mut rng = StdRng::seed_from_u64(21);
    let (w, x) = (random(&mut rng, 4, 3), random(&mut rng, 3, 5));
    let mut tape = Tape::new();
    let wv = tape.leaf(w.clone());
    let xv = tape.constant(x.clone());
    let y = tape.matmul(wv, xv);
    let loss = weighted(&mut tape, y);
    let g = tape.backward(loss);
    assert_eq!(g.wrt(wv).nrows(), 4);
    tape.recycle(g);
    let back = tape.clear_returning(&[xv, wv, xv]);
    assert!(tape.is_empty());
    assert_eq!(bits(back[0].as_ref()), bits(x.as_ref()));
    assert_eq!(bits(back[1].as_ref()), bits(w.as_ref()));
    // Listed twice: the second time there is nothing left to hand back.
    assert_eq!((back[2].nrows(), back[2].ncols()), (0, 0));
}

/// The padded constructors change no visible entry: `padded_zeros` is zeros of the shape,
/// `padded_copy` equals its source bit for bit, and `zero_padding` leaves a matrix as it was
/// (their point, zero padding rows, shows in the benchmarks: stale subnormal padding slowed
/// the actor's row threefold).
#[test]
fn padded_matrices_keep_their_visible_entries() {
    let mut rng = StdRng::seed_from_u64(9);
    for (r, c) in [(1, 1), (3, 64), (7, 5), (8, 3), (11, 64), (0, 4), (5, 0)] {
        let z = amcbf_tape::perf::padded_zeros(r, c);
        assert_eq!((z.nrows(), z.ncols()), (r, c));
        assert!((0..c).all(|j| z.col_as_slice(j).iter().all(|&v| v == 0.0)));
        let m = random(&mut rng, r, c);
        let copy = amcbf_tape::perf::padded_copy(m.as_ref());
        assert_eq!(bits(copy.as_ref()), bits(m.as_ref()), "{r}x{c}");
        let mut scrubbed = m.clone();
        amcbf_tape::perf::zero_padding(&mut scrubbed);
        assert_eq!(bits(scrubbed.as_ref()), bits(m.as_ref()), "{r}x{c}");
    }
}

#[test]
fn the_threads_inference_tape_gives_the_bits_of_a_fresh_one_round_after_round() {
    let mut rng = StdRng::seed_from_u64(23);
    let w = random(&mut rng, 6, 3);
    let b = random(&mut rng, 6, 1);
    // A small network's forward at plain values, as acting and the plain filter run it.
    let forward = |tape: &mut Tape, x: &Mat<f64>| {
        let xv = tape.constant(x.clone());
        let h = tape.affine_frozen(w.as_ref(), xv, b.as_ref(), Activation::Softplus);
        let y = tape.tanh(h);
        bits(tape.value(y))
    };
    for round in 0..4 {
        // Inputs of two batch widths in turn, so the kept matrices are of several shapes.
        let x = random(&mut rng, 3, 1 + round % 2);
        let fresh = forward(&mut Tape::inference(), &x);
        assert_eq!(
            Tape::with_inference(|t| forward(t, &x)),
            fresh,
            "round {round}"
        );
        // A call inside another gets a tape of its own, with the same values.
        let (outer, inner) = Tape::with_inference(|t| {
            let inner = Tape::with_inference(|t2| forward(t2, &x));
            (forward(t, &x), inner)
        });
        assert_eq!((outer, inner), (fresh.clone(), fresh), "round {round}");
    }
}
