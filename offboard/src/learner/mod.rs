//! The learner's algorithmic pieces that do not depend on a network library (issue 6, first
//! part): the parts of MPO, RHPO and SAC-X that work on numbers the networks have produced.
//!
//! - [`dual`]: softplus-parameterised dual variables (MPO's temperature, the KL multipliers);
//! - [`estep`]: MPO's E-step, the sample weights and the temperature dual;
//! - [`mixture`]: the RHPO policy's distribution, a mixture of diagonal Gaussians, for acting;
//! - [`retrace`]: the off-policy critic targets;
//! - [`scheduler`]: SAC-X's intention schedulers, SAC-Q and SAC-U.
//!
//! Still to come: the networks and the M-step (on the network library `benches/nn-update-step`
//! is there to choose), the agent interface and checkpoints.

pub mod dual;
pub mod estep;
pub mod mixture;
pub mod retrace;
pub mod scheduler;
