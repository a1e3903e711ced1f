//! End-to-end tests of the amcbf workspace (the tests live in `tests/tests/`).
//!
//! This library holds one of them itself: the example of `crates/qp/README.md`, compiled and run
//! as a documentation test against `amcbf-qp` alone, so the README cannot drift from the crate.
//! What follows is that README.
#![doc = include_str!("../../crates/qp/README.md")]
