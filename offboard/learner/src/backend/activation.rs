//! The networks' activations, tanh and ELU, each as one backend operation with its own
//! gradient: a backend extension in burn's sense.
//!
//! Why: written with burn's tensor operations, ELU is five element-wise passes and tanh four
//! (`2 σ(2x) − 1`), each through libm's scalar `expf` on the CPU, and autodiff recomputes the
//! sigmoid in the backward pass; together they took a sixth of an MPO update. Here each is one
//! pass forward and one backward, from the activation's output (`1 − y²` for tanh, `min(y, 0) + 1`
//! for ELU). On [`Flex`] the forward pass runs the host path's vectorised kernels
//! ([`crate::host::activation`]); every other backend gets the default methods, the same
//! functions in its own tensor operations.

use burn::backend::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::flex::{Flex, FlexTensor};
use burn::tensor::backend::Backend;
use burn::tensor::ops::FloatTensor;
use burn::tensor::ops::FloatTensorOps;
use burn::tensor::{DType, TensorData};

use crate::host::activation;

/// tanh and ELU as single operations of a backend, with their gradients.
pub trait Activations: Backend {
    /// `tanh(x)`, element by element.
    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::float_tanh(x)
    }

    /// `ELU(x)`: `x` where positive, `eˣ − 1` elsewhere.
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        composed::elu::<Self>(x)
    }

    /// The gradient through tanh from its output `y`: `grad · (1 − y²)`.
    fn tanh_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        composed::tanh_backward::<Self>(y, grad)
    }

    /// The gradient through ELU from its output `y`: `grad` where `y > 0`, `grad · (y + 1)`
    /// (that is `grad · eˣ`) elsewhere.
    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        composed::elu_backward::<Self>(y, grad)
    }
}

/// The activations in a backend's own tensor operations: the default methods, and what
/// [`Flex`] falls back to for tensors its kernels do not take.
mod composed {
    use burn::tensor::backend::Backend;
    use burn::tensor::ops::FloatTensor;

    pub(super) fn elu<B: Backend>(x: FloatTensor<B>) -> FloatTensor<B> {
        let negative = B::float_sub_scalar(B::float_exp(B::float_clamp_max(x.clone(), 0.0.into())), 1.0.into());
        B::float_add(B::float_clamp_min(x, 0.0.into()), negative)
    }

    pub(super) fn tanh_backward<B: Backend>(y: FloatTensor<B>, grad: FloatTensor<B>) -> FloatTensor<B> {
        let slope = B::float_add_scalar(B::float_neg(B::float_mul(y.clone(), y)), 1.0.into());
        B::float_mul(grad, slope)
    }

    pub(super) fn elu_backward<B: Backend>(y: FloatTensor<B>, grad: FloatTensor<B>) -> FloatTensor<B> {
        B::float_mul(grad, B::float_add_scalar(B::float_clamp_max(y, 0.0.into()), 1.0.into()))
    }
}

impl Activations for Flex {
    fn tanh(x: FlexTensor) -> FlexTensor {
        if is_f32(&x) { map(x, activation::tanh) } else { Self::float_tanh(x) }
    }

    fn elu(x: FlexTensor) -> FlexTensor {
        if is_f32(&x) { map(x, activation::elu) } else { composed::elu::<Self>(x) }
    }

    fn tanh_backward(y: FlexTensor, grad: FlexTensor) -> FlexTensor {
        if is_f32_pair(&y, &grad) {
            zip(y, grad, |y, g| g * (1.0 - y * y))
        } else {
            composed::tanh_backward::<Self>(y, grad)
        }
    }

    fn elu_backward(y: FlexTensor, grad: FlexTensor) -> FlexTensor {
        if is_f32_pair(&y, &grad) {
            zip(y, grad, |y, g| if y > 0.0 { g } else { g * (y + 1.0) })
        } else {
            composed::elu_backward::<Self>(y, grad)
        }
    }
}

/// Whether the kernels below take `x`: `f32` values.
fn is_f32(x: &FlexTensor) -> bool {
    x.dtype() == DType::F32
}

/// Whether the kernels below take the pair: `f32` values of one shape.
fn is_f32_pair(a: &FlexTensor, b: &FlexTensor) -> bool {
    is_f32(a) && is_f32(b) && a.layout().shape() == b.layout().shape()
}

/// The values of an `f32` tensor, laid out contiguously: the tensor and the range its values
/// take in its storage.
fn contiguous(x: FlexTensor) -> (FlexTensor, std::ops::Range<usize>) {
    let x = x.to_contiguous();
    let range = x.layout().contiguous_offsets().map_or(0..0, |(start, end)| start..end);
    (x, range)
}

/// `f` applied to an `f32` tensor's values, in place when the tensor owns them.
fn map(x: FlexTensor, f: fn(&mut [f32])) -> FlexTensor {
    let (mut x, range) = contiguous(x);
    if let Some(values) = x.try_storage_mut::<f32>() {
        f(&mut values[range]);
        return x;
    }
    let mut values = x.storage::<f32>()[range].to_vec();
    f(&mut values);
    FlexTensor::from_data(TensorData::new(values, x.layout().shape().clone()))
}

/// `f(a, b)` element by element over two `f32` tensors of one shape, into `b`'s values where
/// it owns them.
fn zip(a: FlexTensor, b: FlexTensor, f: impl Fn(f32, f32) -> f32) -> FlexTensor {
    let ((a, a_range), (mut b, b_range)) = (contiguous(a), contiguous(b));
    let xs = &a.storage::<f32>()[a_range];
    if let Some(values) = b.try_storage_mut::<f32>() {
        for (v, &x) in values[b_range].iter_mut().zip(xs) {
            *v = f(x, *v);
        }
        return b;
    }
    let values: Vec<f32> = xs.iter().zip(&b.storage::<f32>()[b_range]).map(|(&x, &g)| f(x, g)).collect();
    FlexTensor::from_data(TensorData::new(values, b.layout().shape().clone()))
}

#[cfg(feature = "cuda")]
impl Activations for burn::backend::Cuda {}

/// The tanh node of the autodiff graph; its state is the output.
#[derive(Debug)]
struct TanhStep;

/// The ELU node of the autodiff graph; its state is the output.
#[derive(Debug)]
struct EluStep;

impl<B: Activations> Backward<B, 1> for TanhStep {
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let y = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| B::tanh_backward(y, grad));
    }
}

impl<B: Activations> Backward<B, 1> for EluStep {
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let y = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| B::elu_backward(y, grad));
    }
}

/// `forward` on `x`, recorded in the graph as `step` with the output as its state.
fn recorded<B, C, S>(
    step: S,
    x: FloatTensor<Autodiff<B, C>>,
    forward: fn(FloatTensor<B>) -> FloatTensor<B>,
) -> FloatTensor<Autodiff<B, C>>
where
    B: Activations,
    C: CheckpointStrategy,
    S: Backward<B, 1, State = FloatTensor<B>>,
{
    match step.prepare::<C>([x.node.clone()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let y = forward(x.primitive);
            prep.finish(y.clone(), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(x.primitive)),
    }
}

impl<B: Activations, C: CheckpointStrategy> Activations for Autodiff<B, C> {
    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        recorded::<B, C, _>(TanhStep, x, B::tanh)
    }

    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        recorded::<B, C, _>(EluStep, x, B::elu)
    }
}
