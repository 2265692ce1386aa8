//! Acting: the policy network's outputs as the mixture an actor samples, and the policy's
//! parameters published to actors on other threads.
//!
//! Actors act on the CPU ([`Cpu`]) whatever backend trains: [`PolicySnapshot`] carries the
//! online policy's parameters over as a record.

use burn::module::{Module, ModuleVisitor, Param};
use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use rand::Rng;

use crate::Error;
use crate::backend::Activations;
use crate::backend::Cpu;
use crate::config::Dims;
use crate::mixture::GaussianMixture;
use crate::nets::{MixturePolicy, PolicyNetConfig, PolicyOutput};

/// Sample the policy, or take its mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActMode {
    /// Sample: for exploring actors.
    Sample,
    /// The mixture's mean: for evaluation, as the paper evaluates.
    Mean,
}

/// An action the policy chose.
#[derive(Debug, Clone, PartialEq)]
pub struct Acted {
    /// The action as sampled (may leave the box; the cell clips).
    pub action: Vec<f32>,
    /// Its log-density under the policy that chose it, for off-policy corrections.
    pub log_prob: f32,
}

impl Acted {
    /// The action clipped to the box [−1, 1].
    pub fn clipped(&self) -> Vec<f32> {
        self.action.iter().map(|a| a.clamp(-1.0, 1.0)).collect()
    }
}

/// The policy's parameters on the CPU, for actors: cheap to clone, usable on any thread.
#[derive(Debug, Clone)]
pub struct PolicySnapshot {
    policy: MixturePolicy<Cpu>,
    config: PolicyNetConfig,
    tasks: usize,
    dims: Dims,
    /// Learner updates done when the snapshot was taken.
    pub updates: u64,
}

/// Parameters recorded at full precision, the form in which they cross backends and files.
pub(crate) type Bytes = BinBytesRecorder<FullPrecisionSettings>;

/// A module's parameters recorded on backend `B`.
pub(crate) fn record_bytes<B: Backend, M: Module<B>>(module: M) -> Result<Vec<u8>, Error> {
    Recorder::<B>::record(&Bytes::default(), module.into_record(), ())
        .map_err(|e| Error::Checkpoint(format!("recording parameters: {e}")))
}

/// `fresh` with the parameters of `bytes` (from [`record_bytes`] on any backend) loaded;
/// refused if any of them is not finite (a checksum holds a NaN as well as any number).
pub(crate) fn load_bytes<B: Backend, M: Module<B>>(fresh: M, bytes: Vec<u8>, device: &B::Device) -> Result<M, Error> {
    let record = Recorder::<B>::load(&Bytes::default(), bytes, device)
        .map_err(|e| Error::Checkpoint(format!("parameters do not fit the configuration: {e}")))?;
    let module = fresh.load_record(record);
    let mut finite = AllFinite(true);
    module.visit(&mut finite);
    if !finite.0 {
        return Err(Error::Checkpoint("a parameter is not a finite number (NaN or infinite)".into()));
    }
    Ok(module)
}

/// Whether every float parameter a module holds is finite.
struct AllFinite(bool);

impl<B: Backend> ModuleVisitor<B> for AllFinite {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        self.0 &= param.val().into_data().iter::<f32>().all(f32::is_finite);
    }
}

/// Refuses a stored configuration whose networks need more than `record` bytes hold (`weights`
/// is a lower bound of their parameters, 4 bytes each), before anything is allocated for them:
/// damaged or hostile widths cannot make the program ask for more memory than the file's size.
pub(crate) fn check_fits(weights: Option<usize>, record: &[u8], what: &str) -> Result<(), Error> {
    match weights.and_then(|w| w.checked_mul(4)) {
        Some(bytes) if bytes <= record.len() => Ok(()),
        _ => Err(Error::Checkpoint(format!(
            "the stored {what} configuration needs more parameters than the file holds ({} bytes)",
            record.len()
        ))),
    }
}

impl PolicySnapshot {
    /// The CPU copy of `policy` (on any backend), for a policy of shape `config`.
    pub(crate) fn of<B: Backend>(
        policy: MixturePolicy<B>,
        config: &PolicyNetConfig,
        tasks: usize,
        dims: Dims,
        updates: u64,
    ) -> Result<Self, Error> {
        Self::from_record(config, tasks, dims, updates, record_bytes(policy)?)
    }

    /// A policy of shape `config` with the parameters `record` (from [`record_bytes`]).
    pub(crate) fn from_record(
        config: &PolicyNetConfig,
        tasks: usize,
        dims: Dims,
        updates: u64,
        record: Vec<u8>,
    ) -> Result<Self, Error> {
        let device = Default::default();
        let fresh = MixturePolicy::<Cpu>::new(config, dims.observation, dims.action, tasks, &device);
        let policy = load_bytes(fresh, record, &device)?;
        Ok(Self { policy, config: config.clone(), tasks, dims, updates })
    }

    /// An action for `observation` under task `task`'s policy.
    pub fn act(&self, observation: &[f32], task: usize, mode: ActMode, rng: &mut impl Rng) -> Result<Acted, Error> {
        act(&self.policy, self.dims, observation, task, mode, rng, &Default::default())
    }

    /// The log-density of `action` (in the box's coordinates, as sampled) at `observation` under
    /// task `task`'s policy: what off-policy corrections weigh another behaviour's actions by.
    pub fn log_prob(&self, observation: &[f32], task: usize, action: &[f32]) -> Result<f32, Error> {
        if action.len() != self.dims.action {
            return Err(Error::Input(format!(
                "action has {} values, the policy gives {}",
                action.len(),
                self.dims.action
            )));
        }
        let mixture = mixture_at(&self.policy, self.dims, observation, task, &Default::default())?;
        let action: Vec<f64> = action.iter().map(|&x| f64::from(x)).collect();
        Ok(mixture.log_prob(&action) as f32)
    }

    /// Widths the policy takes and gives.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Tasks the policy serves (one categorical head each).
    pub fn tasks(&self) -> usize {
        self.tasks
    }

    /// The network's shape.
    pub fn config(&self) -> &PolicyNetConfig {
        &self.config
    }

    /// The network.
    pub(crate) fn network(&self) -> &MixturePolicy<Cpu> {
        &self.policy
    }
}

/// An action from `policy` on whatever backend it lives.
pub(crate) fn act<B: Activations>(
    policy: &MixturePolicy<B>,
    dims: Dims,
    observation: &[f32],
    task: usize,
    mode: ActMode,
    rng: &mut impl Rng,
    device: &B::Device,
) -> Result<Acted, Error> {
    let mixture = mixture_at(policy, dims, observation, task, device)?;
    let action = match mode {
        ActMode::Sample => mixture.sample(rng),
        ActMode::Mean => mixture.mean(),
    };
    let log_prob = mixture.log_prob(&action) as f32;
    Ok(Acted { action: action.into_iter().map(|x| x as f32).collect(), log_prob })
}

/// Task `task`'s mixture at one observation, both checked first.
fn mixture_at<B: Activations>(
    policy: &MixturePolicy<B>,
    dims: Dims,
    observation: &[f32],
    task: usize,
    device: &B::Device,
) -> Result<GaussianMixture, Error> {
    check_observation(dims, observation)?;
    if task >= policy.tasks() {
        return Err(Error::Input(format!("task {task} does not exist (the policy has {})", policy.tasks())));
    }
    let states = tensor::<B, 2>(observation.to_vec(), [1, dims.observation], device);
    HostPolicy::new(policy.forward(states)).mixture(0, task)
}

/// Refuses an observation of the wrong width or with a non-finite value.
pub(crate) fn check_observation(dims: Dims, observation: &[f32]) -> Result<(), Error> {
    if observation.len() != dims.observation {
        return Err(Error::Input(format!(
            "observation has {} values, the policy takes {}",
            observation.len(),
            dims.observation
        )));
    }
    if !observation.iter().all(|x| x.is_finite()) {
        return Err(Error::Input("observation holds a non-finite value".into()));
    }
    Ok(())
}

/// A tensor's values on the host.
pub(crate) fn host<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().convert::<f32>().to_vec::<f32>().unwrap_or_default()
}

/// Host values as a tensor of `shape` on `device`.
pub(crate) fn tensor<B: Backend, const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    device: &B::Device,
) -> Tensor<B, D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// The host-side copy of a policy output for `rows` states.
pub(crate) struct HostPolicy {
    tasks: usize,
    k: usize,
    a: usize,
    logits: Vec<f32>,
    means: Vec<f32>,
    stds: Vec<f32>,
}

impl HostPolicy {
    pub(crate) fn new<B: Backend>(out: PolicyOutput<B>) -> Self {
        let [_, tasks, k] = out.logits.dims();
        let a = out.means.dims()[2];
        Self { tasks, k, a, logits: host(out.logits), means: host(out.means), stds: host(out.stds) }
    }

    /// The mixture of task `task` at row `row`.
    pub(crate) fn mixture(&self, row: usize, task: usize) -> Result<GaussianMixture, Error> {
        let (k, a) = (self.k, self.a);
        let logits: Vec<f64> = self.logits[(row * self.tasks + task) * k..][..k].iter().map(|&x| x as f64).collect();
        let part =
            |v: &[f32]| (0..k).map(|c| v[(row * k + c) * a..][..a].iter().map(|&x| x as f64).collect()).collect();
        GaussianMixture::new(&logits, part(&self.means), part(&self.stds))
            .map_err(|e| Error::Diverged(format!("the policy produced an unusable distribution: {e}")))
    }
}
