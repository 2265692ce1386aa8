//! MPO's M-step for the RHPO policy: weighted maximum likelihood of the E-step's samples with
//! decoupled KL constraints (Abdolmaleki et al. 2018; Wulfmeier et al. 2020).
//!
//! Each term of the likelihood lets one part of the distribution move and holds the others at the
//! target network's values:
//!
//! ```text
//! L = Σ_t mean_s Σ_j w_tj [ log π(a_tj | α_t, μ', Σ') + log π(a_tj | α'_t, μ, Σ') + log π(a_tj | α'_t, μ', Σ) ]
//! ```
//!
//! (primes are the target's), so the categorical, the components' means and their covariances
//! each have their own KL to the target and their own bound:
//!
//! - `KL_α,t  = mean_s KL(α'_t ‖ α_t)` per task, bound ε_α;
//! - `KL_μ,d  = mean_s mean_k ½ (μ_kd − μ'_kd)² / σ'_kd²` per action dimension, bound ε_μ;
//! - `KL_Σ,d  = mean_s mean_k ½ (σ_kd²/σ'_kd² − 1 − ln σ_kd²/σ'_kd²)` per dimension, bound ε_Σ.
//!
//! The components are shared across tasks, so their constraints are too. The loss to minimise is
//! `−L + Σ α_α,t KL_α,t + Σ_d (α_μ,d KL_μ,d + α_Σ,d KL_Σ,d)` with the multipliers held fixed; the
//! multipliers then move on the measured KLs ([`crate::dual`]).

use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, activation};

use crate::batched::mixture::log_prob;
use crate::batched::{constant, to_f64};
use crate::nets::PolicyOutput;

/// One task's E-step result, as tensors on the training backend.
#[derive(Debug, Clone)]
pub struct WeightedSamples<B: Backend> {
    /// `[N, rows, A]` actions sampled from the target policy for this task.
    pub actions: Tensor<B, 3>,
    /// `[N, rows]` E-step weights; each column sums to 1.
    pub weights: Tensor<B, 2>,
}

/// The multipliers of the M-step's constraints, held fixed during one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Multipliers {
    /// One per task, on the categorical's KL.
    pub categorical: Vec<f64>,
    /// One per action dimension, on the means' KL.
    pub mean: Vec<f64>,
    /// One per action dimension, on the standard deviations' KL.
    pub std: Vec<f64>,
}

/// The M-step's loss and the KLs it measured (between the online and the target policy).
#[derive(Debug, Clone)]
pub struct MStep<B: Backend> {
    /// The loss to minimise.
    pub loss: Tensor<B, 1>,
    /// The weighted log-likelihood part, without the KL penalties (for reporting).
    pub log_likelihood: f64,
    /// `KL_α,t` per task.
    pub kl_categorical: Vec<f64>,
    /// `KL_μ,d` per action dimension.
    pub kl_mean: Vec<f64>,
    /// `KL_Σ,d` per action dimension.
    pub kl_std: Vec<f64>,
}

/// The decoupled KLs of `online` from `target` at the same states, as tensors:
/// `[tasks]`, `[A]`, `[A]`.
pub fn decoupled_kls<B: Backend>(online: &PolicyOutput<B>, target: &PolicyOutput<B>) -> [Tensor<B, 1>; 3] {
    let [_, tasks, _] = online.logits.dims();
    let dims = online.means.dims()[2];
    let online_log_w = activation::log_softmax(online.logits.clone(), 2);
    let target_log_w = activation::log_softmax(target.logits.clone(), 2);
    let categorical =
        (target_log_w.clone().exp() * (target_log_w - online_log_w)).sum_dim(2).mean_dim(0).reshape([tasks]);
    let dz = (online.means.clone() - target.means.clone()) / target.stds.clone();
    let mean = (dz.clone() * dz).mul_scalar(0.5).mean_dim(0).mean_dim(1).reshape([dims]);
    let ratio = online.stds.clone() / target.stds.clone();
    let std = ((ratio.clone() * ratio.clone()).sub_scalar(1.0) - ratio.log().mul_scalar(2.0))
        .mul_scalar(0.5)
        .mean_dim(0)
        .mean_dim(1)
        .reshape([dims]);
    [categorical, mean, std]
}

/// The decoupled KLs as numbers: categorical per task, mean and std per action dimension.
pub fn measured_kls<B: Backend>(online: &PolicyOutput<B>, target: &PolicyOutput<B>) -> [Vec<f64>; 3] {
    decoupled_kls(online, target).map(to_f64)
}

/// The decoupled M-step loss of `online` against `target` (the target's outputs at the same
/// states, held constant) for each task's weighted samples.
pub fn m_step<B: Backend>(
    online: &PolicyOutput<B>,
    target: &PolicyOutput<B>,
    samples: &[WeightedSamples<B>],
    multipliers: &Multipliers,
) -> MStep<B> {
    let device = online.means.device();
    let [rows, tasks, k] = online.logits.dims();
    let online_log_w = activation::log_softmax(online.logits.clone(), 2);
    let target_log_w = activation::log_softmax(target.logits.clone(), 2);
    let mut likelihood = Tensor::<B, 1>::zeros([1], &device);
    for (task, s) in samples.iter().enumerate().take(tasks) {
        let task_w = |w: &Tensor<B, 3>| w.clone().narrow(1, task, 1).reshape([rows, k]);
        let (log_w, log_w_target) = (task_w(&online_log_w), task_w(&target_log_w));
        let mut lp = log_prob(s.actions.clone(), log_w_target.clone(), online.means.clone(), target.stds.clone())
            + log_prob(s.actions.clone(), log_w_target, target.means.clone(), online.stds.clone());
        if k > 1 {
            lp = lp + log_prob(s.actions.clone(), log_w, target.means.clone(), target.stds.clone());
        }
        likelihood = likelihood + (s.weights.clone() * lp).sum_dim(0).mean().reshape([1]);
    }
    let [kl_categorical, kl_mean, kl_std] = decoupled_kls(online, target);
    let penalty = (kl_categorical.clone() * constant(&multipliers.categorical, [tasks], &device)).sum()
        + (kl_mean.clone() * constant(&multipliers.mean, [multipliers.mean.len()], &device)).sum()
        + (kl_std.clone() * constant(&multipliers.std, [multipliers.std.len()], &device)).sum();
    let log_likelihood = to_f64(likelihood.clone()).first().copied().unwrap_or(f64::NAN);
    MStep {
        loss: penalty - likelihood,
        log_likelihood,
        kl_categorical: to_f64(kl_categorical),
        kl_mean: to_f64(kl_mean),
        kl_std: to_f64(kl_std),
    }
}
