#![doc = include_str!("../README.md")]
//!
//! DDPG with AM-CBF (paper Algorithm 1): every action passes through the CBF safety filter; the
//! critic learns `Q(s, u_R)` by TD; the actor and the class-K functions maximise the H-step
//! objective `J_H = sum_{k<H} gamma^k R(s_k, u_R,k) + gamma^H Q(s_H, u_R,H)` through the
//! differentiable filter and dynamics (multi-step training); execution solves one QP per step.
//!
//! [`Trainer`] runs one [`RunConfig`] (scenario, [`Method`], seed): exploration noise, warm-up,
//! replay, updates, Polyak targets, tracing events per episode, a progress callback, skipped
//! non-finite updates, and checkpoints from which a run resumes exactly.

mod batch;
mod checkpoint;
mod critics;
mod method;
mod noise;
mod objective;
mod policy;
mod replay;
mod run;
mod state;
mod timing;
mod trainer;
mod update;

pub use batch::{Minibatch, Scored};
pub use checkpoint::TrainedPolicy;
pub use method::Method;
pub use noise::Exploration;
pub use objective::{multi_step_objective, td_targets, World};
pub use replay::{Columns, ReplayBuffer, Transition, Widths};
pub use run::{CurvePoint, EpisodeLog, Progress, RunConfig, RunOutput, TrainError, TUNING_STREAM};
pub use state::RUN_STATE_VERSION;
pub use timing::{Phase, UpdateTimes};
pub use trainer::{action_limits, Trainer};
