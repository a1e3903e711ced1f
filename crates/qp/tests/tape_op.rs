//! The batched layer as an operation on the `amcbf-tape` tape (feature `tape`).

use std::sync::Arc;

use amcbf_qp::{qp_layer, BatchLayer, Par, QpInputs, QpSettings, QpSpec, QpStatus, Relaxation};
use amcbf_tape::{check_gradients, Tape};
use faer::Mat;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// `q`, `G`, `h` (`vars`, `b` instances of 3 variables) inside the box `[-1, 1]^3`.
fn in_unit_box(t: &mut Tape, [q, g, h]: [amcbf_tape::Var; 3], b: usize) -> QpInputs {
    let lower = t.constant(Mat::from_fn(3, b, |_, _| -1.0));
    let upper = t.constant(Mat::from_fn(3, b, |_, _| 1.0));
    QpInputs {
        q,
        G: g,
        h,
        bounds: Some((lower, upper)),
    }
}

fn eye(n: usize, c: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { c } else { 0.0 })
}

#[test]
fn tape_operation_differentiates_through_the_layer() {
    // Per column b: u_rl_b, a CBF row with G_b and h_b, inside the box [-1, 1]^3.
    // The loss is a nonlinear function of u* so every path is exercised.
    let batch = Arc::new(BatchLayer::new(QpSettings::default(), Par::threads(2)).unwrap());
    let spec = QpSpec {
        Q: eye(3, 2.0),
        norm_bound: None,
        relax: Some(Relaxation::default()),
    };
    let mut rng = StdRng::seed_from_u64(11);
    let b = 5;
    let q = Mat::from_fn(3, b, |_, _| rng.random_range(-3.0..3.0));
    let g = Mat::from_fn(3, b, |_, _| rng.random_range(-1.0..1.0));
    let h = Mat::from_fn(1, b, |_, _| rng.random_range(-0.8..-0.1));
    let check = check_gradients(&[q, g, h], 1e-6, |t: &mut Tape, v| {
        let inputs = in_unit_box(t, [v[0], v[1], v[2]], b);
        let (u, outcomes) = qp_layer(t, &batch, &spec, inputs);
        assert!(outcomes.iter().all(|o| o.status == QpStatus::Solved));
        let s = t.sin(u);
        t.sum(s)
    });
    assert!(check.max_abs_error < 1e-6, "{check:?}");
}

#[test]
fn invalid_instances_give_nan_columns_and_no_gradient() {
    let batch = Arc::new(BatchLayer::default());
    let run = |q_shared: Mat<f64>, h_first: f64| {
        let spec = QpSpec {
            Q: q_shared,
            norm_bound: None,
            relax: None,
        };
        let mut t = Tape::new();
        let q = t.leaf(Mat::from_fn(3, 2, |i, j| 0.3 * i as f64 - 0.2 * j as f64));
        let g = t.constant(Mat::from_fn(3, 2, |i, _| if i == 0 { 1.0 } else { 0.0 }));
        let h = t.constant(Mat::from_fn(
            1,
            2,
            |_, j| if j == 0 { h_first } else { 0.5 },
        ));
        let inputs = QpInputs {
            q,
            G: g,
            h,
            bounds: None,
        };
        let (u, _) = qp_layer(&mut t, &batch, &spec, inputs);
        let nan: Vec<bool> = (0..2).map(|j| t.value(u)[(0, j)].is_nan()).collect();
        let seed = Mat::from_fn(3, 2, |_, _| 1.0);
        let grads = t.backward_with(u, seed);
        let dq = grads.wrt(q);
        let zero = |j| (0..3).all(|i| dq[(i, j)] == 0.0);
        (nan, zero(0), !zero(1))
    };
    // A non-finite h in the first column: that column alone is NaN, with a zero gradient.
    assert_eq!(run(eye(3, 2.0), f64::NAN), (vec![true, false], true, true));
    // A shared Q that is not positive definite: every column.
    let (nan, first_zero, _) = run(eye(3, -1.0), 0.5);
    assert_eq!((nan, first_zero), (vec![true, true], true));
}

#[test]
fn gradients_are_the_same_bits_on_one_thread_and_on_two() {
    // Large enough that two threads split the backward pass (see PARALLEL_MIN_WORK_US).
    let b = 600;
    let spec = QpSpec {
        Q: eye(3, 2.0),
        norm_bound: None,
        relax: Some(Relaxation::default()),
    };
    let mut rng = StdRng::seed_from_u64(5);
    let q = Mat::from_fn(3, b, |_, _| rng.random_range(-3.0..3.0));
    let g = Mat::from_fn(3, b, |_, _| rng.random_range(-1.0..1.0));
    let h = Mat::from_fn(1, b, |_, _| rng.random_range(-0.8..0.3));
    let run = |threads: usize| {
        let batch =
            Arc::new(BatchLayer::new(QpSettings::default(), Par::threads(threads)).unwrap());
        let mut t = Tape::new();
        let vars = [t.leaf(q.clone()), t.leaf(g.clone()), t.leaf(h.clone())];
        let inputs = in_unit_box(&mut t, vars, b);
        let (u, _) = qp_layer(&mut t, &batch, &spec, inputs);
        let s = t.sin(u);
        let loss = t.sum(s);
        let grads = t.backward(loss);
        let mut bits = Vec::new();
        for v in vars {
            let m = grads.wrt(v);
            for j in 0..m.ncols() {
                bits.extend((0..m.nrows()).map(|i| m[(i, j)].to_bits()));
            }
        }
        bits
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn a_batch_layer_reusing_earlier_problems_and_solutions_gives_the_same_bits() {
    // The second and third operations on one layer refill the problems and solutions the
    // earlier ones gave back (different data, one infeasible instance relaxed); each must give
    // the bits a fresh layer gives.
    let spec = QpSpec {
        Q: eye(3, 2.0),
        norm_bound: None,
        relax: Some(Relaxation::default()),
    };
    let data = |seed: u64| {
        let mut rng = StdRng::seed_from_u64(seed);
        let b = 40;
        let q = Mat::from_fn(3, b, |_, _| rng.random_range(-3.0..3.0));
        let g = Mat::from_fn(6, b, |_, _| rng.random_range(-1.0..1.0));
        // Two rows; the first instance's are contradictory (infeasible inside the box).
        let h = Mat::from_fn(2, b, |i, j| {
            if j == 0 {
                [-5.0, -5.0][i]
            } else {
                rng.random_range(-0.8..0.3)
            }
        });
        (q, g, h)
    };
    let run = |batch: &Arc<BatchLayer>, seed: u64| {
        let (q, g, h) = data(seed);
        let b = q.ncols();
        let mut t = Tape::new();
        let vars = [t.leaf(q), t.leaf(g), t.leaf(h)];
        let inputs = in_unit_box(&mut t, vars, b);
        let (u, outcomes) = qp_layer(&mut t, batch, &spec, inputs);
        assert!(outcomes[0].relaxed, "the first instance is infeasible");
        let s = t.sin(u);
        let loss = t.sum(s);
        let grads = t.backward(loss);
        let mut bits: Vec<u64> = Vec::new();
        for m in [
            t.value(u).to_owned(),
            grads.wrt(vars[0]),
            grads.wrt(vars[1]),
        ] {
            for j in 0..m.ncols() {
                bits.extend((0..m.nrows()).map(|i| m[(i, j)].to_bits()));
            }
        }
        bits
    };
    let shared = Arc::new(BatchLayer::default());
    for seed in [1, 2, 3] {
        let fresh = Arc::new(BatchLayer::default());
        assert_eq!(run(&shared, seed), run(&fresh, seed), "seed {seed}");
    }
}

/// `log_qp` collects every batch solve and backward pass of the layer on the tape, with their
/// data, and `QpReplay` does that work again alone.
#[test]
fn the_qp_work_of_a_forward_and_backward_is_logged_and_replayed() {
    let batch = Arc::new(BatchLayer::default());
    let spec = QpSpec {
        Q: eye(3, 2.0),
        norm_bound: None,
        relax: None,
    };
    let b = 4;
    let ((), log) = amcbf_qp::log_qp(|| {
        let mut t = Tape::new();
        let q = t.leaf(Mat::from_fn(3, b, |i, j| (i + j) as f64 * 0.3 - 1.0));
        let g = t.constant(Mat::from_fn(3, b, |i, _| if i == 0 { 1.0 } else { 0.0 }));
        let h = t.constant(Mat::from_fn(1, b, |_, _| 0.2));
        let inputs = in_unit_box(&mut t, [q, g, h], b);
        let (u, _) = qp_layer(&mut t, &batch, &spec, inputs);
        let loss = t.sum(u);
        t.backward(loss);
    });
    assert_eq!((log.batches(), log.instances(), log.backwards()), (1, b, b));
    // Outside `log_qp` nothing is collected.
    let ((), empty) = amcbf_qp::log_qp(|| ());
    assert_eq!(empty.instances(), 0);
    let mut replay = amcbf_qp::QpReplay::new(log, QpSettings::default()).unwrap();
    replay.run();
    replay.run();
}
