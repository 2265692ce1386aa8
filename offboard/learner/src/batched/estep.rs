//! [`crate::estep`] for every task at once: `[tasks, N, rows]` values of the target critic at
//! the sampled actions, one temperature per task.

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

use super::{constant, to_f64};
use crate::dual::Dual;

/// The E-step's result for every task.
#[derive(Debug, Clone)]
pub struct EStep<B: Backend> {
    /// `[tasks, N, rows]` weights; each task's column over the N samples sums to 1.
    pub weights: Tensor<B, 3>,
    /// `g(η)` per task at the temperature used.
    pub dual: Vec<f64>,
    /// `g'(η) = ε − KL` per task.
    pub dual_gradient: Vec<f64>,
    /// Mean KL of the weights from uniform, per task, nats.
    pub kl: Vec<f64>,
}

/// Weights and the temperature duals for `q` (`[tasks, N, rows]`) at the temperatures `eta`,
/// with the bounds `epsilon` (one of each per task).
///
/// The KL is summed per row as `Σ_j w_j (log w_j + log N)` rather than through `Σ_j w_j Q_j / η`
/// as the reference does: the two agree exactly, and the first keeps `f32` from cancelling two
/// large numbers when η is small.
///
/// # Panics
/// If `eta` or `epsilon` does not hold one value per task (a caller's mistake).
pub fn e_step<B: Backend>(q: Tensor<B, 3>, eta: &[f64], epsilon: &[f64]) -> EStep<B> {
    let [tasks, n, _] = q.dims();
    assert!(eta.len() == tasks && epsilon.len() == tasks, "e_step: one temperature and bound per task");
    let log_n = (n as f64).ln();
    let x = q.clone() / constant::<B, 3>(eta, [tasks, 1, 1], &q.device());
    let max = x.clone().max_dim(1);
    let lse = (x.clone() - max.clone()).exp().sum_dim(1).log() + max;
    let log_w = x - lse.clone();
    let weights = log_w.clone().exp();
    let kl = to_f64((weights.clone() * log_w).sum_dim(1).mean_dim(2).add_scalar(log_n));
    let lse_mean = to_f64(lse.mean_dim(2).sub_scalar(log_n));
    let per_task = |f: &dyn Fn(usize) -> f64| (0..tasks).map(f).collect::<Vec<f64>>();
    EStep {
        weights,
        dual: per_task(&|t| eta[t] * epsilon[t] + eta[t] * lse_mean[t]),
        dual_gradient: per_task(&|t| epsilon[t] - kl[t]),
        kl,
    }
}

/// The E-step at the temperatures the duals hold, then one step of each dual.
///
/// # Panics
/// If there is not one dual per task.
pub fn e_step_and_update<B: Backend>(q: Tensor<B, 3>, temperatures: &mut [Dual]) -> EStep<B> {
    let eta: Vec<f64> = temperatures.iter().map(Dual::value).collect();
    let epsilon: Vec<f64> = temperatures.iter().map(|t| t.epsilon).collect();
    let step = e_step(q, &eta, &epsilon);
    for (temperature, &gradient) in temperatures.iter_mut().zip(&step.dual_gradient) {
        temperature.step_with_gradient(gradient);
    }
    step
}
