//! The networks' activations as single backend operations ([`learner::backend::Activations`])
//! against the same functions in burn's own tensor operations: values and gradients, on
//! contiguous, transposed and shared tensors.

use burn::tensor::{Tensor, TensorData};
use learner::backend::CpuTrain;
use learner::nets::{elu, tanh};
use proptest::prelude::*;

type B = CpuTrain;

fn tensor(values: &[f32], shape: [usize; 2]) -> Tensor<B, 2> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), &Default::default()).require_grad()
}

fn values(t: Tensor<B, 2>) -> Vec<f32> {
    t.into_data().to_vec().unwrap()
}

/// ELU in burn's tensor operations.
fn elu_reference(x: Tensor<B, 2>) -> Tensor<B, 2> {
    x.clone().clamp_min(0.0) + x.clamp_max(0.0).exp().sub_scalar(1.0)
}

/// `f(x)` and the gradient of `Σ w ⊙ f(x)` in `x`, with `x` transposed first when asked.
fn value_and_gradient(
    f: impl Fn(Tensor<B, 2>) -> Tensor<B, 2>,
    x: &[f32],
    w: &[f32],
    [rows, cols]: [usize; 2],
    transposed: bool,
) -> (Vec<f32>, Vec<f32>) {
    let input = tensor(x, [rows, cols]);
    let arranged = if transposed { input.clone().transpose() } else { input.clone() };
    let shape = arranged.dims();
    let y = f(arranged);
    let weights = Tensor::<B, 2>::from_data(TensorData::new(w.to_vec(), shape), &Default::default());
    let grads = (y.clone() * weights).sum().backward();
    let gradient = input.grad(&grads).unwrap().into_data().to_vec().unwrap();
    (values(y), gradient)
}

fn close(got: &[f32], want: &[f32], tolerance: f32) -> bool {
    got.len() == want.len() && got.iter().zip(want).all(|(g, w)| (g - w).abs() <= tolerance * (1.0 + w.abs()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn tanh_and_elu_and_their_gradients_are_burns(
        (rows, cols, x, w) in (1..9usize, 1..40usize).prop_flat_map(|(r, c)| (
            Just(r), Just(c),
            prop::collection::vec(-20.0..20.0f32, r * c),
            prop::collection::vec(-2.0..2.0f32, r * c),
        )),
        transposed in any::<bool>(),
    ) {
        let case = |f: &dyn Fn(Tensor<B, 2>) -> Tensor<B, 2>| value_and_gradient(f, &x, &w, [rows, cols], transposed);
        let (y, g) = case(&|x| tanh(x));
        let (y_ref, g_ref) = case(&|x| x.tanh());
        prop_assert!(close(&y, &y_ref, 1e-6), "tanh: {y:?} vs {y_ref:?}");
        prop_assert!(close(&g, &g_ref, 1e-5), "tanh's gradient: {g:?} vs {g_ref:?}");
        let (y, g) = case(&|x| elu(x));
        let (y_ref, g_ref) = case(&elu_reference);
        prop_assert!(close(&y, &y_ref, 1e-6), "ELU: {y:?} vs {y_ref:?}");
        prop_assert!(close(&g, &g_ref, 1e-5), "ELU's gradient: {g:?} vs {g_ref:?}");
    }
}

#[test]
fn an_input_still_in_use_is_left_as_it_was() {
    // The kernels work in place only on values no one else holds.
    let x = [-3.0f32, -0.5, 0.0, 0.5, 3.0, 10.0];
    let input = tensor(&x, [2, 3]);
    let kept = input.clone();
    let (y_tanh, y_elu) = (values(tanh(input.clone())), values(elu(input)));
    assert_eq!(values(kept), x.to_vec());
    assert!(close(&y_tanh, &x.map(f32::tanh), 1e-6), "{y_tanh:?}");
    assert!(close(&y_elu, &x.map(|v| if v > 0.0 { v } else { v.exp() - 1.0 }), 1e-6), "{y_elu:?}");
}

#[test]
fn without_gradients_the_activations_run_on_the_inner_backend() {
    let x = [-1.0f32, 0.25, 2.0];
    let inner = Tensor::<learner::backend::Cpu, 1>::from_data(TensorData::new(x.to_vec(), [3]), &Default::default());
    let y: Vec<f32> = tanh(inner.clone()).into_data().to_vec().unwrap();
    assert!(close(&y, &x.map(f32::tanh), 1e-6), "{y:?}");
    let y: Vec<f32> = elu(inner).into_data().to_vec().unwrap();
    assert!(close(&y, &x.map(|v| if v > 0.0 { v } else { v.exp() - 1.0 }), 1e-6), "{y:?}");
}
