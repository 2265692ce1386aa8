//! The crate's one error type.

use protocol::link::RejectReason;

/// What can go wrong above the controller.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The controller side failed.
    #[error("controller: {0}")]
    Controller(#[from] rt_controller::Error),
    /// The cell failed.
    #[error("cell: {0}")]
    Cell(#[from] sim_target::Error),
    /// The learner link misbehaved.
    #[error("learner link: {0}")]
    Link(String),
    /// The controller refused a request.
    #[error("the controller refused: {}", refusal(.0))]
    Rejected(RejectReason),
    /// A socket or stream failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    File {
        /// The file or directory.
        path: String,
        /// What the system said.
        source: std::io::Error,
    },
    /// A file's contents are not what they should be.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A value could not be written as JSON.
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A figure could not be drawn.
    #[error("plot: {0}")]
    Plot(String),
    /// The learner failed (configuration, diverged, checkpoint, its files).
    #[cfg(feature = "learning")]
    #[error("learner: {0}")]
    Learner(#[from] learner::Error),
    /// The link was lost part way through an episode; what was seen of it is kept.
    #[error(
        "episode {} cut short after {} observations: {}",
        .0.request.episode,
        .0.steps.len(),
        .0.cause
    )]
    Interrupted(Box<crate::policy::Interrupted>),
    /// A command-line argument or configuration value is unusable.
    #[error("{0}")]
    Usage(String),
    /// An environment step cannot be taken.
    #[error("{0}")]
    Step(#[from] crate::env::StepError),
}

impl Error {
    /// Whether this says the learner link is gone (closed, reset, silent past its timeout), so
    /// that reconnecting may help.
    pub fn is_link_lost(&self) -> bool {
        match self {
            Self::Controller(rt_controller::Error::LinkClosed | rt_controller::Error::Io(_)) => true,
            Self::Io(_) | Self::Link(_) => true,
            Self::Interrupted(cut) => cut.cause.is_link_lost(),
            _ => false,
        }
    }

    /// An I/O error on `path`, naming it.
    pub fn file(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::File { path: path.display().to_string(), source }
    }
}

/// What a refusal means, in words.
fn refusal(reason: &RejectReason) -> String {
    match reason {
        RejectReason::VersionMismatch { controller_version } => format!(
            "it speaks learner-link protocol version {controller_version}, this learner {}",
            protocol::link::PROTOCOL_VERSION
        ),
        RejectReason::DigestMismatch { controller_digest } => format!(
            "it is configured for another learner (digest {controller_digest:#018x}): its tick period, episode \
             length, action limits or safety thresholds differ from this learner's (give both the same --config and \
             --episode-ticks)"
        ),
        RejectReason::NotNow => "the request came at a time it cannot take it".into(),
        RejectReason::ResetFailed => "the cell did not confirm its reset in time".into(),
    }
}
