//! The learner: MPO, RHPO and SAC-X, on any burn backend.
//!
//! It knows nothing of the robot: the tasks, the widths of observations and actions and every
//! hyperparameter come in through [`LearnerConfig`] and [`Dims`].
//!
//! Plain numbers, no network library (the reference implementations):
//!
//! - [`dual`]: softplus-parameterised dual variables (MPO's temperature, the KL multipliers);
//! - [`estep`]: MPO's E-step, the sample weights and the temperature dual;
//! - [`mixture`]: the RHPO policy's distribution, a mixture of diagonal Gaussians, for acting;
//! - [`retrace`]: the off-policy critic targets;
//! - [`scheduler`]: SAC-X's intention schedulers, SAC-Q and SAC-U.
//!
//! Replay, outside the agent:
//!
//! - [`replay`]: episodes of transitions, sampled as segments;
//! - [`replay_log`]: replay persisted crash-safely, an append-only checksummed log;
//! - [`rate_limiter`]: how many updates per inserted transition, as Reverb limits them.
//!
//! On burn, the networks and what trains them:
//!
//! - [`backend`]: the backends, and the one this build trains on;
//! - [`nets`]: the policy and critic networks;
//! - [`batched`]: the reference implementations as tensor operations, for whole batches;
//! - [`host`]: a no-grad path for the target critic's many E-step rows, straight to gemm;
//! - [`mstep`]: the M-step's decoupled loss and KLs;
//! - [`policy`]: acting, and the policy published to actors;
//! - [`agent`]: the agent the training loop updates;
//! - [`checkpoint`]: the agent as bytes, and back.

pub mod agent;
pub mod backend;
pub mod batched;
pub mod checkpoint;
pub mod config;
pub mod dual;
mod error;
pub mod estep;
pub mod host;
pub mod mixture;
pub mod mstep;
pub mod nets;
pub mod policy;
pub mod rate_limiter;
pub mod replay;
pub mod replay_log;
pub mod retrace;
pub mod scheduler;

pub use agent::{Agent, UpdateMetrics};
pub use config::{Dims, LearnerConfig};
pub use error::Error;
pub use policy::{ActMode, Acted, PolicySnapshot};
