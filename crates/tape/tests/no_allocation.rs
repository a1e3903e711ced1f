//! A tape that records the same computation again allocates nothing after its first rounds: the
//! MLP 8-128-64-3 forward and backward at batch 64 (the round of `examples/mlp_bench.rs`, with
//! the fused layer and with separate nodes), counted by an instrumented system allocator. One
//! test in this binary, so that no other test allocates meanwhile.

use std::alloc::System;

use amcbf_tape::{Activation, Mat, Tape, Var};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn round(tape: &mut Tape, params: &[Mat<f64>], x: &Mat<f64>, vars: &mut Vec<Var>, fused: bool) {
    tape.clear();
    vars.clear();
    for p in params {
        vars.push(tape.leaf_from(p.as_ref()));
    }
    let mut h = tape.constant_from(x.as_ref());
    for layer in 0..3 {
        let act = if layer < 2 {
            Activation::Relu
        } else {
            Activation::Identity
        };
        h = if fused {
            tape.affine(vars[2 * layer], h, vars[2 * layer + 1], act)
        } else {
            let m = tape.matmul(vars[2 * layer], h);
            let a = tape.add_col(m, vars[2 * layer + 1]);
            if layer < 2 {
                tape.relu(a)
            } else {
                a
            }
        };
    }
    let sq = tape.square(h);
    let loss = tape.mean(sq);
    let grads = tape.backward(loss);
    assert!(grads.get(vars[0]).is_some());
    tape.recycle(grads);
}

#[test]
fn a_recycled_tape_allocates_nothing_after_warm_up() {
    let sizes = [(128, 8), (64, 128), (3, 64)];
    let params: Vec<Mat<f64>> = sizes
        .iter()
        .flat_map(|&(o, i)| {
            [
                Mat::from_fn(o, i, |r, c| ((r * 31 + c * 17) % 13) as f64 / 13.0 - 0.5),
                Mat::from_fn(o, 1, |r, _| (r % 5) as f64 * 0.01),
            ]
        })
        .collect();
    let x = Mat::from_fn(8, 64, |i, j| ((i + 3 * j) % 7) as f64 / 7.0 - 0.5);
    for fused in [true, false] {
        let mut tape = Tape::new();
        let mut vars = Vec::with_capacity(params.len());
        for _ in 0..3 {
            round(&mut tape, &params, &x, &mut vars, fused);
        }
        let region = Region::new(GLOBAL);
        for _ in 0..10 {
            round(&mut tape, &params, &x, &mut vars, fused);
        }
        let change = region.change();
        assert!(
            change.allocations == 0 && change.reallocations == 0,
            "fused {fused}: {} allocations in 10 rounds ({} bytes)",
            change.allocations,
            change.bytes_allocated
        );
    }
}
