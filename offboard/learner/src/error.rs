//! The learner's one error type.

/// What can go wrong in the learner.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration value, or the widths it is used with, cannot work.
    #[error("learner configuration: {0}")]
    Config(String),
    /// An input (an observation, a transition, a task index) does not fit the agent.
    #[error("learner input: {0}")]
    Input(String),
    /// The policy's outputs are no longer a usable distribution (NaN, infinite or zero spread).
    #[error("the policy diverged: {0}")]
    Diverged(String),
    /// The backend this build trains on cannot run on this machine (a CUDA build without the
    /// NVIDIA driver or a GPU).
    #[error("training backend: {0}")]
    Backend(String),
    /// A checkpoint could not be written or read back.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A file of the learner's (replay log, checkpoint) is not what it should be.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the system said.
        source: std::io::Error,
    },
}

impl Error {
    /// An I/O failure on `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io { path: path.display().to_string(), source }
    }

    /// `path`'s contents are wrong as `message` says.
    pub fn format(path: &std::path::Path, message: impl Into<String>) -> Self {
        Self::Format { path: path.display().to_string(), message: message.into() }
    }
}
