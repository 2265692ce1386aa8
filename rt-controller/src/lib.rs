//! The deterministic, allocation-free 20 Hz control core of the peg-insertion cell.
//!
//! - [`robot`]: the arm's kinematic model, read from the project's URDF;
//! - [`action`]: validation and clamping of the learner's 5-D action;
//! - [`ik`]: QP differential inverse kinematics (clarabel) with a damped-least-squares fallback;
//! - [`safety`]: wrench limit, watchdog, bus staleness, output check;
//! - [`bus_state`]: the robot's state as read off the CAN bus in one tick;
//! - [`controller`]: the tick itself, `Controller::tick(&mut self, &TickInput) -> TickOutput`;
//! - [`rt_heap`]: the real-time TLSF heap that serves the QP solver's allocations;
//! - [`runner`]: the std runner that gives the tick time (20 Hz deadlines) and transports;
//! - [`link`]: learner-link transports (in-process channel, TCP).
//!
//! The tick reads no clock, does no I/O and allocates nothing; only the runner does.

pub mod action;
pub mod bus_state;
pub mod config;
pub mod controller;
mod error;
pub mod ik;
pub mod link;
pub mod robot;
pub mod rt_heap;
pub mod runner;
pub mod safety;

pub use config::ControllerConfig;
pub use controller::{Controller, TickInput, TickOutput};
pub use error::Error;
pub use robot::RobotModel;
