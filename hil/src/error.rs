//! The crate's one error type.

/// What can go wrong in the HIL harness.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A candump log line is malformed.
    #[error("candump log: {0}")]
    Candump(String),
    /// A file or socket failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The kernel has no CAN, or the interface cannot be made.
    #[error("CAN unavailable: {0}")]
    NoCan(String),
    /// A frame cannot be put on the bus.
    #[error("bad frame: {0}")]
    BadFrame(&'static str),
    /// The controller, the cell or the learner side failed.
    #[error(transparent)]
    Rig(#[from] offboard::Error),
    /// A process of the suite misbehaved (would not start, exited badly, said nothing).
    #[error("{0}")]
    Process(String),
    /// The VM runner cannot run here.
    #[error("VM runner: {0}")]
    Vm(String),
}

impl From<rt_controller::Error> for Error {
    fn from(e: rt_controller::Error) -> Self {
        Self::Rig(e.into())
    }
}

impl From<sim_target::Error> for Error {
    fn from(e: sim_target::Error) -> Self {
        Self::Rig(e.into())
    }
}
