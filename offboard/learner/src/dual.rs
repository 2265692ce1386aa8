//! Dual variables of constrained updates: a positive multiplier `η = softplus(θ) + 1e-8`,
//! moved by Adam on `θ` so that a measured quantity (a KL divergence) meets its bound `ε`.
//!
//! Every dual in MPO has the loss `η (ε − c)` in the multiplier, with `c` the measured
//! constraint (held fixed), or a loss whose derivative in `η` is `ε − c` (the temperature's
//! dual, see [`crate::estep`]). Gradient descent therefore raises `η` while the
//! constraint is violated (`c > ε`) and lowers it while there is slack.

use serde::{Deserialize, Serialize};

/// Smallest value a multiplier takes, so it never divides by zero.
const FLOOR: f64 = 1e-8;

/// A softplus-parameterised multiplier with its Adam state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dual {
    /// The bound the measured quantity should meet.
    pub epsilon: f64,
    /// Adam's learning rate.
    pub learning_rate: f64,
    raw: f64,
    m: f64,
    v: f64,
    steps: i32,
}

fn softplus(x: f64) -> f64 {
    if x > 30.0 { x } else { x.exp().ln_1p() }
}

fn inverse_softplus(y: f64) -> f64 {
    if y > 30.0 { y } else { y.exp_m1().ln() }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

impl Dual {
    /// A multiplier starting at `initial` (> 0), for the bound `epsilon`.
    pub fn new(initial: f64, epsilon: f64, learning_rate: f64) -> Self {
        Self { epsilon, learning_rate, raw: inverse_softplus(initial.max(FLOOR)), m: 0.0, v: 0.0, steps: 0 }
    }

    /// The multiplier's value.
    pub fn value(&self) -> f64 {
        softplus(self.raw) + FLOOR
    }

    /// One Adam step on the dual loss, given `d loss / d η` (for a multiplier: `ε − measured`).
    pub fn step_with_gradient(&mut self, d_eta: f64) {
        if !d_eta.is_finite() {
            return;
        }
        let g = d_eta * sigmoid(self.raw);
        self.steps += 1;
        self.m = 0.9 * self.m + 0.1 * g;
        self.v = 0.999 * self.v + 0.001 * g * g;
        let m_hat = self.m / (1.0 - 0.9f64.powi(self.steps));
        let v_hat = self.v / (1.0 - 0.999f64.powi(self.steps));
        self.raw -= self.learning_rate * m_hat / (v_hat.sqrt() + 1e-8);
    }

    /// One step for a Lagrange multiplier whose constraint measured `measured` (≤ ε wanted).
    pub fn step(&mut self, measured: f64) {
        self.step_with_gradient(self.epsilon - measured);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_where_asked_and_moves_with_the_violation() {
        let mut d = Dual::new(1.0, 0.1, 0.01);
        assert!((d.value() - 1.0).abs() < 1e-6);
        d.step(0.5); // violated: the multiplier grows
        assert!(d.value() > 1.0);
        let mut d = Dual::new(1.0, 0.1, 0.01);
        d.step(0.0); // slack: it shrinks
        assert!(d.value() < 1.0);
        let before = d.value();
        d.step(f64::NAN);
        assert_eq!(d.value(), before, "a non-finite measurement is ignored");
    }

    #[test]
    fn stays_positive() {
        let mut d = Dual::new(1e-3, 0.1, 1.0);
        for _ in 0..1000 {
            d.step(0.0);
        }
        assert!(d.value() > 0.0);
    }
}
