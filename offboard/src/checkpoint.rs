//! The agent's checkpoint file: [`learner::checkpoint`]'s bytes, written atomically, read back
//! with errors that name the file.

use std::path::Path;

use learner::Agent;
use learner::backend::Train;

use crate::Error;
use crate::report::write_atomic;

/// Writes `agent` to `path` atomically: a temporary file beside it, synced, then renamed.
pub fn save(agent: &Agent<Train>, path: &Path) -> Result<(), Error> {
    write_atomic(path, &agent.to_bytes()?).map_err(|e| name_path(e, path))
}

/// Loads the agent that [`save`] wrote to `path`.
pub fn load(path: &Path) -> Result<Agent<Train>, Error> {
    let bytes = std::fs::read(path).map_err(|e| learner::Error::io(path, e))?;
    Agent::from_bytes(&bytes).map_err(|e| match e {
        learner::Error::Checkpoint(message) => Error::Format { path: path.display().to_string(), message },
        other => other.into(),
    })
}

/// An I/O error with the path it happened on.
fn name_path(e: Error, path: &Path) -> Error {
    match e {
        Error::Io(source) => learner::Error::io(path, source).into(),
        other => other,
    }
}
