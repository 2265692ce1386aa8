//! What the benchmarks share.

/// The middle of `values` (the upper of the middle two for an even count), the figure the
/// benchmarks quote: on a shared machine one slow spell moves a mean but not a median.
pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}
