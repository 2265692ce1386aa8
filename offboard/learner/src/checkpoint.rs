//! The agent's checkpoint: everything [`Agent`] needs to continue training bit for bit (replay
//! is persisted on its own, in [`crate::replay_log`]).
//!
//! ```text
//! checkpoint := MAGIC ("PEGAGNT" + version digit) | body: postcard(Checkpoint) | crc32(body): u32 LE
//! ```
//!
//! Parameters are recorded at full precision, independent of the backend, so a checkpoint
//! written while training on one backend loads on any other. Where the bytes go (atomically,
//! under which name) is the caller's choice.

use burn::optim::Optimizer;
use burn::record::Recorder;
use rand::SeedableRng;
use rand::rngs::SmallRng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::agent::{Agent, Duals};
use crate::backend::TrainBackend;
use crate::config::{Dims, LearnerConfig};
use crate::policy::{Bytes, load_bytes, record_bytes};
use crate::replay_log::crc32;

/// What every checkpoint starts with, before its version digit.
const MAGIC_STEM: &[u8; 7] = b"PEGAGNT";
/// The format this build writes and reads.
pub const VERSION: u8 = 1;

/// What a checkpoint holds.
#[derive(Serialize, Deserialize)]
struct Checkpoint {
    config: LearnerConfig,
    dims: Dims,
    updates: u64,
    seed: u64,
    duals: Duals,
    policy: Vec<u8>,
    critic: Vec<u8>,
    target_policy: Vec<u8>,
    target_critic: Vec<u8>,
    policy_optimizer: Vec<u8>,
    critic_optimizer: Vec<u8>,
}

fn encode_error(e: impl std::fmt::Display) -> Error {
    Error::Checkpoint(format!("recording the optimiser: {e}"))
}

impl<B: TrainBackend> Agent<B> {
    /// The whole agent as checkpoint bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Error> {
        let recorder = Bytes::default();
        let checkpoint = Checkpoint {
            config: self.config.clone(),
            dims: self.dims,
            updates: self.updates,
            seed: self.seed,
            duals: self.duals.clone(),
            policy: record_bytes(self.policy.clone())?,
            critic: record_bytes(self.critic.clone())?,
            target_policy: record_bytes(self.target_policy.clone())?,
            target_critic: record_bytes(self.target_critic.clone())?,
            policy_optimizer: Recorder::<B>::record(&recorder, self.policy_optimizer.to_record(), ())
                .map_err(encode_error)?,
            critic_optimizer: Recorder::<B>::record(&recorder, self.critic_optimizer.to_record(), ())
                .map_err(encode_error)?,
        };
        let body = postcard::to_stdvec(&checkpoint).map_err(|e| Error::Checkpoint(format!("encoding: {e}")))?;
        let mut bytes = Vec::with_capacity(MAGIC_STEM.len() + 1 + body.len() + 4);
        bytes.extend_from_slice(MAGIC_STEM);
        bytes.push(b'0' + VERSION);
        bytes.extend_from_slice(&body);
        bytes.extend_from_slice(&crc32(&body).to_le_bytes());
        Ok(bytes)
    }

    /// An agent from bytes written by [`Agent::to_bytes`] (on any backend), on `B`'s default
    /// device.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Error> {
        let bad = |message: String| Error::Checkpoint(message);
        let header = MAGIC_STEM.len() + 1;
        if bytes.len() < header + 4 || &bytes[..MAGIC_STEM.len()] != MAGIC_STEM {
            return Err(bad("not an agent checkpoint".into()));
        }
        let version = bytes[MAGIC_STEM.len()].wrapping_sub(b'0');
        if version != VERSION {
            let age = if version < VERSION { "an older" } else { "a newer" };
            return Err(bad(format!(
                "{age} checkpoint format (version {version}); this build reads version {VERSION}"
            )));
        }
        let (body, crc) = bytes[header..].split_at(bytes.len() - header - 4);
        if crc32(body).to_le_bytes() != crc {
            return Err(bad("checksum mismatch: the checkpoint is damaged".into()));
        }
        let c: Checkpoint = postcard::from_bytes(body).map_err(|e| bad(format!("unreadable: {e}")))?;
        let mut agent = Self::new(c.config, c.dims, c.seed)?;
        let device = agent.device.clone();
        agent.policy = load_bytes(agent.policy, c.policy, &device)?;
        agent.critic = load_bytes(agent.critic, c.critic, &device)?;
        agent.target_policy = load_bytes(agent.target_policy, c.target_policy, &device)?;
        let target_critic = load_bytes(agent.target_critic.clone(), c.target_critic, &device)?;
        agent.set_target_critic(target_critic);
        let recorder = Bytes::default();
        let load_error = |e| bad(format!("the optimiser's state does not fit the configuration: {e}"));
        agent.policy_optimizer = agent
            .policy_optimizer
            .load_record(Recorder::<B>::load(&recorder, c.policy_optimizer, &device).map_err(load_error)?);
        agent.critic_optimizer = agent
            .critic_optimizer
            .load_record(Recorder::<B>::load(&recorder, c.critic_optimizer, &device).map_err(load_error)?);
        agent.duals = c.duals;
        agent.updates = c.updates;
        agent.rng = SmallRng::seed_from_u64(c.seed ^ c.updates);
        Ok(agent)
    }
}
