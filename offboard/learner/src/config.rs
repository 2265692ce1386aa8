//! The learner's configuration and the widths of what the environment gives and takes.

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::nets::{CriticNetConfig, PolicyNetConfig};

/// Everything that shapes the learner; the defaults are the paper's SAC-X + RHPO.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// Bound on each task's categorical KL, ε_α (RHPO; the paper does not state it). On the
    /// learner's point-mass test, 1e-3 learns the goal and 1e-2 does not (`docs/learning/`).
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
    /// The range every task's reward lies in, `[lowest, highest]`. When it is known, the critic's
    /// Retrace targets are clipped to the returns it allows, `[lowest, highest] / (1 − γ)`, so
    /// an overestimating critic cannot bootstrap itself past any possible return. `None` (the
    /// paper's) clips nothing. A checkpoint keeps it after the rest of the configuration (see
    /// [`crate::checkpoint`]).
    #[serde(skip)]
    pub reward_range: Option<[f64; 2]>,
    /// Whether the E-step scores each step's replayed action beside the N actions sampled from
    /// the target policy, so that the M-step fits the policy towards a replayed action in
    /// proportion to how much better the critic values it (a deviation from MPO, whose E-step
    /// sees the policy's own samples alone; `false`, the paper's, scores the samples only).
    /// It lets actions the policy would rarely sample, such as an expert's in reloaded data,
    /// pull the policy towards them within the M-step's trust region. A checkpoint keeps it after
    /// the rest of the configuration (see [`crate::checkpoint`]).
    #[serde(skip)]
    pub e_step_taken_action: bool,
}

/// The most tasks, action samples, segments per batch, steps per segment or components.
pub const MAX_COUNT: usize = 1 << 16;

impl LearnerConfig {
    /// The paper's SAC-X + RHPO for `tasks` tasks (the intentions and the main task): 400-200
    /// policy with 3 components, 400-400 critic with a head of 300 per task, target period 500.
    pub fn sacx(tasks: usize) -> Self {
        Self {
            tasks,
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
            replay_capacity: 1_000_000 * tasks,
            min_replay: 2_000,
            reward_range: None,
            e_step_taken_action: false,
        }
    }

    /// The paper's MPO baseline: one task (the shaped reward), one Gaussian, 256-256 networks,
    /// target period 200, replay 2e6.
    pub fn mpo() -> Self {
        Self {
            tasks: 1,
            policy: PolicyNetConfig::mpo(),
            critic: CriticNetConfig::mpo(),
            target_period: 200,
            replay_capacity: 2_000_000,
            ..Self::sacx(1)
        }
    }

    /// The returns the critic's targets are clipped to, `(lowest, highest)`, from the reward range
    /// and the discount; `None` without a reward range.
    pub fn return_bounds(&self) -> Option<(f64, f64)> {
        self.reward_range.map(|[lowest, highest]| (lowest / (1.0 - self.discount), highest / (1.0 - self.discount)))
    }

    /// Refuses a configuration that cannot train on `dims`.
    pub fn validate(&self, dims: Dims) -> Result<(), Error> {
        let positive = [
            ("tasks", self.tasks),
            ("action_samples", self.action_samples),
            ("batch_segments", self.batch_segments),
            ("segment_length", self.segment_length),
            ("replay_capacity", self.replay_capacity),
            ("policy.components", self.policy.components),
            ("observation width", dims.observation),
            ("action width", dims.action),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(Error::Config(format!("{name} must be at least 1")));
        }
        // Far beyond any use, and below what would exhaust memory before the first update.
        let counts = [
            ("tasks", self.tasks),
            ("action_samples", self.action_samples),
            ("batch_segments", self.batch_segments),
            ("segment_length", self.segment_length),
            ("policy.components", self.policy.components),
        ];
        if let Some((name, _)) = counts.iter().find(|(_, v)| *v > MAX_COUNT) {
            return Err(Error::Config(format!("{name} must be at most {MAX_COUNT}")));
        }
        let bounds = [self.epsilon, self.epsilon_mean, self.epsilon_std, self.epsilon_categorical, self.learning_rate];
        if !bounds.iter().all(|b| b.is_finite() && *b > 0.0) || !(0.0..=1.0).contains(&self.discount) {
            return Err(Error::Config("bounds and learning rates must be positive, the discount in [0, 1]".into()));
        }
        if let Some([lowest, highest]) = self.reward_range
            && !(lowest.is_finite() && highest.is_finite() && lowest <= highest && self.discount < 1.0)
        {
            return Err(Error::Config("the reward range must be finite, lowest first, with a discount below 1".into()));
        }
        let initial = [
            self.initial_temperature,
            self.initial_alpha_mean,
            self.initial_alpha_std,
            self.initial_alpha_categorical,
            self.dual_learning_rate,
        ];
        if !initial.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(Error::Config(
                "the starting temperature and multipliers, and the dual learning rate, must be positive".into(),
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

#[cfg(test)]
mod tests {
    use super::*;

    const DIMS: Dims = Dims { observation: 62, action: 5 };

    #[test]
    fn the_defaults_validate_and_a_bad_bound_or_multiplier_is_refused() {
        assert!(LearnerConfig::sacx(7).validate(DIMS).is_ok());
        assert!(LearnerConfig::mpo().validate(DIMS).is_ok());
        let bad = [
            LearnerConfig { epsilon_std: 0.0, ..LearnerConfig::sacx(7) },
            LearnerConfig { epsilon_std: f64::NAN, ..LearnerConfig::sacx(7) },
            LearnerConfig { initial_alpha_std: 0.0, ..LearnerConfig::sacx(7) },
            LearnerConfig { initial_alpha_std: f64::INFINITY, ..LearnerConfig::sacx(7) },
            LearnerConfig { initial_temperature: -1.0, ..LearnerConfig::sacx(7) },
            LearnerConfig { tasks: 0, ..LearnerConfig::sacx(7) },
            LearnerConfig { reward_range: Some([1.0, 0.0]), ..LearnerConfig::sacx(7) },
            LearnerConfig { reward_range: Some([0.0, f64::NAN]), ..LearnerConfig::sacx(7) },
            LearnerConfig { reward_range: Some([0.0, 1.0]), discount: 1.0, ..LearnerConfig::sacx(7) },
        ];
        for config in bad {
            assert!(matches!(config.validate(DIMS), Err(Error::Config(_))), "{config:?}");
        }
    }

    #[test]
    fn the_return_bounds_are_the_reward_range_over_one_minus_the_discount() {
        assert_eq!(LearnerConfig::sacx(7).return_bounds(), None);
        let config = LearnerConfig { reward_range: Some([-1.0, 1.0]), discount: 0.9, ..LearnerConfig::sacx(7) };
        let (lowest, highest) = config.return_bounds().unwrap();
        assert!((lowest + 10.0).abs() < 1e-9 && (highest - 10.0).abs() < 1e-9, "{lowest} {highest}");
    }
}
