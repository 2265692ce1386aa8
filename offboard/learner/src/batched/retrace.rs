//! [`crate::retrace`] for every task and segment at once, on `[tasks, segments, n]` tensors.

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

/// Every task's segments of `n` steps. `rewards`, `q` and `traces` are `[tasks, segments, n]`;
/// `values` is `[tasks, segments, n + 1]`; `discounts` is `[1, segments, n]` (shared by the
/// tasks) or `[tasks, segments, n]`.
#[derive(Debug, Clone)]
pub struct Segments<B: Backend> {
    /// `r_t`.
    pub rewards: Tensor<B, 3>,
    /// `γ (1 − terminal_t)`.
    pub discounts: Tensor<B, 3>,
    /// `Q'(s_t, a_t)`.
    pub q: Tensor<B, 3>,
    /// `E_π Q'(s_t, ·)`, for steps `0..=n`.
    pub values: Tensor<B, 3>,
    /// `c_t = λ min(1, π/μ)` ([`trace_coefficients`]); `c_0` is not used.
    pub traces: Tensor<B, 3>,
}

/// Retrace targets for steps `0..n`: `[tasks, segments, n]`. The last step bootstraps on
/// `values` at `n`, which is the reference [`crate::retrace::retrace`] with `q_n = v_n`.
pub fn retrace<B: Backend>(segments: &Segments<B>) -> Tensor<B, 3> {
    let n = segments.rewards.dims()[2];
    if n == 0 {
        return segments.rewards.clone();
    }
    let at = |x: &Tensor<B, 3>, t: usize| x.clone().narrow(2, t, 1);
    let Segments { rewards: r, discounts: d, q, values: v, traces: c } = segments;
    let mut next = at(r, n - 1) + at(d, n - 1) * at(v, n);
    let mut targets = vec![next.clone()];
    for t in (0..n - 1).rev() {
        let correction = at(c, t + 1) * (next - at(q, t + 1));
        next = at(r, t) + at(d, t) * (at(v, t + 1) + correction);
        targets.push(next.clone());
    }
    targets.reverse();
    Tensor::cat(targets, 2)
}

/// Truncated importance weights `λ min(1, exp(log π − log μ))`, element by element; where the
/// ratio is undefined (both densities zero) the trace is kept, as the reference keeps it.
pub fn trace_coefficients<B: Backend, const D: usize>(
    log_pi: Tensor<B, D>,
    log_mu: Tensor<B, D>,
    lambda: f64,
) -> Tensor<B, D> {
    let log_ratio = log_pi - log_mu;
    let undefined = log_ratio.clone().is_nan();
    log_ratio.clamp_max(0.0).exp().mask_fill(undefined, 1.0).mul_scalar(lambda)
}
