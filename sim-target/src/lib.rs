//! The Rapier physics cell that stands in for the robot: a Sawyer arm with an FT300 and a
//! Robotiq 2F-85, a free peg with a star tip, a basket with sloped sides and a socket with a star
//! hole. Public API in SI units and the world frame; millimetres only inside the
//! physics world.
//!
//! - [`cell`]: reset, commands, stepping, state;
//! - [`nodes`]: the same cell as the robot bus's CAN nodes;
//! - [`truth`]: ground truth (tip, hole, roll, depth);
//! - [`scene`]: the parts' meshes and poses, for viewers;
//! - [`arm`], [`gripper`], [`geometry`]: the parts;
//! - [`config`]: every tunable.

pub mod arm;
pub mod cell;
pub mod config;
mod error;
pub mod geometry;
pub mod gripper;
pub mod nodes;
mod pair_filters;
mod peg_socket;
pub mod scene;
pub mod truth;
mod world;
mod wrench;

pub use cell::{Cell, CellCommand, CellState, ResetOptions, Wrench};
pub use config::CellConfig;
pub use error::Error;
pub use truth::TipOrientation;
