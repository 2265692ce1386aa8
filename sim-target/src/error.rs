//! The crate's one error type.

/// What can go wrong while building or driving the cell.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The robot description could not be read.
    #[error("robot description: {0}")]
    RobotDescription(String),
    /// The configuration is unreadable or holds an unusable value.
    #[error("configuration: {0}")]
    Config(String),
    /// A bus frame could not be encoded.
    #[error("protocol: {0}")]
    Protocol(#[from] protocol::Error),
    /// The bus refused a frame.
    #[error("bus: {0}")]
    Bus(String),
}
