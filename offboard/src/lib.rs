//! Everything above the controller: rewards, the scripted expert, the wiring of cell,
//! controller and policy, and (in `bin/peg.rs`) the command line.

pub mod actor;
mod error;
pub mod evaluate;
pub mod expert;
pub mod features;
pub mod flips;
pub mod frames;
pub mod learner;
pub mod plots;
pub mod policy;
pub mod pose;
pub mod recording;
pub mod report;
pub mod rewards;
pub mod rig;
pub mod train;

pub use error::Error;
