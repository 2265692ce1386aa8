//! The networks' activations over slices, written so that the compiler vectorises them: `exp`
//! by range reduction and a polynomial, with no branch and no call into libm (whose scalar
//! `expf`, `tanhf` and even `roundf` took over a quarter of an update when called per element).
//! Where the processor has AVX2 and FMA (checked at run time) the loops are compiled for them;
//! elsewhere for the baseline x86-64 or the target's own vector unit.

/// `exp(x)` to within 2 ulp over the whole `f32` range that does not overflow; below −87.3 it
/// stays at its value there (about 1.2e-38), above 88.3 at about 2.1e38.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two, so that `x − n ln 2` is exact for the n that occur (Cody and Waite).
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.3, 88.3);
    // Round to nearest by adding and removing 1.5 · 2^23 (exact for |x log2 e| < 2^22), where
    // `round` would be a call into libm.
    const ROUND: f32 = 12_582_912.0;
    let shifted = x * LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    // e^r on [−ln2/2, ln2/2]: Taylor to degree 7 (truncation below 1e-8), with Horner's rule.
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // 2^n in the exponent bits; the clamp keeps n within [−126, 127], a normal exponent. The
    // integer n is read off `shifted`'s mantissa, as a float-to-int cast would not vectorise.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    p * scale
}

/// ELU in place: `x` where positive, `exp(x) − 1` elsewhere.
pub fn elu(values: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if wide_available() {
        // SAFETY: `elu_wide` needs only AVX2 and FMA, which the processor has.
        return unsafe { elu_wide(values) };
    }
    elu_kernel(values)
}

/// tanh in place, as `1 − 2 / (exp(2x) + 1)` (exact at ±∞ and accurate to a few ulp).
pub fn tanh(values: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if wide_available() {
        // SAFETY: `tanh_wide` needs only AVX2 and FMA, which the processor has.
        return unsafe { tanh_wide(values) };
    }
    tanh_kernel(values)
}

/// Whether the processor has AVX2 and FMA (detected once, then cached by std).
#[cfg(target_arch = "x86_64")]
fn wide_available() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

#[inline(always)]
fn elu_kernel(values: &mut [f32]) {
    for v in values {
        let negative = exp(v.min(0.0)) - 1.0;
        *v = if *v > 0.0 { *v } else { negative };
    }
}

#[inline(always)]
fn tanh_kernel(values: &mut [f32]) {
    for v in values {
        *v = 1.0 - 2.0 / (exp(2.0 * *v) + 1.0);
    }
}

/// `elu_kernel` compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn elu_wide(values: &mut [f32]) {
    elu_kernel(values)
}

/// `tanh_kernel` compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn tanh_wide(values: &mut [f32]) {
    tanh_kernel(values)
}

/// Layer normalisation of each row of `rows` (rows as wide as `gamma`) in place: zero mean,
/// unit (biased) variance, then the scale `gamma` and the shift `beta`.
pub fn layer_norm(rows: &mut [f32], gamma: &[f32], beta: &[f32], epsilon: f32) {
    #[cfg(target_arch = "x86_64")]
    if wide_available() {
        // SAFETY: `layer_norm_wide` needs only AVX2 and FMA, which the processor has.
        return unsafe { layer_norm_wide(rows, gamma, beta, epsilon) };
    }
    layer_norm_kernel(rows, gamma, beta, epsilon)
}

/// `layer_norm_kernel` compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn layer_norm_wide(rows: &mut [f32], gamma: &[f32], beta: &[f32], epsilon: f32) {
    layer_norm_kernel(rows, gamma, beta, epsilon)
}

#[inline(always)]
fn layer_norm_kernel(rows: &mut [f32], gamma: &[f32], beta: &[f32], epsilon: f32) {
    for row in rows.chunks_exact_mut(gamma.len().max(1)) {
        normalise(row, gamma, beta, epsilon);
    }
}

#[inline(always)]
fn normalise(row: &mut [f32], gamma: &[f32], beta: &[f32], epsilon: f32) {
    let n = row.len() as f32;
    let mean = sum(row, |v| v) / n;
    let variance = sum(row, |v| (v - mean) * (v - mean)) / n;
    let inverse = 1.0 / (variance + epsilon).sqrt();
    for ((v, g), b) in row.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * inverse * g + b;
    }
}

/// A sum in eight interleaved partial sums, which the compiler can keep in one vector register
/// (a single running sum must be added in order, one element at a time).
#[inline(always)]
fn sum(values: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += f(v);
        }
    }
    lanes.iter().sum::<f32>() + rest
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    proptest! {
        #[test]
        fn exp_is_within_two_ulp_of_libm(x in -87.0f32..88.3) {
            prop_assert!(ulps(exp(x), x.exp()) <= 2, "exp({x}) = {} vs {}", exp(x), x.exp());
        }

        #[test]
        fn tanh_and_elu_match_libm(x in -20.0f32..20.0) {
            let (mut t, mut e) = ([x], [x]);
            tanh(&mut t);
            elu(&mut e);
            prop_assert!((t[0] - x.tanh()).abs() <= 4.0 * f32::EPSILON, "tanh({x}) = {} vs {}", t[0], x.tanh());
            let reference = if x > 0.0 { x } else { x.exp_m1() };
            prop_assert!((e[0] - reference).abs() <= 2.0 * f32::EPSILON * reference.abs().max(1.0));
        }
    }

    #[test]
    fn exp_is_exact_at_the_ends_of_its_range() {
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(-200.0) < 1e-37 && exp(200.0) > 1e38 && exp(200.0).is_finite());
        let mut t = [f32::INFINITY, f32::NEG_INFINITY, 0.0];
        tanh(&mut t);
        assert_eq!(t, [1.0, -1.0, 0.0]);
    }

    #[test]
    fn a_normalised_row_has_zero_mean_and_unit_variance() {
        let mut row: Vec<f32> = (0..400).map(|i| (i as f32 * 0.37).sin() * 3.0 + 1.5).collect();
        layer_norm(&mut row, &[1.0; 400], &[0.0; 400], 1e-5);
        let mean = row.iter().sum::<f32>() / 400.0;
        let variance = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 400.0;
        assert!(mean.abs() < 1e-5 && (variance - 1.0).abs() < 1e-4, "{mean} {variance}");
    }
}
