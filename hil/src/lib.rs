//! Hardware-in-the-loop: the controller and the simulated cell as separate processes on a CAN
//! bus, with faults, as on a real cell.
//!
//! - [`transport`]: SocketCAN (vcan0, or a real adapter), and CAN over UDP for a robot outside
//!   the kernel that has the bus;
//! - [`candump`]: the candump log format, so `canplayer`, `log2asc` and Wireshark read our logs,
//!   and a tap that logs every frame crossing a bus endpoint;
//! - [`faults`]: fault injection between the bus and the controller;
//! - [`processes`]: what the binaries `hil-robot`, `hil-controller`, `hil-policy` and
//!   `hil-bridge` run;
//! - [`suite`]: the HIL test cases (`hil-suite`), each with its asserted reaction;
//! - [`vm`]: the runner that boots a stock Debian kernel in qemu where this kernel has no CAN.

pub mod candump;
pub mod cli;
mod error;
pub mod faults;
pub mod processes;
pub mod suite;
pub mod transport;
pub mod vm;

pub use error::Error;
