//! The RHPO policy's action distribution, for acting: a mixture of K diagonal Gaussians over the
//! D action dimensions, with task-specific mixture weights (the categorical head) and shared
//! components. Acting samples from it; evaluation uses its mean.

use rand::Rng;
use rand_distr::StandardNormal;

/// Weights, means and standard deviations of a mixture of diagonal Gaussians.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianMixture {
    /// Component probabilities, summing to 1.
    weights: Vec<f64>,
    /// `[K][D]` means.
    means: Vec<Vec<f64>>,
    /// `[K][D]` standard deviations, all > 0.
    stds: Vec<Vec<f64>>,
}

/// Why a mixture cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MixtureError {
    /// Shapes disagree, or there are no components.
    #[error("a mixture needs K ≥ 1 logits and K means and K standard deviations of one length")]
    Shape,
    /// A value is not finite, or a standard deviation is not positive.
    #[error("non-finite logits or means, or a standard deviation that is not positive")]
    Value,
}

const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

impl GaussianMixture {
    /// A mixture from the categorical's logits and the components' means and standard deviations.
    pub fn new(logits: &[f64], means: Vec<Vec<f64>>, stds: Vec<Vec<f64>>) -> Result<Self, MixtureError> {
        let k = logits.len();
        let d = means.first().map_or(0, Vec::len);
        if k == 0 || means.len() != k || stds.len() != k || means.iter().chain(&stds).any(|v| v.len() != d) {
            return Err(MixtureError::Shape);
        }
        let finite = logits.iter().chain(means.iter().flatten()).all(|x| x.is_finite());
        if !finite || !stds.iter().flatten().all(|s| s.is_finite() && *s > 0.0) {
            return Err(MixtureError::Value);
        }
        let max = logits.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x));
        let exp: Vec<f64> = logits.iter().map(|&l| (l - max).exp()).collect();
        let total: f64 = exp.iter().sum();
        Ok(Self { weights: exp.iter().map(|e| e / total).collect(), means, stds })
    }

    /// Action dimensions.
    pub fn dims(&self) -> usize {
        self.means[0].len()
    }

    /// The components' probabilities.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// log p(x) (x has [`Self::dims`] entries).
    pub fn log_prob(&self, x: &[f64]) -> f64 {
        let per_component: Vec<f64> = (0..self.weights.len())
            .map(|k| {
                let log_gauss: f64 = x
                    .iter()
                    .zip(&self.means[k])
                    .zip(&self.stds[k])
                    .map(|((x, m), s)| -0.5 * ((x - m) / s).powi(2) - s.ln() - LOG_SQRT_2PI)
                    .sum();
                self.weights[k].ln() + log_gauss
            })
            .collect();
        let max = per_component.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x));
        max + per_component.iter().map(|c| (c - max).exp()).sum::<f64>().ln()
    }

    /// One sample: a component by its weight, then that Gaussian.
    pub fn sample(&self, rng: &mut impl Rng) -> Vec<f64> {
        let u: f64 = rng.random();
        let z: Vec<f64> = (0..self.dims()).map(|_| rng.sample(StandardNormal)).collect();
        self.sample_with(u, &z)
    }

    /// The sample that the uniform `u` in [0, 1) and the standard normals `z` (one per
    /// dimension) make: the first component whose cumulative weight exceeds `u` (the last one
    /// if rounding leaves the total at or under `u`), then its mean plus its standard
    /// deviations times `z`.
    pub fn sample_with(&self, u: f64, z: &[f64]) -> Vec<f64> {
        let mut k = self.weights.len() - 1;
        let mut acc = 0.0;
        for (i, w) in self.weights.iter().enumerate() {
            acc += w;
            if u < acc {
                k = i;
                break;
            }
        }
        self.means[k].iter().zip(&self.stds[k]).zip(z).map(|((m, s), z)| m + s * z).collect()
    }

    /// The mixture's mean, what evaluation runs.
    pub fn mean(&self) -> Vec<f64> {
        (0..self.dims()).map(|d| self.weights.iter().zip(&self.means).map(|(w, m)| w * m[d]).sum()).collect()
    }

    /// The mixture's variance per dimension.
    pub fn variance(&self) -> Vec<f64> {
        let mean = self.mean();
        (0..self.dims())
            .map(|d| {
                let second: f64 = (0..self.weights.len())
                    .map(|k| self.weights[k] * (self.stds[k][d].powi(2) + self.means[k][d].powi(2)))
                    .sum();
                second - mean[d].powi(2)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn three_components_1d() -> GaussianMixture {
        GaussianMixture::new(
            &[0.0, 1.0, -0.5],
            vec![vec![-2.0], vec![0.5], vec![3.0]],
            vec![vec![0.5], vec![1.0], vec![0.3]],
        )
        .unwrap()
    }

    #[test]
    fn the_density_integrates_to_one_in_1d_and_2d() {
        let m = three_components_1d();
        let h = 1e-3;
        let integral: f64 = (0..40_000).map(|i| (m.log_prob(&[-20.0 + (i as f64 + 0.5) * h])).exp() * h).sum();
        assert!((integral - 1.0).abs() < 1e-6, "1-D: {integral}");

        let m2 = GaussianMixture::new(
            &[0.3, -0.2],
            vec![vec![-1.0, 0.5], vec![1.5, -1.0]],
            vec![vec![0.4, 0.8], vec![0.6, 0.3]],
        )
        .unwrap();
        let h = 0.01;
        let mut integral = 0.0;
        for i in 0..1000 {
            for j in 0..1000 {
                let x = [-5.0 + (i as f64 + 0.5) * h, -5.0 + (j as f64 + 0.5) * h];
                integral += m2.log_prob(&x).exp() * h * h;
            }
        }
        assert!((integral - 1.0).abs() < 1e-4, "2-D: {integral}");
    }

    #[test]
    fn samples_match_the_moments() {
        let m = three_components_1d();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| m.sample(&mut rng)[0]).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let (true_mean, true_var) = (m.mean()[0], m.variance()[0]);
        // Within 4 standard errors of the mean and of the variance.
        assert!((mean - true_mean).abs() < 4.0 * (true_var / n as f64).sqrt(), "{mean} vs {true_mean}");
        assert!((var - true_var).abs() < 4.0 * true_var * (2.0 / n as f64).sqrt() * 2.0, "{var} vs {true_var}");
        // And the tail beyond 2 holds the mass the density gives it.
        let above = xs.iter().filter(|x| **x > 2.0).count() as f64 / n as f64;
        let h = 1e-3;
        let mass: f64 = (0..18_000).map(|i| m.log_prob(&[2.0 + (i as f64 + 0.5) * h]).exp() * h).sum();
        assert!((above - mass).abs() < 4.0 * (mass * (1.0 - mass) / n as f64).sqrt(), "{above} vs {mass}");
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert_eq!(GaussianMixture::new(&[], vec![], vec![]), Err(MixtureError::Shape));
        assert_eq!(GaussianMixture::new(&[0.0], vec![vec![0.0]], vec![vec![0.0]]), Err(MixtureError::Value));
        assert_eq!(GaussianMixture::new(&[f64::NAN], vec![vec![0.0]], vec![vec![1.0]]), Err(MixtureError::Value));
        assert_eq!(GaussianMixture::new(&[0.0, 0.0], vec![vec![0.0]], vec![vec![1.0]]), Err(MixtureError::Shape));
    }
}
