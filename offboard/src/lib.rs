//! Everything above the controller.
//!
//! The cell side: rewards, observation features, the policy interface and the scripted expert,
//! the wiring of cell, controller and policy (the rig), the cell as a step-by-step environment
//! (env, for Python), cells served over TCP (remote), recordings and flips.
//!
//! The training app, with the `learning` feature (on by default): actors driving the cell with
//! the learned policy, training and evaluation on the [`learner`] crate, plots, and (in
//! `bin/peg.rs`) the command line.

#[cfg(feature = "learning")]
pub mod actor;
#[cfg(feature = "learning")]
pub mod checkpoint;
#[cfg(feature = "learning")]
pub mod collect;
pub mod env;
mod error;
#[cfg(feature = "learning")]
pub mod evaluate;
pub mod expert;
pub mod features;
pub mod flips;
pub mod frames;
#[cfg(feature = "learning")]
pub mod plots;
pub mod policy;
pub mod pose;
pub mod recording;
pub mod remote;
pub mod report;
pub mod rewards;
pub mod rig;
pub mod secure_link;
#[cfg(feature = "learning")]
pub mod train;
#[cfg(feature = "learning")]
pub mod updates;
#[cfg(feature = "learning")]
pub mod values;
#[cfg(feature = "learning")]
pub mod viewer;

pub use error::Error;
