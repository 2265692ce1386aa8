//! Off-policy critic targets: Retrace (Munos et al. 2016).
//!
//! Why Retrace and not n-step expected SARSA: every transition in replay was produced while some
//! intention (or the expert) acted, so for each of the seven tasks the data is off-policy. An
//! n-step return without correction is biased towards the behaviour that acted; Retrace cuts the
//! trace with truncated importance weights `c = λ min(1, π/μ)`, which is unbiased for any
//! behaviour and still propagates sparse rewards over many steps when the policies agree.
//!
//! For a segment of `n` steps, with `q_t = Q'(s_t, a_t)` and `v_t = E_{a∼π} Q'(s_t, a)` from the
//! target critic:
//!
//! ```text
//! Q_ret(t) = r_t + d_t [ v_{t+1} + c_{t+1} (Q_ret(t+1) − q_{t+1}) ],   Q_ret(n) = q_n
//! ```
//!
//! where `d_t` is the discount, 0 at the end of an episode.

/// One task's segment: rewards and discounts for steps `0..n`, and the target critic's values and
/// the trace coefficients for steps `0..=n` (`c[0]` is not used).
#[derive(Debug, Clone, Copy)]
pub struct Segment<'a> {
    /// `r_t`, n entries.
    pub rewards: &'a [f64],
    /// `γ (1 − terminal_t)`, n entries.
    pub discounts: &'a [f64],
    /// `Q'(s_t, a_t)`, n + 1 entries.
    pub q: &'a [f64],
    /// `E_π Q'(s_t, ·)`, n + 1 entries.
    pub v: &'a [f64],
    /// `λ min(1, π(a_t|s_t) / μ(a_t|s_t))`, n + 1 entries.
    pub c: &'a [f64],
}

/// Truncated importance weight from the two log-densities of the action taken.
pub fn trace_coefficient(log_pi: f64, log_mu: f64, lambda: f64) -> f64 {
    let ratio = (log_pi - log_mu).exp();
    if ratio.is_finite() { lambda * ratio.min(1.0) } else { lambda }
}

/// Retrace targets for steps `0..n` of `segment`.
///
/// # Panics
/// If the lengths do not agree (a programming error, not bad data).
pub fn retrace(segment: &Segment) -> Vec<f64> {
    let n = segment.rewards.len();
    assert!(
        segment.discounts.len() == n
            && segment.q.len() == n + 1
            && segment.v.len() == n + 1
            && segment.c.len() == n + 1,
        "retrace: lengths of a segment disagree"
    );
    let mut targets = vec![0.0; n];
    let mut next = segment.q[n];
    for t in (0..n).rev() {
        let correction = segment.c[t + 1] * (next - segment.q[t + 1]);
        targets[t] = segment.rewards[t] + segment.discounts[t] * (segment.v[t + 1] + correction);
        next = targets[t];
    }
    targets
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: [f64; 3] = [1.0, 0.0, 2.0];
    const Q: [f64; 4] = [0.5, 0.4, 0.3, 0.7];
    const V: [f64; 4] = [0.6, 0.2, 0.1, 0.9];

    #[test]
    fn a_cut_trace_is_one_step_expected_sarsa() {
        let d = [0.9; 3];
        let t = retrace(&Segment { rewards: &R, discounts: &d, q: &Q, v: &V, c: &[0.0; 4] });
        for i in 0..3 {
            assert!((t[i] - (R[i] + 0.9 * V[i + 1])).abs() < 1e-12);
        }
    }

    #[test]
    fn a_full_trace_with_q_equal_v_is_the_n_step_return() {
        let d = [0.9; 3];
        let t = retrace(&Segment { rewards: &R, discounts: &d, q: &V, v: &V, c: &[1.0; 4] });
        let n_step = R[0] + 0.9 * R[1] + 0.81 * R[2] + 0.729 * V[3];
        assert!((t[0] - n_step).abs() < 1e-12);
    }

    #[test]
    fn worked_by_hand_with_an_episode_end() {
        // Step 1 ends the episode: its target is its reward, and step 0 bootstraps through it.
        let d = [0.9, 0.0, 0.9];
        let c = [0.0, 0.5, 1.0, 1.0];
        let t = retrace(&Segment { rewards: &R, discounts: &d, q: &Q, v: &V, c: &c });
        let t2 = 2.0 + 0.9 * (0.9 + 1.0 * (0.7 - 0.7));
        let t1 = 0.0;
        let t0 = 1.0 + 0.9 * (0.2 + 0.5 * (t1 - 0.4));
        assert!((t[2] - t2).abs() < 1e-12 && (t[1] - t1).abs() < 1e-12 && (t[0] - t0).abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn trace_coefficients_are_truncated() {
        assert_eq!(trace_coefficient(0.0, 1.0, 1.0), (-1.0f64).exp());
        assert_eq!(trace_coefficient(3.0, 0.0, 0.95), 0.95);
        assert_eq!(trace_coefficient(1000.0, -1000.0, 1.0), 1.0, "overflow is a ratio above 1");
    }
}
