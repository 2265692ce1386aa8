//! The agent the actors and the training loop call: SAC-X with an RHPO policy trained by MPO
//! (and single-task MPO as the special case of one task and one component), on any burn
//! backend with autodiff.
//!
//! - [`Agent::act`] / [`PolicySnapshot::act`]: an action for an observation stack and a task,
//!   sampled for exploring or the policy's mean for evaluation;
//! - [`Agent::update`]: one learner step on a batch of replay segments (below), returning its
//!   metrics; replay itself is the caller's ([`crate::replay`]);
//! - [`Agent::snapshot`]: the policy's parameters, on the CPU, for actors on other threads;
//! - [`Agent::to_bytes`] / [`Agent::from_bytes`]: a checkpoint ([`crate::checkpoint`]).
//!
//! One update, on a batch of replay segments:
//! 1. the target policy samples N actions per state for every task; the target critic scores
//!    them, giving `V_t(s)` for Retrace and the E-step's `Q_t(s, a_j)`;
//! 2. per task, the E-step weights and a step of its temperature ([`crate::estep`]);
//! 3. Retrace targets per task ([`crate::retrace`]) and one Adam step of the critic;
//! 4. the M-step ([`crate::mstep`]), one Adam step of the policy, and a step of every
//!    KL multiplier on the KLs it measured;
//! 5. every `target_period` updates the target networks are set to the online ones.
//!
//! The online networks train on the backend `B`; their targets live on its inner backend,
//! where nothing records gradients.

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer};
use burn::tensor::Tensor;
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;
use rand::rngs::SmallRng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::config::{Dims, LearnerConfig};
use crate::dual::Dual;
use crate::estep::e_step_and_update;
use crate::host::{HostCritic, Scratch};
use crate::mstep::{Multipliers, WeightedSamples, m_step, measured_kls};
use crate::nets::{MixturePolicy, MultiHeadCritic, PolicyOutput, interpolate};
use crate::policy::{ActMode, Acted, HostPolicy, PolicySnapshot, act, host, tensor};
use crate::replay::SegmentBatch;
use crate::retrace::{Segment, retrace, trace_coefficient};

/// The backend without autodiff under a training backend `B`.
pub type Inner<B> = <B as AutodiffBackend>::InnerBackend;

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
    /// The categorical KLs' multipliers per task, after their step.
    pub alpha_categorical: Vec<f64>,
    /// The means' KL multipliers per action dimension, after their step.
    pub alpha_mean: Vec<f64>,
    /// The standard deviations' KL multipliers per action dimension, after their step.
    pub alpha_std: Vec<f64>,
    /// Fraction of the policy's Adam step the KL line search kept.
    pub step_fraction: f64,
}

/// The M-step's dual variables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Duals {
    temperature: Vec<Dual>,
    categorical: Vec<Dual>,
    mean: Vec<Dual>,
    std: Vec<Dual>,
}

impl Duals {
    pub(crate) fn new(config: &LearnerConfig, dims: Dims) -> Self {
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
        Multipliers { categorical: values(&self.categorical), mean: values(&self.mean), std: values(&self.std) }
    }

    fn step(duals: &mut [Dual], measured: &[f64]) {
        for (dual, &kl) in duals.iter_mut().zip(measured) {
            dual.step(kl);
        }
    }
}

/// The current values of some duals.
fn values(duals: &[Dual]) -> Vec<f64> {
    duals.iter().map(Dual::value).collect()
}

type PolicyOptimizer<B> = OptimizerAdaptor<Adam, MixturePolicy<B>, B>;
type CriticOptimizer<B> = OptimizerAdaptor<Adam, MultiHeadCritic<B>, B>;

/// The learner: networks, their targets, optimisers and duals.
pub struct Agent<B: AutodiffBackend> {
    pub(crate) config: LearnerConfig,
    pub(crate) dims: Dims,
    pub(crate) device: B::Device,
    pub(crate) policy: MixturePolicy<B>,
    pub(crate) critic: MultiHeadCritic<B>,
    pub(crate) target_policy: MixturePolicy<Inner<B>>,
    pub(crate) target_critic: MultiHeadCritic<Inner<B>>,
    /// The target critic's parameters on the host, for the E-step's rows ([`crate::host`]).
    pub(crate) host_critic: HostCritic,
    /// The host path's buffers, kept across updates.
    pub(crate) scratch: Scratch,
    pub(crate) policy_optimizer: PolicyOptimizer<B>,
    pub(crate) critic_optimizer: CriticOptimizer<B>,
    pub(crate) duals: Duals,
    pub(crate) rng: SmallRng,
    pub(crate) updates: u64,
    pub(crate) seed: u64,
}

/// Halvings the KL line search tries before it keeps the policy as it was.
const LINE_SEARCH_HALVINGS: usize = 8;

impl<B: AutodiffBackend> Agent<B> {
    /// A fresh agent for an environment of the given widths on `B`'s default device; `seed`
    /// fixes its initial parameters and its sampling.
    pub fn new(config: LearnerConfig, dims: Dims, seed: u64) -> Result<Self, Error> {
        Self::on_device(config, dims, seed, B::Device::default())
    }

    /// A fresh agent on `device`.
    pub fn on_device(config: LearnerConfig, dims: Dims, seed: u64, device: B::Device) -> Result<Self, Error> {
        config.validate(dims)?;
        B::seed(&device, seed);
        let policy = MixturePolicy::new(&config.policy, dims.observation, dims.action, config.tasks, &device);
        let critic = MultiHeadCritic::new(&config.critic, dims.observation, dims.action, config.tasks, &device);
        Ok(Self {
            target_policy: policy.valid(),
            host_critic: critic.valid().to_host(dims.observation)?,
            scratch: Scratch::default(),
            target_critic: critic.valid(),
            policy,
            critic,
            policy_optimizer: AdamConfig::new().init(),
            critic_optimizer: AdamConfig::new().init(),
            duals: Duals::new(&config, dims),
            rng: SmallRng::seed_from_u64(seed),
            updates: 0,
            seed,
            config,
            dims,
            device,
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

    /// The online policy's parameters on the CPU, for actors.
    pub fn snapshot(&self) -> Result<PolicySnapshot, Error> {
        PolicySnapshot::of(self.policy.valid(), &self.config.policy, self.config.tasks, self.dims, self.updates)
    }

    /// An action from the online policy (see [`PolicySnapshot::act`]).
    pub fn act(&mut self, observation: &[f32], task: usize, mode: ActMode) -> Result<Acted, Error> {
        act(&self.policy.valid(), self.dims, observation, task, mode, &mut self.rng, &self.device)
    }

    /// Sets the target critic, and its host copy with it.
    pub(crate) fn set_target_critic(&mut self, critic: MultiHeadCritic<Inner<B>>) {
        // The same shape as the critic the agent was made with, which had a host copy.
        if let Ok(host) = critic.to_host(self.dims.observation) {
            self.host_critic = host;
        }
        self.target_critic = critic;
    }

    /// One learner update on `batch` (from [`crate::replay::Replay::sample`] with this agent's
    /// `batch_segments` and `segment_length`, or any other shape that fits its widths).
    pub fn update(&mut self, batch: &SegmentBatch) -> Result<UpdateMetrics, Error> {
        batch.check(self.dims, self.config.tasks)?;
        let metrics = self.update_on(batch);
        if !(metrics.critic_loss.is_finite() && metrics.log_likelihood.is_finite()) {
            return Err(Error::Diverged(format!(
                "update {}: critic loss {}, M-step log-likelihood {}",
                metrics.updates, metrics.critic_loss, metrics.log_likelihood
            )));
        }
        Ok(metrics)
    }

    fn update_on(&mut self, batch: &SegmentBatch) -> UpdateMetrics {
        let device = self.device.clone();
        let Dims { observation: obs, action: act } = self.dims;
        let (segments, length, tasks, n) =
            (batch.segments, batch.length, self.config.tasks, self.config.action_samples);
        let states_per_segment = length + 1;
        let all_rows = segments * states_per_segment;
        // Rows of `batch.states` that are a step's own state (not the bootstrap state).
        let step_rows: Vec<usize> =
            (0..segments).flat_map(|s| (0..length).map(move |t| s * states_per_segment + t)).collect();
        let steps = step_rows.len();
        let states = tensor::<Inner<B>, 2>(batch.states.clone(), [all_rows, obs], &device);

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
        // Scored on the host path: the first layer's state part once for all tasks and samples.
        let block = n * all_rows * act;
        self.host_critic.state_part(&batch.states, all_rows, &mut self.scratch);
        let q_samples: Vec<Vec<f32>> = (0..tasks)
            .map(|t| {
                let actions = &samples[t * block..][..block];
                self.host_critic.q_from_state_part(t, actions, all_rows, n, &mut self.scratch).to_vec()
            })
            .collect();
        let step_states = host(states.clone())
            .chunks(obs)
            .enumerate()
            .filter(|(r, _)| r % states_per_segment < length)
            .flat_map(|(_, s)| s.to_vec())
            .collect::<Vec<f32>>();
        let step_states_cpu = tensor::<Inner<B>, 2>(step_states.clone(), [steps, obs], &device);
        let actions_cpu = tensor::<Inner<B>, 2>(batch.actions.clone(), [steps, act], &device);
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
        let step_states_train = tensor::<B, 2>(step_states, [steps, obs], &device);
        let q = self.critic.forward(step_states_train.clone(), tensor(batch.actions.clone(), [steps, act], &device));
        let td = q - tensor::<B, 2>(targets, [steps, tasks], &device);
        let critic_loss = (td.clone() * td).mean();
        let critic_loss_value = host(critic_loss.clone()).first().copied().unwrap_or(f32::NAN) as f64;
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self.critic_optimizer.step(self.config.learning_rate, self.critic.clone(), grads);

        // 4. M-step.
        let online = self.policy.forward(step_states_train);
        let target_at_steps = target.select_rows::<B>(&step_rows, &device);
        let weighted: Vec<WeightedSamples<B>> = (0..tasks)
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
            self.within_bounds(before, stepped, step_states_cpu, &target.select_rows::<Inner<B>>(&step_rows, &device));
        self.policy = accepted;
        Duals::step(&mut self.duals.categorical, &m.kl_categorical);
        Duals::step(&mut self.duals.mean, &m.kl_mean);
        Duals::step(&mut self.duals.std, &m.kl_std);

        // 5. Targets.
        self.updates += 1;
        if self.updates.is_multiple_of(self.config.target_period.max(1)) {
            self.target_policy = self.policy.valid();
            self.set_target_critic(self.critic.valid());
        }
        UpdateMetrics {
            updates: self.updates,
            critic_loss: critic_loss_value,
            mean_target,
            log_likelihood: m.log_likelihood,
            temperature: values(&self.duals.temperature),
            kl_e_step,
            kl_categorical: m.kl_categorical,
            kl_mean: m.kl_mean,
            kl_std: m.kl_std,
            alpha_categorical: values(&self.duals.categorical),
            alpha_mean: values(&self.duals.mean),
            alpha_std: values(&self.duals.std),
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
        before: MixturePolicy<B>,
        stepped: MixturePolicy<B>,
        states: Tensor<Inner<B>, 2>,
        target: &PolicyOutput<Inner<B>>,
    ) -> (MixturePolicy<B>, f64) {
        let c = &self.config;
        let bounds = [c.epsilon_categorical, c.epsilon_mean, c.epsilon_std];
        let fits = |policy: &MixturePolicy<B>| {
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
        let x = tensor::<Inner<B>, 2>(
            states[..rows * self.dims.observation].to_vec(),
            [rows, self.dims.observation],
            &self.device,
        );
        measured_kls(&self.policy.valid().forward(x.clone()), &self.target_policy.forward(x))
    }
}
