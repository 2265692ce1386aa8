//! Hardware-in-the-loop: the controller and the simulated cell on a CAN bus, with faults.
//!
//! - [`candump`]: the candump log format, so `canplayer`, `candump -r` and Wireshark read our logs;
//! - [`faults`]: fault injection between the bus and the controller.
//!
//! Still to come (issue 8): the SocketCAN transport, the `hil-robot` and `hil-controller`
//! processes, and the VM runner for kernels without CAN.

pub mod candump;
mod error;
pub mod faults;

pub use error::Error;
