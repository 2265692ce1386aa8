//! The learner: MPO, RHPO and SAC-X.
//!
//! Plain numbers, no network library:
//!
//! - [`dual`]: softplus-parameterised dual variables (MPO's temperature, the KL multipliers);
//! - [`estep`]: MPO's E-step, the sample weights and the temperature dual;
//! - [`mixture`]: the RHPO policy's distribution, a mixture of diagonal Gaussians, for acting;
//! - [`retrace`]: the off-policy critic targets;
//! - [`scheduler`]: SAC-X's intention schedulers, SAC-Q and SAC-U.
//!
//! On burn, the networks and what trains them:
//!
//! - [`nets`]: the policy and critic networks;
//! - [`mstep`]: the M-step's decoupled loss and KLs;
//! - [`replay`]: episodes of transitions, sampled as segments;
//! - [`replay_log`]: replay persisted crash-safely, an append-only checksummed log;
//! - [`agent`]: the agent actors and the training loop call, and its checkpoints.

pub mod agent;
pub mod dual;
pub mod estep;
pub mod mixture;
pub mod mstep;
pub mod nets;
pub mod replay;
pub mod replay_log;
pub mod retrace;
pub mod scheduler;
