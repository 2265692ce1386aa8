//! MPO's E-step (Abdolmaleki et al. 2018, as Acme implements it): for each of B states, N
//! actions sampled from the target policy and scored by the target critic are weighted by
//! `softmax_j(Q_bj / η)`; the temperature `η` minimises the dual
//!
//! ```text
//! g(η) = η ε + η · mean_b [ log mean_j exp(Q_bj / η) ]
//! ```
//!
//! whose derivative is `g'(η) = ε − mean_b KL(w_b ‖ uniform)`: at the optimum the weights are
//! exactly ε (nats) away from the samples' own distribution. The policy is then fitted to the
//! weighted samples in the M-step.

use crate::dual::Dual;

/// The E-step's result for one batch.
#[derive(Debug, Clone, PartialEq)]
pub struct EStep {
    /// Weights, row-major `[B][N]`; each row sums to 1.
    pub weights: Vec<f64>,
    /// `g(η)` at the temperature used.
    pub dual: f64,
    /// `g'(η)`.
    pub dual_gradient: f64,
    /// Mean KL of the weights from uniform, nats.
    pub kl: f64,
}

/// Weights and the temperature dual for `q` (row-major `[B][n]`) at temperature `eta`.
pub fn e_step(q: &[f64], n: usize, eta: f64, epsilon: f64) -> EStep {
    assert!(n > 0 && q.len().is_multiple_of(n), "q must hold whole rows of {n} samples");
    let rows = q.len() / n;
    let mut weights = vec![0.0; q.len()];
    let (mut lse_sum, mut kl_sum, mut weighted_q_sum) = (0.0, 0.0, 0.0);
    let log_n = (n as f64).ln();
    for (row, w) in q.chunks(n).zip(weights.chunks_mut(n)) {
        let max = row.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x / eta));
        let sum: f64 = row.iter().map(|&x| (x / eta - max).exp()).sum();
        let lse = max + sum.ln();
        let mut weighted_q = 0.0;
        for (wi, &x) in w.iter_mut().zip(row) {
            *wi = (x / eta - lse).exp();
            weighted_q += *wi * x;
        }
        lse_sum += lse - log_n;
        weighted_q_sum += weighted_q;
        kl_sum += weighted_q / eta - lse + log_n;
    }
    let b = rows as f64;
    EStep {
        weights,
        dual: eta * epsilon + eta * lse_sum / b,
        dual_gradient: epsilon + lse_sum / b - weighted_q_sum / (eta * b),
        kl: kl_sum / b,
    }
}

/// The E-step at the temperature `temperature` holds, followed by one step of its dual.
pub fn e_step_and_update(q: &[f64], n: usize, temperature: &mut Dual) -> EStep {
    let step = e_step(q, n, temperature.value(), temperature.epsilon);
    temperature.step_with_gradient(step.dual_gradient);
    step
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_the_softmax_of_q_over_eta() {
        // One state, Q = [0, 1] at η = 0.5: w = [1, e²] / (1 + e²).
        let s = e_step(&[0.0, 1.0], 2, 0.5, 0.1);
        let e2 = 2f64.exp();
        assert!((s.weights[0] - 1.0 / (1.0 + e2)).abs() < 1e-12);
        assert!((s.weights[1] - e2 / (1.0 + e2)).abs() < 1e-12);
        // Two rows: each sums to 1 on its own.
        let s = e_step(&[0.0, 1.0, 5.0, 5.0], 2, 0.5, 0.1);
        assert!((s.weights[0] + s.weights[1] - 1.0).abs() < 1e-12);
        assert!((s.weights[2] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn the_dual_gradient_is_epsilon_minus_the_kl_and_matches_finite_differences() {
        let q = [0.3, -1.2, 2.0, 0.7, 0.1, 0.0, -0.4, 1.5];
        for eta in [0.1, 0.5, 2.0] {
            let s = e_step(&q, 4, eta, 0.1);
            assert!((s.dual_gradient - (0.1 - s.kl)).abs() < 1e-12);
            let h = 1e-6;
            let numeric = (e_step(&q, 4, eta + h, 0.1).dual - e_step(&q, 4, eta - h, 0.1).dual) / (2.0 * h);
            assert!((numeric - s.dual_gradient).abs() < 1e-6, "{numeric} vs {}", s.dual_gradient);
        }
    }

    #[test]
    fn the_optimal_temperature_puts_the_weights_epsilon_from_uniform() {
        // Q = [0, 1]: KL(w‖u) = ε has a closed form through w₁ = σ(1/η): solve it by bisection
        // on g'(η) = 0 and compare with minimising the dual by its own Adam steps.
        let (q, epsilon) = ([0.0, 1.0], 0.1);
        let (mut lo, mut hi) = (1e-3f64, 1e3f64);
        for _ in 0..200 {
            let mid = (lo * hi).sqrt();
            if e_step(&q, 2, mid, epsilon).dual_gradient < 0.0 { lo = mid } else { hi = mid }
        }
        let eta_star = lo;
        let w1: f64 = 1.0 / (1.0 + (-1.0 / eta_star).exp());
        let kl = w1 * (2.0 * w1).ln() + (1.0 - w1) * (2.0 * (1.0 - w1)).ln();
        assert!((kl - epsilon).abs() < 1e-9, "KL at the optimum {kl}");
        let mut temperature = Dual::new(10.0, epsilon, 0.05);
        for _ in 0..5000 {
            e_step_and_update(&q, 2, &mut temperature);
        }
        assert!((temperature.value() - eta_star).abs() / eta_star < 0.01, "{} vs {eta_star}", temperature.value());
    }

    #[test]
    fn a_violated_bound_raises_the_temperature() {
        // A tiny η makes the weights one-hot (KL = log N ≫ ε): the step must raise η.
        let mut temperature = Dual::new(0.01, 0.1, 0.01);
        let s = e_step_and_update(&[0.0, 1.0, 2.0, 3.0], 4, &mut temperature);
        assert!(s.kl > 0.1);
        assert!(temperature.value() > 0.01);
        // A huge η makes them uniform (KL ≈ 0 < ε): it falls.
        let mut temperature = Dual::new(100.0, 0.1, 0.01);
        let s = e_step_and_update(&[0.0, 1.0, 2.0, 3.0], 4, &mut temperature);
        assert!(s.kl < 0.1);
        assert!(temperature.value() < 100.0);
    }
}
