//! A study as data: the experiments and metrics it is about, run folders (what a run is made
//! from, how it is done, read back), one run trained and evaluated, the assembled `summary.json`,
//! and the claims decided on it.

mod assemble;
pub(crate) mod claims;
pub(crate) mod declared;
pub(crate) mod evaluate;
pub(crate) mod exact;
pub(crate) mod experiment;
pub(crate) mod metric;
pub(crate) mod runs;
pub(crate) mod stats;
pub(crate) mod summary;
pub(crate) mod train;

pub(crate) use assemble::{collect, Provenance, Study};
