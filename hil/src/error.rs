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
}
