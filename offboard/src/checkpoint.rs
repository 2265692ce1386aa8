//! The agent's checkpoint file: [`learner::checkpoint`]'s bytes, written atomically, read back
//! with errors that name the file.

use std::path::Path;

use learner::backend::Train;
use learner::{Agent, Dims};
use protocol::link::ACTION_DIM;

use crate::Error;
use crate::features::{FEATURES, STACK, STACKED};
use crate::report::write_atomic;

/// What an agent on this cell takes and gives: the stacked features and the 5-D action.
pub const CELL_DIMS: Dims = Dims { observation: STACKED, action: ACTION_DIM };

/// Writes `agent` to `path` atomically: a temporary file beside it, synced, then renamed.
pub fn save(agent: &Agent<Train>, path: &Path) -> Result<(), Error> {
    write_atomic(path, &agent.to_bytes()?).map_err(|e| name_path(e, path))
}

/// Loads the agent that [`save`] wrote to `path`, for this cell: it must take this build's
/// observation features and give its actions.
pub fn load(path: &Path) -> Result<Agent<Train>, Error> {
    let bytes = std::fs::read(path).map_err(|e| learner::Error::io(path, e))?;
    let format = |message: String| Error::Format { path: path.display().to_string(), message };
    let agent = Agent::from_bytes(&bytes).map_err(|e| match e {
        learner::Error::Checkpoint(message) => format(message),
        other => other.into(),
    })?;
    let dims = agent.dims();
    if dims != CELL_DIMS {
        return Err(format(format!(
            "the agent takes {} observation values and gives {} action values, and this build's cell has {} \
             ({} ticks of {} features) and {}: it was trained on another feature layout",
            dims.observation, dims.action, CELL_DIMS.observation, STACK, FEATURES, CELL_DIMS.action
        )));
    }
    Ok(agent)
}

/// An I/O error with the path it happened on.
fn name_path(e: Error, path: &Path) -> Error {
    match e {
        Error::Io(source) => learner::Error::io(path, source).into(),
        other => other,
    }
}
