//! A tape that records the same computation again allocates nothing after its first rounds: the
//! MLP 8-128-64-3 forward and backward at batch 64 (the round of `examples/mlp_bench.rs`, the
//! same MLP recorded as separate nodes, and as one `f32` network node), counted by an
//! instrumented system allocator. One test in this binary, so that no other test allocates
//! meanwhile.

use std::alloc::System;

use amcbf_tape::{Activation, Mat, Products, Tape, Var};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[path = "../examples/mlp_bench.rs"]
mod mlp_bench;

/// The MLP with each layer as three nodes (product, bias, activation).
fn unfused_round(tape: &mut Tape, params: &[Mat<f64>], x: &Mat<f64>, vars: &mut Vec<Var>) {
    tape.clear();
    vars.clear();
    for p in params {
        vars.push(tape.leaf_from(p.as_ref()));
    }
    let mut h = tape.constant_from(x.as_ref());
    for layer in 0..3 {
        let m = tape.matmul(vars[2 * layer], h);
        h = tape.add_col(m, vars[2 * layer + 1]);
        if layer < 2 {
            h = tape.relu(h);
        }
    }
    let sq = tape.square(h);
    let loss = tape.mean(sq);
    let grads = tape.backward(loss);
    assert!(grads.get(vars[0]).is_some());
    tape.recycle(grads);
}

/// The MLP as one network node ([`Tape::mlp`], in `f32` on an `f32` tape).
fn network_round(tape: &mut Tape, params: &[Mat<f64>], x: &Mat<f64>, vars: &mut Vec<Var>) {
    tape.clear();
    vars.clear();
    for p in params {
        vars.push(tape.leaf_from(p.as_ref()));
    }
    let h = tape.constant_from(x.as_ref());
    let out = tape.mlp(vars, h, Activation::Relu);
    let sq = tape.square(out);
    let loss = tape.mean(sq);
    let grads = tape.backward(loss);
    assert!(grads.get(vars[0]).is_some());
    tape.recycle(grads);
}

#[test]
fn a_recycled_tape_allocates_nothing_after_warm_up() {
    let (params, x) = mlp_bench::inputs();
    let mut sink = 0.0;
    for variant in ["fused", "unfused", "f32 network"] {
        let mut tape = match variant {
            "f32 network" => Tape::new().with_products(Products::F32),
            _ => Tape::new(),
        };
        let mut vars = Vec::with_capacity(params.len());
        let mut round = |tape: &mut Tape| match variant {
            "fused" => mlp_bench::round(tape, &params, &x, &mut sink),
            "unfused" => unfused_round(tape, &params, &x, &mut vars),
            _ => network_round(tape, &params, &x, &mut vars),
        };
        for _ in 0..3 {
            round(&mut tape);
        }
        // The counter is global: a stray allocation on another thread of the test binary (seen
        // about once in a hundred runs under load: 4 allocations, 900 bytes) lands in a window
        // too. An allocation of the tape's own recurs every round, so it shows in every window;
        // a stray one does not.
        let mut windows = Vec::new();
        for _ in 0..3 {
            let region = Region::new(GLOBAL);
            for _ in 0..10 {
                round(&mut tape);
            }
            let change = region.change();
            if change.allocations == 0 && change.reallocations == 0 {
                windows.clear();
                break;
            }
            windows.push((change.allocations, change.bytes_allocated));
        }
        assert!(
            windows.is_empty(),
            "{variant}: every window of 10 rounds allocated (allocations, bytes): {windows:?}"
        );
    }
}
