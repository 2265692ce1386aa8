//! The RHPO policy's mixture for a batch of states and every task:
//! [`GaussianMixture::log_prob`](crate::mixture::GaussianMixture::log_prob) and
//! [`GaussianMixture::sample_with`](crate::mixture::GaussianMixture::sample_with) as tensor
//! operations.

use burn::tensor::backend::Backend;
use burn::tensor::{Int, Tensor, TensorData, activation};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::nets::PolicyOutput;

const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// `log Σ_k exp(x_k)` over dimension `dim`, removed.
pub(crate) fn log_sum_exp<B: Backend, const D: usize, const D2: usize>(x: Tensor<B, D>, dim: usize) -> Tensor<B, D2> {
    let max = x.clone().max_dim(dim).detach();
    (x - max.clone()).exp().sum_dim(dim).log().add(max).squeeze_dim(dim)
}

/// Log-density of `[N, rows, A]` actions under the mixture with `[rows, K]` log-weights and
/// `[rows, K, A]` means and standard deviations: `[N, rows]`.
pub fn log_prob<B: Backend>(
    actions: Tensor<B, 3>,
    log_weights: Tensor<B, 2>,
    means: Tensor<B, 3>,
    stds: Tensor<B, 3>,
) -> Tensor<B, 2> {
    let [n, rows, dims] = actions.dims();
    let k = means.dims()[1];
    // One component at a time, on `[N, rows · A]` against a `[1, rows · A]` row: the backend's
    // fast broadcast (a 4-D broadcast over components took a quarter of an update).
    let flat = actions.reshape([n, rows * dims]);
    let components: Vec<Tensor<B, 3>> = (0..k)
        .map(|c| {
            let mean = means.clone().narrow(1, c, 1).reshape([1, rows * dims]);
            let std = stds.clone().narrow(1, c, 1).reshape([1, rows * dims]);
            let z = (flat.clone() - mean) / std.clone();
            let log_density = (z.clone() * z).mul_scalar(-0.5) - std.log();
            log_density.reshape([n, rows, dims]).sum_dim(2).sub_scalar(LOG_SQRT_2PI * dims as f64)
        })
        .collect();
    log_sum_exp(Tensor::cat(components, 2) + log_weights.unsqueeze_dim::<3>(0), 2)
}

/// Log-density of one `[rows, A]` action per state under every task's mixture: `[tasks, rows]`.
pub fn log_prob_per_task<B: Backend>(policy: &PolicyOutput<B>, actions: Tensor<B, 2>) -> Tensor<B, 2> {
    let [rows, tasks, k] = policy.logits.dims();
    let log_weights = activation::log_softmax(policy.logits.clone(), 2);
    let per_task = (0..tasks).map(|task| {
        let log_w = log_weights.clone().narrow(1, task, 1).reshape([rows, k]);
        log_prob(actions.clone().unsqueeze_dim(0), log_w, policy.means.clone(), policy.stds.clone())
    });
    Tensor::cat(per_task.collect(), 0)
}

/// The random numbers behind a batch of samples, drawn on the host from the caller's generator
/// so that a seed fixes them whatever the backend: per sample, one uniform that picks the
/// component and one standard normal per action dimension.
#[derive(Debug, Clone)]
pub struct Noise<B: Backend> {
    /// `[tasks, N, rows]` uniforms in [0, 1).
    pub uniform: Tensor<B, 3>,
    /// `[tasks, N, rows, A]` standard normals.
    pub normal: Tensor<B, 4>,
}

impl<B: Backend> Noise<B> {
    /// Noise for `n` samples per row and task, shaped `[tasks, n, rows, action]`.
    pub fn draw(rng: &mut impl Rng, [tasks, n, rows, action]: [usize; 4], device: &B::Device) -> Self {
        let samples = tasks * n * rows;
        let uniform: Vec<f32> = (0..samples).map(|_| rng.random()).collect();
        let normal: Vec<f32> = (0..samples * action).map(|_| rng.sample(StandardNormal)).collect();
        Self {
            uniform: Tensor::from_data(TensorData::new(uniform, [tasks, n, rows]), device),
            normal: Tensor::from_data(TensorData::new(normal, [tasks, n, rows, action]), device),
        }
    }
}

/// `[tasks, N, rows, A]` samples of every task's mixture at every row of `policy`: the
/// component whose cumulative weight first exceeds the uniform, then its mean plus its
/// standard deviation times the normals.
pub fn sample<B: Backend>(policy: &PolicyOutput<B>, noise: &Noise<B>) -> Tensor<B, 4> {
    let [rows, tasks, k] = policy.logits.dims();
    let [_, n, _, action] = noise.normal.dims();
    let device = policy.logits.device();
    let shape = [tasks, n, rows, k];
    let cdf = activation::softmax(policy.logits.clone(), 2).cumsum(2).swap_dims(0, 1).unsqueeze_dim::<4>(1);
    let below = cdf.expand(shape).lower_equal(noise.uniform.clone().unsqueeze_dim::<4>(3).expand(shape));
    // Components whose cumulative weight is at most u: the index of the first above it (the
    // last component where rounding leaves the total just under u).
    let component = below.int().sum_dim(3).clamp_max(k as i64 - 1);
    let row_start = Tensor::<B, 1, Int>::arange(0..rows as i64, &device).mul_scalar(k as i64);
    let index =
        (component + row_start.reshape([1, 1, rows, 1]).expand([tasks, n, rows, 1])).reshape([tasks * n * rows]);
    let pick = |x: &Tensor<B, 3>| x.clone().reshape([rows * k, action]).select(0, index.clone());
    let normal = noise.normal.clone().reshape([tasks * n * rows, action]);
    (pick(&policy.means) + pick(&policy.stds) * normal).reshape([tasks, n, rows, action])
}
