//! The agent the actors and the training loop call: SAC-X with an RHPO policy trained by MPO
//! (and single-task MPO as the special case of one task and one component).
//!
//! - [`Agent::act`] / [`PolicySnapshot::act`]: an action for an observation stack and a task,
//!   sampled for exploring or the policy's mean for evaluation;
//! - [`Agent::observe`]: a transition, scored with every task's reward, into replay;
//! - [`Agent::update`]: one learner step (below), returning its metrics;
//! - [`Agent::snapshot`]: the policy's parameters for actors on other threads;
//! - [`Agent::save`] / [`Agent::load`]: an atomic checkpoint.
//!
//! One update, on a batch of replay segments:
//! 1. the target policy samples N actions per state for every task; the target critic scores
//!    them, giving `V_t(s)` for Retrace and the E-step's `Q_t(s, a_j)`;
//! 2. per task, the E-step weights and a step of its temperature ([`crate::learner::estep`]);
//! 3. Retrace targets per task ([`crate::learner::retrace`]) and one Adam step of the critic;
//! 4. the M-step ([`crate::learner::mstep`]), one Adam step of the policy, and a step of every
//!    KL multiplier on the KLs it measured;
//! 5. every `target_period` updates the target networks are set to the online ones.

use std::path::Path;

use burn::module::{AutodiffModule, Module};
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer};
use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::learner::dual::Dual;
use crate::learner::estep::e_step_and_update;
use crate::learner::mixture::GaussianMixture;
use crate::learner::mstep::{Multipliers, WeightedSamples, m_step, measured_kls};
use crate::learner::nets::{
    Cpu, CriticNetConfig, MixturePolicy, MultiHeadCritic, PolicyNetConfig, PolicyOutput, Train, interpolate,
};
use crate::learner::replay::{Replay, SegmentBatch, Transition};
use crate::learner::replay_log::crc32;
use crate::learner::retrace::{Segment, retrace, trace_coefficient};

/// Everything that shapes the learner; the defaults are the paper's SAC-X + RHPO.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Tasks the critic and the policy's categorical heads serve (SAC-X: six intentions + insert).
    pub tasks: usize,
    /// Policy network.
    pub policy: PolicyNetConfig,
    /// Critic network.
    pub critic: CriticNetConfig,
    /// Actions sampled per state in the E-step (N).
    pub action_samples: usize,
    /// Discount γ.
    pub discount: f64,
    /// Retrace's λ.
    pub retrace_lambda: f64,
    /// Segments per batch.
    pub batch_segments: usize,
    /// Steps per segment (the Retrace horizon); a batch holds `batch_segments × segment_length`
    /// transitions.
    pub segment_length: usize,
    /// Adam's learning rate for both networks.
    pub learning_rate: f64,
    /// Adam's learning rate for the dual variables.
    pub dual_learning_rate: f64,
    /// E-step KL bound ε.
    pub epsilon: f64,
    /// Bound on the means' KL per action dimension, ε_μ.
    pub epsilon_mean: f64,
    /// Bound on the standard deviations' KL per action dimension, ε_Σ.
    pub epsilon_std: f64,
    /// Bound on each task's categorical KL, ε_α (RHPO; the paper does not state it).
    pub epsilon_categorical: f64,
    /// Starting temperature η.
    pub initial_temperature: f64,
    /// Starting multiplier on the means' KL.
    pub initial_alpha_mean: f64,
    /// Starting multiplier on the standard deviations' KL.
    pub initial_alpha_std: f64,
    /// Starting multiplier on the categorical's KL.
    pub initial_alpha_categorical: f64,
    /// Updates between hard target-network updates.
    pub target_period: u64,
    /// Replay capacity in transitions.
    pub replay_capacity: usize,
    /// Transitions in replay before updates start.
    pub min_replay: usize,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            tasks: crate::rewards::TASKS,
            policy: PolicyNetConfig::default(),
            critic: CriticNetConfig::default(),
            action_samples: 20,
            discount: 0.99,
            retrace_lambda: 1.0,
            batch_segments: 128,
            segment_length: 4,
            learning_rate: 3e-4,
            dual_learning_rate: 1e-2,
            epsilon: 0.1,
            epsilon_mean: 0.005,
            epsilon_std: 1e-5,
            epsilon_categorical: 1e-3,
            initial_temperature: 1.0,
            initial_alpha_mean: 10.0,
            initial_alpha_std: 1000.0,
            initial_alpha_categorical: 10.0,
            target_period: 500,
            replay_capacity: 1_000_000 * crate::rewards::TASKS,
            min_replay: 2_000,
        }
    }
}

impl LearnerConfig {
    /// The paper's MPO baseline: one task (the shaped reward), one Gaussian, 256-256 networks,
    /// target period 200, replay 2e6.
    pub fn mpo() -> Self {
        Self {
            tasks: 1,
            policy: PolicyNetConfig::mpo(),
            critic: CriticNetConfig::mpo(),
            target_period: 200,
            replay_capacity: 2_000_000,
            ..Self::default()
        }
    }

    fn validate(&self, dims: Dims) -> Result<(), Error> {
        let positive = [
            ("tasks", self.tasks),
            ("action_samples", self.action_samples),
            ("batch_segments", self.batch_segments),
            ("segment_length", self.segment_length),
            ("policy.components", self.policy.components),
            ("observation width", dims.observation),
            ("action width", dims.action),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(Error::Usage(format!("learner: {name} must be at least 1")));
        }
        let bounds = [self.epsilon, self.epsilon_mean, self.epsilon_std, self.epsilon_categorical, self.learning_rate];
        if !bounds.iter().all(|b| b.is_finite() && *b > 0.0) || !(0.0..=1.0).contains(&self.discount) {
            return Err(Error::Usage(
                "learner: bounds and learning rates must be positive, the discount in [0, 1]".into(),
            ));
        }
        Ok(())
    }
}

/// Widths of what the environment gives and takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Observation stack width.
    pub observation: usize,
    /// Action dimensions (each in [−1, 1]).
    pub action: usize,
}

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

/// The policy's parameters, for actors: cheap to clone, usable on any thread.
#[derive(Debug, Clone)]
pub struct PolicySnapshot {
    policy: MixturePolicy<Cpu>,
    dims: Dims,
    /// Learner updates done when the snapshot was taken.
    pub updates: u64,
}

/// The host-side copy of a policy output for `rows` states.
struct HostPolicy {
    tasks: usize,
    k: usize,
    a: usize,
    logits: Vec<f32>,
    means: Vec<f32>,
    stds: Vec<f32>,
}

fn host<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().convert::<f32>().to_vec::<f32>().unwrap_or_default()
}

fn tensor<B: Backend, const D: usize>(values: Vec<f32>, shape: [usize; D], device: &B::Device) -> Tensor<B, D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

impl HostPolicy {
    fn new<B: Backend>(out: PolicyOutput<B>) -> Self {
        let [_, tasks, k] = out.logits.dims();
        let a = out.means.dims()[2];
        Self { tasks, k, a, logits: host(out.logits), means: host(out.means), stds: host(out.stds) }
    }

    /// The mixture of task `task` at row `row`.
    fn mixture(&self, row: usize, task: usize) -> Result<GaussianMixture, Error> {
        let (k, a) = (self.k, self.a);
        let logits: Vec<f64> = self.logits[(row * self.tasks + task) * k..][..k].iter().map(|&x| x as f64).collect();
        let part =
            |v: &[f32]| (0..k).map(|c| v[(row * k + c) * a..][..a].iter().map(|&x| x as f64).collect()).collect();
        GaussianMixture::new(&logits, part(&self.means), part(&self.stds))
            .map_err(|e| Error::Usage(format!("the policy produced an unusable distribution: {e}")))
    }

    /// The outputs at a subset of rows, as constants on backend `B`.
    fn select_rows<B: Backend>(&self, rows: &[usize], device: &B::Device) -> PolicyOutput<B> {
        let gather =
            |v: &[f32], width: usize| rows.iter().flat_map(|&r| v[r * width..][..width].iter().copied()).collect();
        let n = rows.len();
        PolicyOutput {
            logits: tensor(gather(&self.logits, self.tasks * self.k), [n, self.tasks, self.k], device),
            means: tensor(gather(&self.means, self.k * self.a), [n, self.k, self.a], device),
            stds: tensor(gather(&self.stds, self.k * self.a), [n, self.k, self.a], device),
        }
    }
}

fn check_observation(dims: Dims, observation: &[f32]) -> Result<(), Error> {
    if observation.len() != dims.observation {
        return Err(Error::Usage(format!(
            "observation has {} values, the policy takes {}",
            observation.len(),
            dims.observation
        )));
    }
    if !observation.iter().all(|x| x.is_finite()) {
        return Err(Error::Usage("observation holds a non-finite value".into()));
    }
    Ok(())
}

impl PolicySnapshot {
    /// An action for `observation` under task `task`'s policy.
    pub fn act(&self, observation: &[f32], task: usize, mode: ActMode, rng: &mut impl Rng) -> Result<Acted, Error> {
        check_observation(self.dims, observation)?;
        if task >= self.policy.tasks() {
            return Err(Error::Usage(format!("task {task} does not exist (the policy has {})", self.policy.tasks())));
        }
        let states = tensor::<Cpu, 2>(observation.to_vec(), [1, self.dims.observation], &Default::default());
        let mixture = HostPolicy::new(self.policy.forward(states)).mixture(0, task)?;
        let action = match mode {
            ActMode::Sample => mixture.sample(rng),
            ActMode::Mean => mixture.mean(),
        };
        let log_prob = mixture.log_prob(&action) as f32;
        Ok(Acted { action: action.into_iter().map(|x| x as f32).collect(), log_prob })
    }

    /// Widths the policy takes and gives.
    pub fn dims(&self) -> Dims {
        self.dims
    }
}

/// What one update measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// Updates done, this one included.
    pub updates: u64,
    /// Critic mean squared TD error, over tasks.
    pub critic_loss: f64,
    /// Mean of the critic's Retrace targets.
    pub mean_target: f64,
    /// The M-step's weighted log-likelihood.
    pub log_likelihood: f64,
    /// Temperature per task, after its step.
    pub temperature: Vec<f64>,
    /// E-step KL of the weights from uniform, per task.
    pub kl_e_step: Vec<f64>,
    /// Categorical KL per task (before this step's policy update).
    pub kl_categorical: Vec<f64>,
    /// Means' KL per action dimension.
    pub kl_mean: Vec<f64>,
    /// Standard deviations' KL per action dimension.
    pub kl_std: Vec<f64>,
    /// Fraction of the policy's Adam step the KL line search kept.
    pub step_fraction: f64,
}

/// The M-step's dual variables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Duals {
    temperature: Vec<Dual>,
    categorical: Vec<Dual>,
    mean: Vec<Dual>,
    std: Vec<Dual>,
}

impl Duals {
    fn new(config: &LearnerConfig, dims: Dims) -> Self {
        let make =
            |n: usize, initial: f64, epsilon: f64| vec![Dual::new(initial, epsilon, config.dual_learning_rate); n];
        Self {
            temperature: make(config.tasks, config.initial_temperature, config.epsilon),
            categorical: make(config.tasks, config.initial_alpha_categorical, config.epsilon_categorical),
            mean: make(dims.action, config.initial_alpha_mean, config.epsilon_mean),
            std: make(dims.action, config.initial_alpha_std, config.epsilon_std),
        }
    }

    fn multipliers(&self) -> Multipliers {
        let values = |d: &[Dual]| d.iter().map(Dual::value).collect();
        Multipliers { categorical: values(&self.categorical), mean: values(&self.mean), std: values(&self.std) }
    }

    fn step(duals: &mut [Dual], measured: &[f64]) {
        for (dual, &kl) in duals.iter_mut().zip(measured) {
            dual.step(kl);
        }
    }
}

type PolicyOptimizer = OptimizerAdaptor<Adam, MixturePolicy<Train>, Train>;
type CriticOptimizer = OptimizerAdaptor<Adam, MultiHeadCritic<Train>, Train>;

/// The learner: networks, their targets, optimisers, duals and replay.
pub struct Agent {
    config: LearnerConfig,
    dims: Dims,
    policy: MixturePolicy<Train>,
    critic: MultiHeadCritic<Train>,
    target_policy: MixturePolicy<Cpu>,
    target_critic: MultiHeadCritic<Cpu>,
    policy_optimizer: PolicyOptimizer,
    critic_optimizer: CriticOptimizer,
    duals: Duals,
    replay: Replay,
    rng: SmallRng,
    updates: u64,
    seed: u64,
}

/// Halvings the KL line search tries before it keeps the policy as it was.
const LINE_SEARCH_HALVINGS: usize = 8;

/// The checkpoint file's first bytes and format version.
const CHECKPOINT_MAGIC: &[u8; 8] = b"PEGAGNT1";

/// What a checkpoint holds (replay is persisted on its own).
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

type Bytes = BinBytesRecorder<FullPrecisionSettings>;

fn record_error(e: impl std::fmt::Display) -> Error {
    Error::Usage(format!("checkpoint record: {e}"))
}

impl Agent {
    /// A fresh agent for an environment of the given widths; `seed` fixes its sampling.
    pub fn new(config: LearnerConfig, dims: Dims, seed: u64) -> Result<Self, Error> {
        config.validate(dims)?;
        let device = Default::default();
        Cpu::seed(&device, seed);
        let policy = MixturePolicy::new(&config.policy, dims.observation, dims.action, config.tasks, &device);
        let critic = MultiHeadCritic::new(&config.critic, dims.observation, dims.action, config.tasks, &device);
        Ok(Self {
            target_policy: policy.valid(),
            target_critic: critic.valid(),
            policy,
            critic,
            policy_optimizer: AdamConfig::new().init(),
            critic_optimizer: AdamConfig::new().init(),
            duals: Duals::new(&config, dims),
            replay: Replay::new(config.replay_capacity),
            rng: SmallRng::seed_from_u64(seed),
            updates: 0,
            seed,
            config,
            dims,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    /// Widths of observations and actions.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The replay.
    pub fn replay(&self) -> &Replay {
        &self.replay
    }

    /// The online policy's parameters, for actors.
    pub fn snapshot(&self) -> PolicySnapshot {
        PolicySnapshot { policy: self.policy.valid(), dims: self.dims, updates: self.updates }
    }

    /// An action from the online policy (see [`PolicySnapshot::act`]).
    pub fn act(&mut self, observation: &[f32], task: usize, mode: ActMode) -> Result<Acted, Error> {
        self.snapshot().act(observation, task, mode, &mut self.rng)
    }

    /// Stores a transition; rejects one of the wrong shape or with non-finite values.
    pub fn observe(&mut self, transition: Transition) -> Result<(), Error> {
        check_observation(self.dims, &transition.observation)?;
        check_observation(self.dims, &transition.next_observation)?;
        let finite = transition.action.iter().chain(&transition.rewards).all(|x| x.is_finite());
        if transition.action.len() != self.dims.action || transition.rewards.len() != self.config.tasks || !finite {
            return Err(Error::Usage(format!(
                "transition needs {} finite action values and {} rewards (got {} and {})",
                self.dims.action,
                self.config.tasks,
                transition.action.len(),
                transition.rewards.len()
            )));
        }
        self.replay.push(transition);
        Ok(())
    }

    /// Ends the episodes whose last transition never arrived where they stop (see
    /// [`Replay::close_open`]).
    pub fn close_open_episodes(&mut self) {
        self.replay.close_open();
    }

    /// One learner update, or `None` while replay holds fewer than `min_replay` transitions.
    pub fn update(&mut self) -> Option<UpdateMetrics> {
        if self.replay.len() < self.config.min_replay.max(1) {
            return None;
        }
        let batch = self.replay.sample(self.config.batch_segments, self.config.segment_length, &mut self.rng)?;
        Some(self.update_on(&batch))
    }

    fn update_on(&mut self, batch: &SegmentBatch) -> UpdateMetrics {
        let device = Default::default();
        let Dims { observation: obs, action: act } = self.dims;
        let (segments, length, tasks, n) =
            (batch.segments, batch.length, self.config.tasks, self.config.action_samples);
        let states_per_segment = length + 1;
        let all_rows = segments * states_per_segment;
        // Rows of `batch.states` that are a step's own state (not the bootstrap state).
        let step_rows: Vec<usize> =
            (0..segments).flat_map(|s| (0..length).map(move |t| s * states_per_segment + t)).collect();
        let steps = step_rows.len();
        let states = tensor::<Cpu, 2>(batch.states.clone(), [all_rows, obs], &device);

        // 1. Target policy samples, scored by the target critic.
        let target = HostPolicy::new(self.target_policy.forward(states.clone()));
        let mut samples = vec![0f32; tasks * n * all_rows * act];
        let mut log_pi_taken = vec![0f64; tasks * steps];
        for task in 0..tasks {
            for row in 0..all_rows {
                let Ok(mixture) = target.mixture(row, task) else { continue };
                for j in 0..n {
                    let a = mixture.sample(&mut self.rng);
                    let at = ((task * n + j) * all_rows + row) * act;
                    for (d, x) in a.iter().enumerate() {
                        samples[at + d] = *x as f32;
                    }
                }
            }
            for (i, &row) in step_rows.iter().enumerate() {
                let taken: Vec<f64> = batch.actions[i * act..][..act].iter().map(|&x| x as f64).collect();
                log_pi_taken[task * steps + i] =
                    target.mixture(row, task).map_or(f64::NEG_INFINITY, |m| m.log_prob(&taken));
            }
        }
        let features = self.target_critic.features(
            states.clone().repeat_dim(0, tasks * n),
            tensor(samples.clone(), [tasks * n * all_rows, act], &device),
        );
        let block = n * all_rows;
        let q_samples: Vec<Vec<f32>> = (0..tasks)
            .map(|t| host(self.target_critic.head(t, features.clone().narrow(0, t * block, block))))
            .collect();
        let step_states = host(states.clone())
            .chunks(obs)
            .enumerate()
            .filter(|(r, _)| r % states_per_segment < length)
            .flat_map(|(_, s)| s.to_vec())
            .collect::<Vec<f32>>();
        let step_states_cpu = tensor::<Cpu, 2>(step_states.clone(), [steps, obs], &device);
        let actions_cpu = tensor::<Cpu, 2>(batch.actions.clone(), [steps, act], &device);
        let q_taken = host(self.target_critic.forward(step_states_cpu.clone(), actions_cpu));

        // 2. E-step per task, at the steps' own states.
        let mut weights = Vec::with_capacity(tasks);
        let mut kl_e_step = Vec::with_capacity(tasks);
        for (task, q) in q_samples.iter().enumerate() {
            let rows_by_samples: Vec<f64> =
                step_rows.iter().flat_map(|&row| (0..n).map(move |j| q[j * all_rows + row] as f64)).collect();
            let e = e_step_and_update(&rows_by_samples, n, &mut self.duals.temperature[task]);
            kl_e_step.push(e.kl);
            // `[N, steps]` for the M-step.
            let mut w = vec![0f32; n * steps];
            for i in 0..steps {
                for j in 0..n {
                    w[j * steps + i] = e.weights[i * n + j] as f32;
                }
            }
            weights.push(w);
        }

        // 3. Retrace targets and the critic step.
        let gamma = self.config.discount;
        let mut targets = vec![0f32; steps * tasks];
        for task in 0..tasks {
            let v = |row: usize| (0..n).map(|j| q_samples[task][j * all_rows + row] as f64).sum::<f64>() / n as f64;
            for s in 0..segments {
                let i0 = s * length;
                let rewards: Vec<f64> = (0..length).map(|t| batch.rewards[(i0 + t) * tasks + task] as f64).collect();
                let discounts: Vec<f64> =
                    (0..length).map(|t| if batch.terminal[i0 + t] { 0.0 } else { gamma }).collect();
                let mut q: Vec<f64> = (0..length).map(|t| q_taken[(i0 + t) * tasks + task] as f64).collect();
                let values: Vec<f64> = (0..=length).map(|t| v(s * states_per_segment + t)).collect();
                q.push(values[length]);
                let mut c: Vec<f64> = (0..length)
                    .map(|t| {
                        let i = i0 + t;
                        trace_coefficient(
                            log_pi_taken[task * steps + i],
                            batch.log_behaviour[i] as f64,
                            self.config.retrace_lambda,
                        )
                    })
                    .collect();
                c.push(0.0);
                let segment = Segment { rewards: &rewards, discounts: &discounts, q: &q, v: &values, c: &c };
                for (t, y) in retrace(&segment).into_iter().enumerate() {
                    targets[(i0 + t) * tasks + task] = y as f32;
                }
            }
        }
        let mean_target = targets.iter().map(|&y| y as f64).sum::<f64>() / targets.len() as f64;
        let step_states_train = tensor::<Train, 2>(step_states, [steps, obs], &device);
        let q = self.critic.forward(step_states_train.clone(), tensor(batch.actions.clone(), [steps, act], &device));
        let td = q - tensor::<Train, 2>(targets, [steps, tasks], &device);
        let critic_loss = (td.clone() * td).mean();
        let critic_loss_value = host(critic_loss.clone()).first().copied().unwrap_or(f32::NAN) as f64;
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self.critic_optimizer.step(self.config.learning_rate, self.critic.clone(), grads);

        // 4. M-step.
        let online = self.policy.forward(step_states_train);
        let target_at_steps = target.select_rows::<Train>(&step_rows, &device);
        let weighted: Vec<WeightedSamples<Train>> = (0..tasks)
            .map(|task| {
                let mut a = vec![0f32; n * steps * act];
                for j in 0..n {
                    for (i, &row) in step_rows.iter().enumerate() {
                        let from = ((task * n + j) * all_rows + row) * act;
                        a[(j * steps + i) * act..][..act].copy_from_slice(&samples[from..from + act]);
                    }
                }
                WeightedSamples {
                    actions: tensor(a, [n, steps, act], &device),
                    weights: tensor(std::mem::take(&mut weights[task]), [n, steps], &device),
                }
            })
            .collect();
        let m = m_step(&online, &target_at_steps, &weighted, &self.duals.multipliers());
        let grads = GradientsParams::from_grads(m.loss.backward(), &self.policy);
        let before = self.policy.clone();
        let stepped = self.policy_optimizer.step(self.config.learning_rate, self.policy.clone(), grads);
        let (accepted, step_fraction) =
            self.within_bounds(before, stepped, step_states_cpu, &target.select_rows::<Cpu>(&step_rows, &device));
        self.policy = accepted;
        Duals::step(&mut self.duals.categorical, &m.kl_categorical);
        Duals::step(&mut self.duals.mean, &m.kl_mean);
        Duals::step(&mut self.duals.std, &m.kl_std);

        // 5. Targets.
        self.updates += 1;
        if self.updates.is_multiple_of(self.config.target_period.max(1)) {
            self.target_policy = self.policy.valid();
            self.target_critic = self.critic.valid();
        }
        UpdateMetrics {
            updates: self.updates,
            critic_loss: critic_loss_value,
            mean_target,
            log_likelihood: m.log_likelihood,
            temperature: self.duals.temperature.iter().map(Dual::value).collect(),
            kl_e_step,
            kl_categorical: m.kl_categorical,
            kl_mean: m.kl_mean,
            kl_std: m.kl_std,
            step_fraction,
        }
    }

    /// The largest fraction of the policy's step (1, ½, ¼, …) after which every decoupled KL to
    /// the target is within its bound at `states`, or no step at all: a backtracking line search
    /// behind the multipliers. Adam's first steps after a target update move by the full learning
    /// rate whatever the penalty, and at the paper's rate that alone can take σ several times
    /// past ε_Σ = 1e-5; and while the duals lag, the policy would drift past its bounds.
    fn within_bounds(
        &self,
        before: MixturePolicy<Train>,
        stepped: MixturePolicy<Train>,
        states: Tensor<Cpu, 2>,
        target: &PolicyOutput<Cpu>,
    ) -> (MixturePolicy<Train>, f64) {
        let c = &self.config;
        let bounds = [c.epsilon_categorical, c.epsilon_mean, c.epsilon_std];
        let fits = |policy: &MixturePolicy<Train>| {
            let kls = measured_kls(&policy.valid().forward(states.clone()), target);
            kls.iter().zip(bounds).all(|(kl, bound)| kl.iter().all(|&x| x <= bound))
        };
        if fits(&stepped) {
            return (stepped, 1.0);
        }
        let mut beta = 1.0;
        for _ in 0..LINE_SEARCH_HALVINGS {
            beta *= 0.5;
            let candidate = interpolate(&before, stepped.clone(), beta);
            if fits(&candidate) {
                return (candidate, beta);
            }
        }
        (before, 0.0)
    }

    /// The decoupled KLs of the online policy from the target policy at `states` (row-major
    /// `[rows][observation]`): categorical per task, mean and std per action dimension.
    pub fn kl_from_target(&self, states: &[f32]) -> [Vec<f64>; 3] {
        let rows = states.len() / self.dims.observation.max(1);
        let x = tensor::<Cpu, 2>(
            states[..rows * self.dims.observation].to_vec(),
            [rows, self.dims.observation],
            &Default::default(),
        );
        measured_kls(&self.policy.valid().forward(x.clone()), &self.target_policy.forward(x))
    }

    /// Writes a checkpoint atomically: a temporary file beside `path`, synced, then renamed.
    pub fn save(&self, path: &Path) -> Result<(), Error> {
        let recorder = Bytes::default();
        let record = |r: Result<Vec<u8>, _>| r.map_err(record_error);
        let checkpoint = Checkpoint {
            config: self.config.clone(),
            dims: self.dims,
            updates: self.updates,
            seed: self.seed,
            duals: self.duals.clone(),
            policy: record(Recorder::<Train>::record(&recorder, self.policy.clone().into_record(), ()))?,
            critic: record(Recorder::<Train>::record(&recorder, self.critic.clone().into_record(), ()))?,
            target_policy: record(Recorder::<Cpu>::record(&recorder, self.target_policy.clone().into_record(), ()))?,
            target_critic: record(Recorder::<Cpu>::record(&recorder, self.target_critic.clone().into_record(), ()))?,
            policy_optimizer: record(Recorder::<Train>::record(&recorder, self.policy_optimizer.to_record(), ()))?,
            critic_optimizer: record(Recorder::<Train>::record(&recorder, self.critic_optimizer.to_record(), ()))?,
        };
        let body = postcard::to_stdvec(&checkpoint).map_err(|e| Error::Usage(format!("checkpoint: {e}")))?;
        let mut bytes = Vec::with_capacity(body.len() + 12);
        bytes.extend_from_slice(CHECKPOINT_MAGIC);
        bytes.extend_from_slice(&body);
        bytes.extend_from_slice(&crc32(&body).to_le_bytes());
        crate::report::write_atomic(path, &bytes)
    }

    /// Loads a checkpoint written by [`Agent::save`], with an empty replay.
    pub fn load(path: &Path) -> Result<Self, Error> {
        let bytes = std::fs::read(path)?;
        let bad = |message: &str| Error::Format { path: path.display().to_string(), message: message.to_string() };
        if bytes.len() < CHECKPOINT_MAGIC.len() + 4 || &bytes[..CHECKPOINT_MAGIC.len()] != CHECKPOINT_MAGIC {
            return Err(bad("not an agent checkpoint"));
        }
        let body = &bytes[CHECKPOINT_MAGIC.len()..bytes.len() - 4];
        let crc = u32::from_le_bytes(bytes[bytes.len() - 4..].try_into().map_err(|_| bad("truncated"))?);
        if crc32(body) != crc {
            return Err(bad("checksum mismatch: the checkpoint is damaged"));
        }
        let c: Checkpoint = postcard::from_bytes(body).map_err(|e| bad(&format!("unreadable: {e}")))?;
        let mut agent = Self::new(c.config, c.dims, c.seed)?;
        let device = Default::default();
        let recorder = Bytes::default();
        let load_err = |e| bad(&format!("parameters do not fit the configuration: {e}"));
        agent.policy =
            agent.policy.load_record(Recorder::<Train>::load(&recorder, c.policy, &device).map_err(load_err)?);
        agent.critic =
            agent.critic.load_record(Recorder::<Train>::load(&recorder, c.critic, &device).map_err(load_err)?);
        agent.target_policy = agent
            .target_policy
            .load_record(Recorder::<Cpu>::load(&recorder, c.target_policy, &device).map_err(load_err)?);
        agent.target_critic = agent
            .target_critic
            .load_record(Recorder::<Cpu>::load(&recorder, c.target_critic, &device).map_err(load_err)?);
        agent.policy_optimizer = agent
            .policy_optimizer
            .load_record(Recorder::<Train>::load(&recorder, c.policy_optimizer, &device).map_err(load_err)?);
        agent.critic_optimizer = agent
            .critic_optimizer
            .load_record(Recorder::<Train>::load(&recorder, c.critic_optimizer, &device).map_err(load_err)?);
        agent.duals = c.duals;
        agent.updates = c.updates;
        agent.rng = SmallRng::seed_from_u64(c.seed ^ c.updates);
        Ok(agent)
    }
}
