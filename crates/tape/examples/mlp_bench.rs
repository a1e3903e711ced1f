//! The tape's MLP benchmark under the system allocator: an 8-128-64-3 ReLU MLP, forward and
//! backward of the mean squared output at batch 64, each layer one fused node (`Tape::affine`), recorded again and again on one tape (as a
//! training loop does: `clear`, bind, forward, backward, read, `recycle`).
//!
//! ```sh
//! cargo run --release -p amcbf-tape --example mlp_bench
//! ```
//!
//! No global allocator is installed, so this is the allocator a crate user gets. Prints the
//! median and quartiles, and last one JSON line `{"median_us": ...}`. The same [`round`] is
//! `cargo xtask bench`'s row `tape.mlp_forward_backward_batch64` (under mimalloc) and, in
//! `tests/no_allocation.rs`, the loop shown to allocate nothing after warm-up; both include this
//! file as a module.

use std::hint::black_box;
use std::time::Instant;

use amcbf_tape::{Activation, Mat, Tape, Var};

/// The MLP's parameters `[W1, b1, W2, b2, W3, b3]` and a batch of 64 inputs (fixed values).
pub fn inputs() -> (Vec<Mat<f64>>, Mat<f64>) {
    let sizes = [(128, 8), (64, 128), (3, 64)];
    let mut params = Vec::new();
    for (k, (out, inp)) in sizes.iter().enumerate() {
        params.push(Mat::from_fn(*out, *inp, |i, j| {
            ((i * 31 + j * 17 + k) % 13) as f64 / 13.0 - 0.5
        }));
        params.push(Mat::from_fn(*out, 1, |i, _| (i % 5) as f64 * 0.01));
    }
    let x = Mat::from_fn(8, 64, |i, j| ((i + 3 * j) % 7) as f64 / 7.0 - 0.5);
    (params, x)
}

/// One round: bind the parameters, forward, backward, read every parameter's gradient into
/// `sink`, hand the gradients back.
pub fn round(tape: &mut Tape, params: &[Mat<f64>], x: &Mat<f64>, sink: &mut f64) {
    tape.clear();
    let vars: [Var; 6] = std::array::from_fn(|k| tape.leaf_from(params[k].as_ref()));
    let mut h = tape.constant_from(x.as_ref());
    for layer in 0..3 {
        let act = if layer < 2 {
            Activation::Relu
        } else {
            Activation::Identity
        };
        h = tape.affine(vars[2 * layer], h, vars[2 * layer + 1], act);
    }
    let sq = tape.square(h);
    let loss = tape.mean(sq);
    let grads = tape.backward(loss);
    for v in &vars {
        *sink += grads.get(*v).map_or(0.0, |g| g[(0, 0)]);
    }
    tape.recycle(grads);
}

#[allow(dead_code)] // unused where this file is included as a module
fn main() {
    let (params, x) = inputs();
    let mut tape = Tape::new();
    let mut sink = 0.0;
    for _ in 0..200 {
        round(&mut tape, &params, &x, &mut sink);
    }
    let (samples, per_sample) = (301, 20);
    let mut times = Vec::with_capacity(samples);
    for _ in 0..samples {
        let t0 = Instant::now();
        for _ in 0..per_sample {
            round(&mut tape, &params, &x, &mut sink);
        }
        times.push(t0.elapsed().as_secs_f64() * 1e6 / per_sample as f64);
    }
    black_box(sink);
    times.sort_by(f64::total_cmp);
    let q = |f: f64| times[((times.len() - 1) as f64 * f).round() as usize];
    println!(
        "tape MLP 8-128-64-3, batch 64, forward+backward, system allocator: median {:.1} us (quartiles {:.1}-{:.1})",
        q(0.5),
        q(0.25),
        q(0.75)
    );
    println!("{{\"median_us\": {:.3}}}", q(0.5));
}
