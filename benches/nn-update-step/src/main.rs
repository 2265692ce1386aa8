//! One MPO update step of the paper's networks in burn, the same step as `update_step.py` does in
//! PyTorch: critic TD loss with targets from 20 target-policy samples, the E-step weights, the
//! M-step loss with decoupled mean and covariance terms and their KL penalties, both backward
//! passes and both Adam steps, at batch 512. Prints the median of 30 timed steps, and the
//! median time of the two phases before the policy update.

use burn::backend::Autodiff;
use burn::module::{AutodiffModule, Module};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::tensor::backend::Backend;
use burn::tensor::{Distribution, Tensor, activation};

#[cfg(not(any(feature = "tch", feature = "flex")))]
type Inner = burn::backend::NdArray<f32>;
#[cfg(feature = "flex")]
type Inner = burn::backend::Flex;
#[cfg(feature = "tch")]
type Inner = burn::backend::LibTorch<f32>;
type Train = Autodiff<Inner>;
const OBS: usize = 168;
const ACT: usize = 5;
const HIDDEN: usize = 256;
const BATCH: usize = 512;
const SAMPLES: usize = 20;

#[derive(Module, Debug)]
struct Torso<B: Backend> {
    l1: Linear<B>,
    ln: LayerNorm<B>,
    l2: Linear<B>,
}
impl<B: Backend> Torso<B> {
    fn new(inputs: usize, d: &B::Device) -> Self {
        Self {
            l1: LinearConfig::new(inputs, HIDDEN).init(d),
            ln: LayerNormConfig::new(HIDDEN).init(d),
            l2: LinearConfig::new(HIDDEN, HIDDEN).init(d),
        }
    }
    fn forward<const D: usize>(&self, x: Tensor<B, D>) -> Tensor<B, D> {
        elu(self.l2.forward(tanh(self.ln.forward(self.l1.forward(x)))))
    }
}
/// ELU through `exp` instead of `expm1`: libm's scalar `expm1f` was 27 % of the step.
fn elu<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    x.clone().clamp_min(0.0) + x.clamp_max(0.0).exp().sub_scalar(1.0)
}
/// tanh as `2 σ(2x) − 1`: libm's scalar `tanhf` was 11 % of the step.
fn tanh<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    activation::sigmoid(x.mul_scalar(2.0)).mul_scalar(2.0).sub_scalar(1.0)
}
#[derive(Module, Debug)]
struct Policy<B: Backend> {
    torso: Torso<B>,
    mean: Linear<B>,
    std: Linear<B>,
}
impl<B: Backend> Policy<B> {
    fn new(d: &B::Device) -> Self {
        Self {
            torso: Torso::new(OBS, d),
            mean: LinearConfig::new(HIDDEN, ACT).init(d),
            std: LinearConfig::new(HIDDEN, ACT).init(d),
        }
    }
    fn forward(&self, s: Tensor<B, 2>) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let h = self.torso.forward(s);
        (self.mean.forward(h.clone()), activation::softplus(self.std.forward(h), 1.0).add_scalar(1e-3))
    }
}
#[derive(Module, Debug)]
struct Critic<B: Backend> {
    torso: Torso<B>,
    out: Linear<B>,
}
impl<B: Backend> Critic<B> {
    fn new(d: &B::Device) -> Self {
        Self { torso: Torso::new(OBS + ACT, d), out: LinearConfig::new(HIDDEN, 1).init(d) }
    }
    fn forward<const D: usize>(&self, s: Tensor<B, D>, a: Tensor<B, D>) -> Tensor<B, D> {
        self.out.forward(self.torso.forward(Tensor::cat(vec![s, a], D - 1)))
    }
}
fn log_prob<B: Backend>(x: Tensor<B, 3>, mean: Tensor<B, 3>, std: Tensor<B, 3>) -> Tensor<B, 2> {
    let z = (x - mean) / std.clone();
    (z.powf_scalar(2.0).mul_scalar(-0.5) - std.log()).sub_scalar(0.918_938_5).sum_dim(2).squeeze::<2>()
}

fn main() {
    let backend = if cfg!(feature = "flex") {
        "flex (gemm)"
    } else if cfg!(feature = "tch") {
        "tch (libtorch)"
    } else if cfg!(feature = "openblas") {
        "ndarray + OpenBLAS"
    } else {
        "ndarray (matrixmultiply)"
    };
    let d = Default::default();
    let mut policy: Policy<Train> = Policy::new(&d);
    let mut critic: Critic<Train> = Critic::new(&d);
    let target_policy = policy.valid();
    let target_critic = critic.valid();
    let mut p_opt = AdamConfig::new().init();
    let mut c_opt = AdamConfig::new().init();
    let s = Tensor::<Train, 2>::random([BATCH, OBS], Distribution::Normal(0.0, 1.0), &d);
    let a = Tensor::<Train, 2>::random([BATCH, ACT], Distribution::Normal(0.0, 1.0), &d);
    let r = Tensor::<Train, 1>::random([BATCH], Distribution::Normal(0.0, 1.0), &d);
    let s2 = Tensor::<Train, 2>::random([BATCH, OBS], Distribution::Normal(0.0, 1.0), &d);
    let mut times = Vec::new();
    let mut phases = Vec::new();
    for i in 0..35 {
        let t0 = std::time::Instant::now();
        // Targets and the E-step, without gradients (inner backend).
        let (s_in, s2_in, r_in) = (s.clone().inner(), s2.clone().inner(), r.clone().inner());
        let (m2, sd2) = target_policy.forward(s2_in.clone());
        let noise: Tensor<_, 3> = Tensor::random([SAMPLES, BATCH, ACT], Distribution::Normal(0.0, 1.0), &d);
        let a2 = m2.unsqueeze_dim(0) + sd2.unsqueeze_dim(0) * noise;
        let q2 = target_critic
            .forward(
                s2_in.unsqueeze_dim::<3>(0).repeat_dim(0, SAMPLES).reshape([SAMPLES * BATCH, OBS]),
                a2.reshape([SAMPLES * BATCH, ACT]),
            )
            .reshape([SAMPLES, BATCH])
            .mean_dim(0)
            .reshape([BATCH]);
        let y = r_in + q2.mul_scalar(0.99);
        let (mt, sdt) = target_policy.forward(s_in.clone());
        let noise: Tensor<_, 3> = Tensor::random([SAMPLES, BATCH, ACT], Distribution::Normal(0.0, 1.0), &d);
        let samples = mt.clone().unsqueeze_dim(0) + sdt.clone().unsqueeze_dim(0) * noise;
        let qs = target_critic
            .forward(
                s_in.unsqueeze_dim::<3>(0).repeat_dim(0, SAMPLES).reshape([SAMPLES * BATCH, OBS]),
                samples.clone().reshape([SAMPLES * BATCH, ACT]),
            )
            .reshape([SAMPLES, BATCH]);
        let w = activation::softmax(qs, 0);
        let _ = w.clone().into_data();
        let t_targets = t0.elapsed();
        // Critic.
        let q = critic.forward(s.clone(), a.clone()).reshape([BATCH]);
        let c_loss = (q - Tensor::from_inner(y)).powf_scalar(2.0).mean();
        let grads = GradientsParams::from_grads(c_loss.backward(), &critic);
        critic = c_opt.step(3e-4, critic, grads);
        let t_critic = t0.elapsed();
        // Policy.
        let (m, sd) = policy.forward(s.clone());
        let (mt, sdt, samples, w) = (
            Tensor::<Train, 2>::from_inner(mt),
            Tensor::<Train, 2>::from_inner(sdt),
            Tensor::<Train, 3>::from_inner(samples),
            Tensor::<Train, 2>::from_inner(w),
        );
        let lp_mean = log_prob(samples.clone(), m.clone().unsqueeze_dim(0), sdt.clone().unsqueeze_dim(0));
        let lp_std = log_prob(samples, mt.clone().unsqueeze_dim(0), sd.clone().unsqueeze_dim(0));
        let kl_mu = ((m - mt) / sdt.clone()).powf_scalar(2.0).mul_scalar(0.5).sum_dim(1).mean();
        let ratio = sd / sdt;
        let kl_sigma = (ratio.clone().powf_scalar(2.0).sub_scalar(1.0) - ratio.log().mul_scalar(2.0))
            .mul_scalar(0.5)
            .sum_dim(1)
            .mean();
        let p_loss = (w * (lp_mean + lp_std)).sum_dim(0).mean().neg() + kl_mu + kl_sigma;
        let grads = GradientsParams::from_grads(p_loss.backward(), &policy);
        policy = p_opt.step(3e-4, policy, grads);
        if i >= 5 {
            phases.push((t_targets.as_secs_f64(), (t_critic - t_targets).as_secs_f64()));
        }
        if i >= 5 {
            times.push(t0.elapsed().as_secs_f64());
        }
    }
    phases.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (targets, critic_update) = phases[phases.len() / 2];
    println!(
        "  of which: targets and E-step (no gradients) {:.2} ms, critic update {:.2} ms",
        targets * 1e3,
        critic_update * 1e3
    );
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "burn 0.21 {backend}: median {:.2} ms per update step, {:.0} transitions/s",
        median * 1e3,
        BATCH as f64 / median
    );
}
