//! The agent's checkpoint: everything [`Agent`] needs to continue training bit for bit (replay
//! is persisted on its own, in [`crate::replay_log`]); and the policy file: the online policy
//! alone, for evaluating or acting (about a sixteenth of a checkpoint's size).
//!
//! ```text
//! checkpoint  := "PEGAGNT" version | body: postcard(Checkpoint) | crc32(body): u32 LE
//! policy file := "PEGPLCY" version | body: postcard(PolicyFile) | crc32(body): u32 LE
//! ```
//!
//! (`version` is one ASCII digit.) A checkpoint of version 2 or later ends with what version 1
//! did not hold ([`SinceVersion2`] in version 2, [`SinceVersion3`] since); versions 1 and 2 are
//! still read.
//!
//! Parameters are recorded at full precision, independent of the backend, so a checkpoint
//! written while training on one backend loads on any other. Where the bytes go (atomically,
//! under which name) is the caller's choice.

use std::ops::RangeInclusive;

use burn::optim::Optimizer;
use burn::record::Recorder;
use rand::SeedableRng;
use rand::rngs::SmallRng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::agent::{Agent, Duals};
use crate::backend::TrainBackend;
use crate::config::{Dims, LearnerConfig};
use crate::nets::PolicyNetConfig;
use crate::policy::{Bytes, PolicySnapshot, check_fits, load_bytes, record_bytes};
use crate::replay_log::crc32;

/// What every checkpoint starts with, before its version digit.
const MAGIC_STEM: &[u8; 7] = b"PEGAGNT";
/// The checkpoint format this build writes.
pub const VERSION: u8 = 3;
/// The oldest checkpoint format this build reads.
pub const OLDEST_VERSION: u8 = 1;
/// What every policy file starts with, before its version digit.
const POLICY_STEM: &[u8; 7] = b"PEGPLCY";
/// The policy file format this build writes and reads.
pub const POLICY_VERSION: u8 = 1;

/// Whether `bytes` are a policy file (of any version) rather than a checkpoint.
pub fn is_policy_file(bytes: &[u8]) -> bool {
    bytes.starts_with(POLICY_STEM)
}

/// `stem`, the version digit, `body` and the body's checksum.
fn frame(stem: &[u8; 7], version: u8, body: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(stem.len() + 1 + body.len() + 4);
    bytes.extend_from_slice(stem);
    bytes.push(b'0' + version);
    bytes.extend_from_slice(body);
    bytes.extend_from_slice(&crc32(body).to_le_bytes());
    bytes
}

/// The version and body of bytes [`frame`] wrote with `stem` and a version in `versions`; errors
/// call the file `noun` ("checkpoint", "policy file").
fn unframe<'a>(
    bytes: &'a [u8],
    stem: &[u8; 7],
    versions: RangeInclusive<u8>,
    noun: &str,
) -> Result<(u8, &'a [u8]), Error> {
    let bad = |message: String| Error::Checkpoint(message);
    let header = stem.len() + 1;
    if bytes.len() < header + 4 || &bytes[..stem.len()] != stem {
        return Err(bad(format!("not a {noun} of this project")));
    }
    let found = bytes[stem.len()].wrapping_sub(b'0');
    if !versions.contains(&found) {
        let age = if found < *versions.start() { "an older" } else { "a newer" };
        let reads = match (versions.start(), versions.end()) {
            (oldest, newest) if oldest == newest => format!("version {newest}"),
            (oldest, newest) => format!("versions {oldest} to {newest}"),
        };
        return Err(bad(format!("{age} {noun} format (version {found}); this build reads {reads}")));
    }
    let (body, crc) = bytes[header..].split_at(bytes.len() - header - 4);
    if crc32(body).to_le_bytes() != crc {
        return Err(bad("checksum mismatch: the file is damaged".into()));
    }
    Ok((found, body))
}

/// What a policy file holds.
#[derive(Serialize, Deserialize)]
struct PolicyFile {
    config: PolicyNetConfig,
    tasks: usize,
    dims: Dims,
    updates: u64,
    policy: Vec<u8>,
}

impl PolicySnapshot {
    /// The policy as a policy file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Error> {
        let file = PolicyFile {
            config: self.config().clone(),
            tasks: self.tasks(),
            dims: self.dims(),
            updates: self.updates,
            policy: record_bytes(self.network().clone())?,
        };
        let body = postcard::to_stdvec(&file).map_err(|e| Error::Checkpoint(format!("encoding: {e}")))?;
        Ok(frame(POLICY_STEM, POLICY_VERSION, &body))
    }

    /// A policy from bytes written by [`PolicySnapshot::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Error> {
        let (_, body) = unframe(bytes, POLICY_STEM, POLICY_VERSION..=POLICY_VERSION, "policy file")?;
        let file: PolicyFile = postcard::from_bytes(body).map_err(|e| Error::Checkpoint(format!("unreadable: {e}")))?;
        check_fits(file.config.weights(file.dims.observation, file.dims.action, file.tasks), &file.policy, "policy")?;
        Self::from_record(&file.config, file.tasks, file.dims, file.updates, file.policy)
    }
}

/// What a checkpoint holds: `Later` is what versions after the first added at its end, `()`
/// (nothing) in version 1, [`SinceVersion2`] in version 2 and [`SinceVersion3`] in version 3.
#[derive(Serialize, Deserialize)]
struct Checkpoint<Later> {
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
    later: Later,
}

/// What version 2 added to a checkpoint.
#[derive(Serialize, Deserialize)]
struct SinceVersion2 {
    /// [`LearnerConfig::reward_range`] (version 1 had none: nothing was clipped).
    reward_range: Option<[f64; 2]>,
}

/// What versions 2 and 3 added to a checkpoint.
#[derive(Serialize, Deserialize)]
struct SinceVersion3 {
    /// [`LearnerConfig::reward_range`].
    reward_range: Option<[f64; 2]>,
    /// [`LearnerConfig::e_step_taken_action`] (earlier versions had none: the E-step scored the
    /// policy's samples alone).
    e_step_taken_action: bool,
}

impl<Later> Checkpoint<Later> {
    /// The same checkpoint with `later` in place of what it held after the first version's
    /// fields: how a version-1 checkpoint becomes this build's.
    fn with_later<Other>(self, later: Other) -> Checkpoint<Other> {
        let Checkpoint {
            config,
            dims,
            updates,
            seed,
            duals,
            policy,
            critic,
            target_policy,
            target_critic,
            policy_optimizer,
            critic_optimizer,
            later: _,
        } = self;
        Checkpoint {
            config,
            dims,
            updates,
            seed,
            duals,
            policy,
            critic,
            target_policy,
            target_critic,
            policy_optimizer,
            critic_optimizer,
            later,
        }
    }
}

/// A checkpoint's body of `version`, as this build's [`Checkpoint`].
fn decode(version: u8, body: &[u8]) -> Result<Checkpoint<SinceVersion3>, Error> {
    let unreadable = |e: postcard::Error| Error::Checkpoint(format!("unreadable: {e}"));
    let without_taken_action = |reward_range| SinceVersion3 { reward_range, e_step_taken_action: false };
    match version {
        1 => {
            let old: Checkpoint<()> = postcard::from_bytes(body).map_err(unreadable)?;
            Ok(old.with_later(without_taken_action(None)))
        }
        2 => {
            let old: Checkpoint<SinceVersion2> = postcard::from_bytes(body).map_err(unreadable)?;
            let reward_range = old.later.reward_range;
            Ok(old.with_later(without_taken_action(reward_range)))
        }
        _ => postcard::from_bytes(body).map_err(unreadable),
    }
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
            later: SinceVersion3 {
                reward_range: self.config.reward_range,
                e_step_taken_action: self.config.e_step_taken_action,
            },
        };
        let body = postcard::to_stdvec(&checkpoint).map_err(|e| Error::Checkpoint(format!("encoding: {e}")))?;
        Ok(frame(MAGIC_STEM, VERSION, &body))
    }

    /// An agent from bytes written by [`Agent::to_bytes`] (on any backend), on `B`'s default
    /// device.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, Error> {
        let bad = |message: String| Error::Checkpoint(message);
        let (version, body) = unframe(bytes, MAGIC_STEM, OLDEST_VERSION..=VERSION, "checkpoint")?;
        let mut c = decode(version, body)?;
        c.config.reward_range = c.later.reward_range;
        c.config.e_step_taken_action = c.later.e_step_taken_action;
        let (dims, tasks) = (c.dims, c.config.tasks);
        check_fits(c.config.policy.weights(dims.observation, dims.action, tasks), &c.policy, "policy")?;
        check_fits(c.config.critic.weights(dims.observation, dims.action, tasks), &c.critic, "critic")?;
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

#[cfg(test)]
mod tests {
    use burn::module::{Module, ModuleMapper, Param};
    use burn::tensor::Tensor;
    use burn::tensor::backend::Backend;

    use super::*;
    use crate::backend::{Cpu, CpuTrain};
    use crate::nets::MixturePolicy;

    const DIMS: Dims = Dims { observation: 3, action: 2 };

    fn small_config() -> LearnerConfig {
        let mut config = LearnerConfig::sacx(2);
        config.policy.torso = vec![8];
        config.policy.component_hidden = vec![4];
        config.policy.categorical_hidden = vec![4];
        config.critic.torso = vec![8];
        config.critic.head_hidden = vec![4];
        config
    }

    /// Makes the first float parameter it meets NaN.
    struct FirstNan(bool);

    impl<B: Backend> ModuleMapper<B> for FirstNan {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<B, D>>) -> Param<Tensor<B, D>> {
            if std::mem::replace(&mut self.0, true) {
                return param;
            }
            param.map(|t| t.clone() + f32::NAN)
        }
    }

    fn error(result: Result<impl Sized, Error>) -> String {
        result.err().expect("a bad file loaded").to_string()
    }

    #[test]
    fn a_nan_parameter_under_a_valid_checksum_is_refused() {
        let mut agent = Agent::<CpuTrain>::new(small_config(), DIMS, 3).unwrap();
        agent.critic = agent.critic.clone().map(&mut FirstNan(false));
        let refused = error(Agent::<CpuTrain>::from_bytes(&agent.to_bytes().unwrap()));
        assert!(refused.contains("not a finite number"), "{refused}");
        // A policy file of a policy with a NaN, framed and checksummed as a sound one is.
        let config = small_config().policy;
        let policy = MixturePolicy::<Cpu>::new(&config, DIMS.observation, DIMS.action, 2, &Default::default());
        let file = PolicyFile {
            config,
            tasks: 2,
            dims: DIMS,
            updates: 0,
            policy: record_bytes(policy.map(&mut FirstNan(false))).unwrap(),
        };
        let bytes = frame(POLICY_STEM, POLICY_VERSION, &postcard::to_stdvec(&file).unwrap());
        let refused = error(PolicySnapshot::from_bytes(&bytes));
        assert!(refused.contains("not a finite number"), "{refused}");
    }

    #[test]
    fn the_reward_range_survives_a_checkpoint_and_version_1_had_none() {
        let config = LearnerConfig { reward_range: Some([0.0, 1.0]), ..small_config() };
        let agent = Agent::<CpuTrain>::new(config, DIMS, 5).unwrap();
        let bytes = agent.to_bytes().unwrap();
        assert_eq!(bytes[7], b'0' + VERSION);
        let loaded = Agent::<CpuTrain>::from_bytes(&bytes).unwrap();
        assert_eq!(loaded.config(), agent.config());
        // The same checkpoint as version 1 wrote it: no reward range.
        let (version, body) = unframe(&bytes, MAGIC_STEM, VERSION..=VERSION, "checkpoint").unwrap();
        let old = decode(version, body).unwrap().with_later(());
        let old_bytes = frame(MAGIC_STEM, 1, &postcard::to_stdvec(&old).unwrap());
        let loaded = Agent::<CpuTrain>::from_bytes(&old_bytes).unwrap();
        assert_eq!(loaded.config().reward_range, None);
        assert_eq!(loaded.config().tasks, agent.config().tasks);
    }

    #[test]
    fn the_e_step_taken_action_survives_a_checkpoint_and_version_2_had_none() {
        let config = LearnerConfig { reward_range: Some([0.0, 1.0]), e_step_taken_action: true, ..small_config() };
        let agent = Agent::<CpuTrain>::new(config, DIMS, 6).unwrap();
        let bytes = agent.to_bytes().unwrap();
        assert_eq!(Agent::<CpuTrain>::from_bytes(&bytes).unwrap().config(), agent.config());
        // The same checkpoint as version 2 wrote it: the reward range, and no taken action.
        let (version, body) = unframe(&bytes, MAGIC_STEM, VERSION..=VERSION, "checkpoint").unwrap();
        let new = decode(version, body).unwrap();
        let reward_range = new.later.reward_range;
        let old = new.with_later(SinceVersion2 { reward_range });
        let loaded = Agent::<CpuTrain>::from_bytes(&frame(MAGIC_STEM, 2, &postcard::to_stdvec(&old).unwrap())).unwrap();
        assert_eq!(loaded.config().reward_range, Some([0.0, 1.0]));
        assert!(!loaded.config().e_step_taken_action);
    }

    #[test]
    fn stored_widths_larger_than_the_stored_parameters_are_refused_before_allocating() {
        let agent = Agent::<CpuTrain>::new(small_config(), DIMS, 4).unwrap();
        let bytes = agent.to_bytes().unwrap();
        let (version, body) = unframe(&bytes, MAGIC_STEM, VERSION..=VERSION, "checkpoint").unwrap();
        let checkpoint = decode(version, body).unwrap();
        // Widths that would ask for terabytes, and widths whose count overflows.
        for torso in [vec![1 << 20, 1 << 20], vec![usize::MAX, 2]] {
            let mut config = checkpoint.config.clone();
            config.critic.torso = torso.clone();
            let damaged = Checkpoint { config, ..decode(version, body).unwrap() };
            let bytes = frame(MAGIC_STEM, VERSION, &postcard::to_stdvec(&damaged).unwrap());
            let refused = error(Agent::<CpuTrain>::from_bytes(&bytes));
            assert!(refused.contains("critic configuration needs more parameters"), "{torso:?}: {refused}");

            let file = PolicyFile {
                config: PolicyNetConfig { torso, ..small_config().policy },
                tasks: 2,
                dims: DIMS,
                updates: 0,
                policy: checkpoint.policy.clone(),
            };
            let bytes = frame(POLICY_STEM, POLICY_VERSION, &postcard::to_stdvec(&file).unwrap());
            let refused = error(PolicySnapshot::from_bytes(&bytes));
            assert!(refused.contains("policy configuration needs more parameters"), "{refused}");
        }
        // The checkpoint as written still loads.
        assert!(Agent::<CpuTrain>::from_bytes(&bytes).is_ok());
    }
}
