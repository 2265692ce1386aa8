//! The agent's checkpoint file and the policy file ([`learner::checkpoint`]'s bytes), written
//! atomically, read back with errors that name the file.

use std::path::Path;

use learner::backend::Train;
use learner::{Agent, Dims, PolicySnapshot};
use protocol::link::ACTION_DIM;

use crate::Error;
use crate::features::{FEATURES, STACK, STACKED};
use crate::report::write_atomic;

/// What an agent on this cell takes and gives: the stacked features and the 5-D action.
pub const CELL_DIMS: Dims = Dims { observation: STACKED, action: ACTION_DIM };

/// Writes `agent` to `path` atomically: a temporary file beside it, synced, then renamed.
pub fn save(agent: &Agent<Train>, path: &Path) -> Result<(), Error> {
    write_atomic(path, &agent.to_bytes()?)
}

/// Loads the agent that [`save`] wrote to `path`, for this cell: it must take this build's
/// observation features and give its actions.
pub fn load(path: &Path) -> Result<Agent<Train>, Error> {
    let bytes = std::fs::read(path).map_err(|e| Error::file(path, e))?;
    let agent = Agent::from_bytes(&bytes).map_err(|e| in_file(e, path))?;
    fits_the_cell(agent.dims(), path)?;
    Ok(agent)
}

/// Writes the policy of the agent checkpoint `checkpoint` to `out` as a policy file.
pub fn export_policy(checkpoint: &Path, out: &Path) -> Result<PolicySnapshot, Error> {
    let policy = load(checkpoint)?.snapshot()?;
    write_atomic(out, &policy.to_bytes()?)?;
    Ok(policy)
}

/// The policy in `path`: a policy file from [`export_policy`], or an agent checkpoint's online
/// policy. It must fit this cell, as in [`load`].
pub fn load_policy(path: &Path) -> Result<PolicySnapshot, Error> {
    let bytes = std::fs::read(path).map_err(|e| Error::file(path, e))?;
    let policy = if learner::checkpoint::is_policy_file(&bytes) {
        PolicySnapshot::from_bytes(&bytes).map_err(|e| in_file(e, path))?
    } else {
        Agent::<Train>::from_bytes(&bytes).map_err(|e| in_file(e, path))?.snapshot()?
    };
    fits_the_cell(policy.dims(), path)?;
    Ok(policy)
}

/// A checkpoint's complaint as an error naming its file.
fn in_file(e: learner::Error, path: &Path) -> Error {
    match e {
        learner::Error::Checkpoint(message) => Error::Format { path: path.display().to_string(), message },
        other => other.into(),
    }
}

/// Refuses an agent or policy of other widths than this cell's (another feature layout).
fn fits_the_cell(dims: Dims, path: &Path) -> Result<(), Error> {
    if dims == CELL_DIMS {
        return Ok(());
    }
    Err(Error::Format {
        path: path.display().to_string(),
        message: format!(
            "the agent takes {} observation values and gives {} action values, and this build's cell has {} \
             ({} ticks of {} features) and {}: it was trained on another feature layout",
            dims.observation, dims.action, CELL_DIMS.observation, STACK, FEATURES, CELL_DIMS.action
        ),
    })
}
