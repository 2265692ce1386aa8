//! The crate's one error type.

/// What can go wrong while setting up or running the controller.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The robot description could not be read or does not describe the expected chain.
    #[error("robot description: {0}")]
    RobotDescription(String),
    /// The configuration is unreadable or holds an unusable value.
    #[error("configuration: {0}")]
    Config(String),
    /// The QP solver could not be set up.
    #[error("QP solver: {0}")]
    Solver(String),
    /// A wire format could not be encoded or decoded.
    #[error("protocol: {0}")]
    Protocol(#[from] protocol::Error),
    /// A transport failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The other end of the learner link went away.
    #[error("learner link closed")]
    LinkClosed,
    /// The robot bus failed.
    #[error("robot bus: {0}")]
    Bus(String),
    /// The learner link handshake failed.
    #[error("handshake: {0}")]
    Handshake(String),
}
