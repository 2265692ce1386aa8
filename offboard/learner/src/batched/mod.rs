//! Tensor versions of the plain-number reference implementations, for a whole batch at once on
//! any backend: what [`crate::agent::Agent::update`] runs. Each computes what its reference
//! computes row by row, in `f32` where the reference works in `f64`, and a property test
//! (`tests/batched.rs`) holds it to its reference:
//!
//! - [`mixture`]: the policy's log-density and its sampling ([`crate::mixture`]);
//! - [`estep`]: the E-step's weights and the temperature's dual ([`crate::estep`]);
//! - [`retrace`]: Retrace targets and trace coefficients ([`crate::retrace`]).

pub mod estep;
pub mod mixture;
pub mod retrace;

use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};

/// A tensor's values as `f64` on the host.
pub(crate) fn to_f64<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f64> {
    t.into_data().convert::<f64>().to_vec::<f64>().unwrap_or_default()
}

/// Host numbers as an `f32` tensor of `shape`.
pub(crate) fn constant<B: Backend, const D: usize>(
    values: &[f64],
    shape: [usize; D],
    device: &B::Device,
) -> Tensor<B, D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape).convert::<f32>(), device)
}
