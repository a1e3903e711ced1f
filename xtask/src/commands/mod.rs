//! One module per subcommand of `cargo xtask` (the `train` and `evaluate` commands share
//! `train.rs`; `report --from` is in `reproduce.rs`, beside the study it assembles).

pub(crate) mod ablations;
pub(crate) mod answers;
pub(crate) mod budgets;
pub(crate) mod check_scenario;
pub(crate) mod fuzz;
pub(crate) mod reproduce;
pub(crate) mod seeds;
pub(crate) mod train;
pub(crate) mod tune;
