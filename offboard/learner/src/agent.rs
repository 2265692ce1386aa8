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
//! One update, on a batch of replay segments, all of it tensor operations
//! ([`crate::batched`]) except the target critic's many sampled rows, which take the host path
//! ([`crate::host`]):
//! 1. the target policy samples N actions per state for every task; the target critic scores
//!    them, giving `V_t(s)` for Retrace and the E-step's `Q_t(s, a_j)`;
//! 2. per task, the E-step weights and a step of its temperature (over the N samples and, with
//!    [`LearnerConfig::e_step_taken_action`], the action replay holds for the step);
//! 3. Retrace targets per task;
//! 4. side by side, on two threads: one Adam step of the critic on the Retrace targets; and
//!    the M-step ([`crate::mstep`]) with one Adam step of the policy; then a step of every KL
//!    multiplier on the KLs the M-step measured;
//! 5. every `target_period` updates the target networks are set to the online ones.
//!
//! The online networks train on the backend `B`; their targets live on its inner backend,
//! where nothing records gradients.

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer};
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Int, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::SmallRng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::backend::TrainBackend;
use crate::batched::mixture::{self, Noise};
use crate::batched::retrace::{self, Segments, trace_coefficients};
use crate::batched::{estep, to_f64};
use crate::config::{Dims, LearnerConfig};
use crate::dual::Dual;
use crate::host::{HostCritic, Scratch};
use crate::mstep::{MStep, Multipliers, WeightedSamples, m_step, measured_kls};
use crate::nets::{MixturePolicy, MultiHeadCritic, PolicyOutput};
use crate::policy::{ActMode, Acted, PolicySnapshot, act, host, tensor};
use crate::replay::SegmentBatch;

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
    /// With [`LearnerConfig::e_step_taken_action`], the E-step's weight on each step's replayed
    /// action, averaged over the batch's steps, per task: above `1 / (N + 1)` the critic values
    /// the replayed actions above the policy's own samples, and they pull the policy. Zero
    /// per task without the option (the replayed action is not weighed).
    pub taken_action_weight: Vec<f64>,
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
    /// The target policy's standard deviation per action dimension, averaged over the batch's
    /// states and the components: how much the policy still explores.
    pub policy_std: Vec<f64>,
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
pub struct Agent<B: TrainBackend> {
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

impl<B: TrainBackend> Agent<B> {
    /// A fresh agent for an environment of the given widths on `B`'s default device; `seed`
    /// fixes its initial parameters and its sampling.
    pub fn new(config: LearnerConfig, dims: Dims, seed: u64) -> Result<Self, Error> {
        Self::on_device(config, dims, seed, B::Device::default())
    }

    /// A fresh agent on `device`.
    pub fn on_device(config: LearnerConfig, dims: Dims, seed: u64, device: B::Device) -> Result<Self, Error> {
        config.validate(dims)?;
        B::check_available()?;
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
        let all_rows = segments * (length + 1);
        let steps = segments * length;
        let states = tensor::<Inner<B>, 2>(batch.states.clone(), [all_rows, obs], &device);
        let step_rows = step_rows::<Inner<B>>(segments, length, &device);
        let step_states = states.clone().select(0, step_rows.clone());
        let actions = tensor::<Inner<B>, 2>(batch.actions.clone(), [steps, act], &device);

        // 1. Target policy samples at every state, scored by the target critic on the host path;
        //    the target networks at the actions taken.
        let target = self.target_policy.forward(states);
        let noise = Noise::draw(&mut self.rng, [tasks, n, all_rows, act], &device);
        let samples = mixture::sample(&target, &noise);
        let q_samples = self.score_samples(&batch.states, &host(samples.clone()), all_rows, &device);
        let q_taken = self.target_critic.forward(step_states.clone(), actions.clone());
        let target_at_steps = target.select(step_rows.clone());
        let log_pi_taken = mixture::log_prob_per_task(&target_at_steps, actions.clone());
        let policy_std = to_f64(target_at_steps.stds.clone().mean_dim(0).mean_dim(1).reshape([act]));

        // 2. E-step per task, at the steps' own states.
        let (candidate_q, candidates) = e_step_candidates(
            q_samples.clone().select(2, step_rows.clone()),
            samples.select(2, step_rows.clone()),
            self.config.e_step_taken_action.then(|| (q_taken.clone(), actions.clone())),
        );
        let e = estep::e_step_and_update(candidate_q, &mut self.duals.temperature);
        let taken_action_weight = if self.config.e_step_taken_action {
            to_f64(e.weights.clone().narrow(1, n, 1).mean_dim(2).reshape([tasks]))
        } else {
            vec![0.0; tasks]
        };

        // 3. Retrace targets per task.
        let targets = self.retrace_targets(batch, q_samples, q_taken, log_pi_taken);
        let mean_target = to_f64(targets.clone().mean()).first().copied().unwrap_or(f64::NAN);

        // 4. The critic's step and the policy's step (the M-step) need nothing from each other:
        //    they run side by side.
        let columns = candidates.dims()[1];
        let weighted: Vec<WeightedSamples<B>> = (0..tasks)
            .map(|task| WeightedSamples {
                actions: Tensor::from_inner(candidates.clone().narrow(0, task, 1).reshape([columns, steps, act])),
                weights: Tensor::from_inner(e.weights.clone().narrow(0, task, 1).reshape([columns, steps])),
            })
            .collect();
        let lr = self.config.learning_rate;
        let multipliers = self.duals.multipliers();
        let (critic, critic_optimizer) = (self.critic.clone(), &mut self.critic_optimizer);
        let (policy, policy_optimizer) = (self.policy.clone(), &mut self.policy_optimizer);
        let critic_states = Tensor::from_inner(step_states.clone());
        let critic_actions = Tensor::from_inner(actions);
        let ((critic, critic_loss), (policy, m)) = rayon::join(
            move || critic_step(critic, critic_optimizer, lr, critic_states, critic_actions, targets),
            move || policy_step(policy, policy_optimizer, lr, &multipliers, step_states, target_at_steps, &weighted),
        );
        self.critic = critic;
        self.policy = policy;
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
            critic_loss,
            mean_target,
            log_likelihood: m.log_likelihood,
            temperature: values(&self.duals.temperature),
            kl_e_step: e.kl,
            taken_action_weight,
            kl_categorical: m.kl_categorical,
            kl_mean: m.kl_mean,
            kl_std: m.kl_std,
            alpha_categorical: values(&self.duals.categorical),
            alpha_mean: values(&self.duals.mean),
            alpha_std: values(&self.duals.std),
            policy_std,
        }
    }

    /// The target critic at `[tasks, N, rows, A]` sampled actions (`samples`, on the host) for
    /// the `rows` states of `states`: `[tasks, N, rows]`. The first layer's state part is
    /// computed once for every task and sample.
    fn score_samples(
        &mut self,
        states: &[f32],
        samples: &[f32],
        rows: usize,
        device: &B::Device,
    ) -> Tensor<Inner<B>, 3> {
        let (tasks, n) = (self.config.tasks, self.config.action_samples);
        let block = n * rows * self.dims.action;
        self.host_critic.state_part(states, rows, &mut self.scratch);
        let mut q = Vec::with_capacity(tasks * n * rows);
        for (task, actions) in samples.chunks_exact(block).enumerate() {
            q.extend_from_slice(self.host_critic.q_from_state_part(task, actions, rows, n, &mut self.scratch));
        }
        tensor(q, [tasks, n, rows], device)
    }

    /// The critic's Retrace targets, `[steps, tasks]`, from the target critic's values at the
    /// samples (`[tasks, N, rows]`) and at the actions taken (`[steps, tasks]`), and the target
    /// policy's log-density of those actions (`[tasks, steps]`); clipped to the possible returns
    /// when the rewards' range is known.
    fn retrace_targets(
        &self,
        batch: &SegmentBatch,
        q_samples: Tensor<Inner<B>, 3>,
        q_taken: Tensor<Inner<B>, 2>,
        log_pi_taken: Tensor<Inner<B>, 2>,
    ) -> Tensor<Inner<B>, 2> {
        let (segments, length, tasks) = (batch.segments, batch.length, self.config.tasks);
        let steps = segments * length;
        let device = &self.device;
        let by_segment = |x: Tensor<Inner<B>, 2>, width: usize| x.reshape([tasks, segments, width]);
        let gamma = self.config.discount as f32;
        let discounts: Vec<f32> = batch.terminal.iter().map(|&end| if end { 0.0 } else { gamma }).collect();
        let log_mu = tensor::<Inner<B>, 2>(batch.log_behaviour.clone(), [1, steps], device);
        let traces = trace_coefficients(log_pi_taken, log_mu.expand([tasks, steps]), self.config.retrace_lambda);
        let targets = retrace::retrace(&Segments {
            rewards: by_segment(tensor(batch.rewards.clone(), [steps, tasks], device).swap_dims(0, 1), length),
            discounts: tensor(discounts, [1, segments, length], device),
            q: by_segment(q_taken.swap_dims(0, 1), length),
            values: q_samples.mean_dim(1).reshape([tasks, segments, length + 1]),
            traces: by_segment(traces, length),
        });
        let targets = targets.reshape([tasks, steps]).swap_dims(0, 1);
        match self.config.return_bounds() {
            Some((lowest, highest)) => targets.clamp(lowest as f32, highest as f32),
            None => targets,
        }
    }

    /// Every task's value under the online critic for `actions` (row-major `[rows][action]`)
    /// taken at `states` (`[rows][observation]`): `[rows][tasks]`, for reading what the critic
    /// learned.
    pub fn q_values(&self, states: &[f32], actions: &[f32]) -> Result<Vec<f32>, Error> {
        let Dims { observation, action } = self.dims;
        let rows = states.len() / observation.max(1);
        if states.len() != rows * observation || actions.len() != rows * action {
            return Err(Error::Input(format!(
                "{} state values and {} action values are not whole rows of {observation} and {action}",
                states.len(),
                actions.len()
            )));
        }
        let x = tensor::<Inner<B>, 2>(states.to_vec(), [rows, observation], &self.device);
        let a = tensor::<Inner<B>, 2>(actions.to_vec(), [rows, action], &self.device);
        Ok(host(self.critic.valid().forward(x, a)))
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

/// What the E-step weighs at each step: the target critic's values `[tasks, N, steps]` at the
/// sampled actions `[tasks, N, steps, A]`, and with `taken` (the values `[steps, tasks]` at the
/// actions replay holds, and those actions `[steps, A]`) one more column holding the taken
/// action for every task: `[tasks, N + 1, steps]` and `[tasks, N + 1, steps, A]`.
fn e_step_candidates<B: Backend>(
    q_samples: Tensor<B, 3>,
    samples: Tensor<B, 4>,
    taken: Option<(Tensor<B, 2>, Tensor<B, 2>)>,
) -> (Tensor<B, 3>, Tensor<B, 4>) {
    let Some((q_taken, actions)) = taken else { return (q_samples, samples) };
    let [tasks, _, steps, act] = samples.dims();
    let q_taken = q_taken.swap_dims(0, 1).reshape([tasks, 1, steps]);
    let actions = actions.reshape([1, 1, steps, act]).expand([tasks, 1, steps, act]);
    (Tensor::cat(vec![q_samples, q_taken], 1), Tensor::cat(vec![samples, actions], 1))
}

/// Rows of a batch's states that are a step's own state, not a segment's bootstrap state.
fn step_rows<B: Backend>(segments: usize, length: usize, device: &B::Device) -> Tensor<B, 1, Int> {
    let rows: Vec<i64> = (0..segments).flat_map(|s| (0..length).map(move |t| (s * (length + 1) + t) as i64)).collect();
    let count = rows.len();
    Tensor::from_data(TensorData::new(rows, [count]), device)
}

/// One Adam step of the critic on the squared TD error to `targets` (`[steps, tasks]`, on the
/// inner backend) at `states` and `actions`; the stepped critic and the loss before the step.
fn critic_step<B: TrainBackend>(
    critic: MultiHeadCritic<B>,
    optimizer: &mut CriticOptimizer<B>,
    learning_rate: f64,
    states: Tensor<B, 2>,
    actions: Tensor<B, 2>,
    targets: Tensor<Inner<B>, 2>,
) -> (MultiHeadCritic<B>, f64) {
    let td = critic.forward(states, actions) - Tensor::from_inner(targets);
    let loss = (td.clone() * td).mean();
    let loss_value = host(loss.clone()).first().copied().unwrap_or(f32::NAN) as f64;
    let grads = GradientsParams::from_grads(loss.backward(), &critic);
    (optimizer.step(learning_rate, critic, grads), loss_value)
}

/// The M-step at `states` (on the inner backend) against the target policy's outputs there,
/// and one Adam step of the policy on its Lagrangian: the stepped policy and the M-step's
/// measurements. Nothing else holds the policy within its bounds; the multipliers do, as in
/// MPO and RHPO, so a KL may pass its bound for a while until its multiplier has risen.
fn policy_step<B: TrainBackend>(
    policy: MixturePolicy<B>,
    optimizer: &mut PolicyOptimizer<B>,
    learning_rate: f64,
    multipliers: &Multipliers,
    states: Tensor<Inner<B>, 2>,
    target: PolicyOutput<Inner<B>>,
    samples: &[WeightedSamples<B>],
) -> (MixturePolicy<B>, MStep<B>) {
    let online = policy.forward(Tensor::from_inner(states));
    let m = m_step(&online, &PolicyOutput::from_inner(target), samples, multipliers);
    let grads = GradientsParams::from_grads(m.loss.backward(), &policy);
    (optimizer.step(learning_rate, policy, grads), m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::Cpu;

    fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D]) -> Tensor<Cpu, D> {
        Tensor::from_data(TensorData::new(values, shape), &Default::default())
    }

    #[test]
    fn the_taken_action_is_one_more_candidate_for_every_task() {
        // 2 tasks, 3 samples, 2 steps, 1-wide actions; values and actions name their place.
        let q = tensor((0..12).map(|i| i as f32).collect(), [2, 3, 2]);
        let samples = tensor((0..12).map(|i| 100.0 + i as f32).collect(), [2, 3, 2, 1]);
        let (same_q, same_samples) = e_step_candidates(q.clone(), samples.clone(), None);
        assert_eq!((host(same_q), host(same_samples)), (host(q.clone()), host(samples.clone())));
        // Taken: step 0 valued [50, 60] by the two tasks, step 1 [51, 61]; actions -1 and -2.
        let taken = (tensor(vec![50.0, 60.0, 51.0, 61.0], [2, 2]), tensor(vec![-1.0, -2.0], [2, 1]));
        let (q, samples) = e_step_candidates(q, samples, Some(taken));
        assert_eq!(q.dims(), [2, 4, 2]);
        assert_eq!(host(q.narrow(1, 3, 1)), vec![50.0, 51.0, 60.0, 61.0]);
        assert_eq!(host(samples.clone().narrow(1, 3, 1)), vec![-1.0, -2.0, -1.0, -2.0]);
        assert_eq!(host(samples.narrow(1, 0, 3)), (0..12).map(|i| 100.0 + i as f32).collect::<Vec<_>>());
    }
}
